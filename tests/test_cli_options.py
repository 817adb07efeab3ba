"""Help that helps (issue 18 item 7): short option help without measurements, everyday flags on
``fit`` and ``track``, the rest through ``--set NAME=VALUE`` / ``--show-options`` /
``--help-options``; the options of a frame fit declared once (item 4).

Every test here runs without a build: the CLI resolves and prints options before it reads anything.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import pkgutil
import re
from pathlib import Path
from typing import get_type_hints

import pytest
from click.testing import CliRunner

import femtools
from femtools.fitting.energies import FitTermsOptions, FrameTermsOptions
from femtools.fitting.fit import FitOptions
from femtools.options import build_options, flat_fields, options_summary
from femtools.solvers.losses import LOSSES, Loss
from femtools.tracking.options import TrackOptions, TrackTermsOptions
from femtools_cli.main import main

ROOT = Path(__file__).resolve().parents[1]

#: the longest option help (about 200 characters: what it is, its unit, what the default means)
MAX_HELP = 220

#: what a measurement in a help text looks like: the benchmark behind a default belongs in
#: BENCHMARKS.md or docs/fit_defaults.md, where it is written once and rerun, not in every --help
MEASUREMENT = re.compile(
    r"\bmeasured\b(?!\s+depth)"                 # "measured on ICT frames" (the measured depth is data)
    r"|\bbench"                                 # benchmark names, benchmarks/bench_*.py
    r"|\d\s*(ms|s|KB|MB|GB)\b"                  # timings and sizes
    r"|\d\.\d+\s*(mm|deg|px)\b"                 # an error figure (a default is shown by --help itself)
    r"|\bp95\b|\bmedian\s+(vertex\s+)?error"    # error statistics
    r"|\d\s*%\s*(less|more|faster|slower)|\d\s*x\s+(faster|slower)"
    r"|\bvs\.?\s|\bagainst\s+\d",
    re.I)


def _options_classes() -> list[type]:
    """Every dataclass of femtools whose fields carry CLI help (``opt`` or ``metadata["help"]``)."""
    found = {}
    for mod in pkgutil.walk_packages(femtools.__path__, "femtools."):
        m = importlib.import_module(mod.name)
        for obj in vars(m).values():
            if (isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__module__ == m.__name__
                    and any("help" in f.metadata for f in dataclasses.fields(obj))):
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return [found[k] for k in sorted(found)]


CLASSES = _options_classes()
HELPS = [(cls, f.name, f.metadata["help"]) for cls in CLASSES for f in dataclasses.fields(cls) if "help" in f.metadata]


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _one_line_error(r, *words):
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("femtools: error: "), r.output
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


# ------------------------------------------------------------------------------------------ help texts
def test_the_discovery_finds_every_stages_options():
    names = {c.__name__ for c in CLASSES}
    assert {"FitOptions", "FitTermsOptions", "FrameTermsOptions", "LandmarksDepthOptions", "PhotometricOptions",
            "AppearanceOptions", "FitChecksOptions", "TrackOptions", "TrackTermsOptions", "LostOptions",
            "BatchOptions", "PipelineOptions", "SynthFramesOptions", "RegisterOptions", "DenseFitOptions",
            "LandmarkFitOptions", "LaplacianOptions", "BuildModelOptions", "DecimateOptions", "UVOptions"} <= names
    assert len(HELPS) > 250


@pytest.mark.parametrize("cls,name,text", HELPS, ids=[f"{c.__name__}.{n}" for c, n, _ in HELPS])
def test_every_option_help_is_short_and_free_of_measurements(cls, name, text):
    assert text.strip(), f"{cls.__name__}.{name}: no help"
    assert len(text) <= MAX_HELP, f"{cls.__name__}.{name}: {len(text)} characters (at most {MAX_HELP}): {text}"
    m = MEASUREMENT.search(text)
    assert m is None, (f"{cls.__name__}.{name}: {m.group(0)!r} reads as a measurement; move it to BENCHMARKS.md or "
                       f"docs/fit_defaults.md: {text}")


@pytest.mark.parametrize("text", [
    "measured on ICT frames: 30 mm with it", "benchmarks/bench_fit.py", "16 against 10 ms per frame",
    "0.36 / 0.60 / 0.55 mm median", "2 in 5 % less time", "~10x faster", "p95 1.16", "399 MB for the build",
    "0.4 mm median error against 2.2 huber", "1 round 1.95 ms, 1.35 mm shape and 2.1 deg rotation error"])
def test_the_measurement_rule_catches_the_old_help_texts(text):
    assert MEASUREMENT.search(text), text


def test_the_measurement_rule_lets_units_and_definitions_pass():
    for text in ("reject a depth pair beyond this, mm (paper II-B: 3 mm)", "the measured depth lies in front",
                 "converged when a round moved 95 % of the samples by at most this, mm",
                 "0: 2 x the median residual norm of the current fit, at least 1/255",
                 "give up connecting after this many seconds"):
        assert MEASUREMENT.search(text) is None, text


# ------------------------------------------------------------------------------------- fit and track help
@pytest.mark.parametrize("command", ["fit", "track"])
def test_help_is_short_and_shows_the_everyday_flags(command):
    r = _cli(command, "--help")
    assert r.exit_code == 0, r.output
    assert len(r.output) <= 8000, f"femtools {command} --help is {len(r.output)} characters"
    flags = set(re.findall(r"^  (--[a-z0-9-]+)", r.output, re.M))
    assert 12 <= len(flags) <= 24, sorted(flags)
    for word in ("--set NAME=VALUE", "--show-options", "--help-options", "docs/fit_defaults.md"):
        assert word in r.output


@pytest.mark.parametrize("command,cls", [("fit", FitOptions), ("track", TrackOptions)])
def test_help_options_lists_every_option_with_its_help(command, cls):
    r = _cli(command, "--help-options")
    assert r.exit_code == 0, r.output
    for f in flat_fields(cls):
        assert re.search(rf"^{f.name}=", r.output, re.M), f.name
    flat = " ".join(r.output.split())
    assert all(" ".join(f.help.split()) in flat for f in flat_fields(cls))


@pytest.mark.parametrize("command,cls", [("fit", FitOptions), ("track", TrackOptions)])
def test_show_options_prints_the_resolved_options_without_arguments(command, cls):
    r = _cli(command, "--show-options")
    assert r.exit_code == 0, r.output
    assert json.loads(r.output) == json.loads(json.dumps(options_summary(cls())))


def test_set_and_flags_resolve_together_for_fit():
    r = _cli("fit", "--show-options", "--level-schedule", "2000,full", "--set", "terms_depth_loss=cauchy",
             "--set", "photometric_rounds=3", "--set", "appearance-joint-iterations=0")
    assert r.exit_code == 0, r.output
    want = build_options(FitOptions, {"level_schedule": "2000,full", "terms_depth_loss": "cauchy",
                                      "photometric_rounds": "3", "appearance_joint_iterations": "0"})
    assert want.photometric.rounds == 3 and want.terms.depth_loss == "cauchy" and want.appearance.joint_iterations == 0
    assert json.loads(r.output) == json.loads(json.dumps(options_summary(want)))


def test_set_and_flags_resolve_together_for_track():
    r = _cli("track", "--show-options", "--smooth-beta", "2", "--set", "lost_max_gap=5",
             "--set", "identity_fit_terms_lambda_id=0.5", "--set", "terms_color_loss=arctan")
    assert r.exit_code == 0, r.output
    got = json.loads(r.output)
    assert (got["smooth_beta"], got["lost_max_gap"], got["identity_fit_terms_lambda_id"], got["terms_color_loss"]) \
        == (2.0, 5, 0.5, "arctan")


@pytest.mark.parametrize("command,cls", [("fit", FitOptions), ("track", TrackOptions)])
def test_every_option_can_be_set_by_its_flat_name(command, cls):
    """``--set NAME=<its default>`` for every flat option resolves to the defaults: every option
    that is not a flag is reachable, by the name options.json and batch manifests use."""
    args = []
    for f in flat_fields(cls):
        text = ",".join(map(str, f.default)) if isinstance(f.default, tuple) else str(f.default).lower() \
            if isinstance(f.default, bool) else str(f.default)
        args += ["--set", f"{f.name}={text}"]
    r = _cli(command, "--show-options", *args)
    assert r.exit_code == 0, r.output
    assert json.loads(r.output) == json.loads(json.dumps(options_summary(cls())))


@pytest.mark.parametrize("command", ["fit", "track"])
@pytest.mark.parametrize("item,words", [
    ("terms_depth_sigm=1", ("--set terms_depth_sigm=1", "there is no option", "did you mean 'terms_depth_sigma_mm'")),
    ("zzz=1", ("--set zzz=1", "there is no option 'zzz'", "--help-options")),
    ("terms_depth_sigma_mm=abc", ("--set terms_depth_sigma_mm=abc", "'abc' is not a number")),
    ("terms_depth_sigma_mm=-1", ("terms_depth_sigma_mm must be in (0, 1e+12], got -1",)),
    ("terms_depth_loss=tukey", ("'tukey' is not one of linear, huber, soft_l1, cauchy, arctan",)),
    ("appearance_order", ("expected NAME=VALUE",)),
])
def test_a_bad_set_is_one_line_and_exit_2(command, item, words):
    _one_line_error(_cli(command, "--show-options", "--set", item), *words)


def test_a_set_and_a_flag_of_the_same_option_are_refused():
    _one_line_error(_cli("fit", "--show-options", "--no-use-depth", "--set", "use_depth=true"), "given by its flag")
    _one_line_error(_cli("fit", "--show-options", "--set", "rounds=3", "--set", "rounds=4"), "set twice")
    r = _cli("fit", "--show-options", "--set", "use_depth=false")  # a flag's option by --set alone is fine
    assert r.exit_code == 0 and json.loads(r.output)["use_depth"] is False


@pytest.mark.parametrize("command,args,words", [
    ("fit", ["--terms-depth-loss-scale-mm", "2.5"], ("no flag --terms-depth-loss-scale-mm",
                                                      "--set terms_depth_loss_scale_mm=2.5")),
    ("fit", ["--photometric-occlusion-mm=0"], ("--set photometric_occlusion_mm=0",)),
    ("fit", ["--no-photometric-normal-jacobian"], ("--set photometric_normal_jacobian=false",)),
    ("fit", ["--checks-min-color-std", "0.001"], ("--set checks_min_color_std=0.001",)),
    ("track", ["--lost-max-gap", "5"], ("--set lost_max_gap=5",)),
    ("track", ["--terms-ray-gate-factor", "-1"], ("--set terms_ray_gate_factor=-1",)),
    ("track", ["--level-x", "1"], ("no option --level-x", "--set NAME=VALUE")),
    ("fit", ["--level-schedul", "2000"], ("did you mean --level-schedule?",)),
    ("fit", ["--photometric-round", "3"], ("did you mean --set photometric_rounds=VALUE?",)),
])
def test_a_flag_that_is_gone_says_which_set_replaces_it(command, args, words):
    _one_line_error(_cli(command, "B", "F", "O", *args), *words)


def test_the_arguments_are_needed_without_show_options():
    _one_line_error(_cli("fit", "b", "f"), "needs BUILD_DIR FRAME OUT_DIR")
    _one_line_error(_cli("track"), "needs BUILD_DIR SEQUENCE OUT_DIR")


# ------------------------------------------------------------------------------------- batch manifests
@pytest.mark.parametrize("kind", ["fit", "track"])
def test_a_batch_manifest_accepts_every_option_by_its_flat_name(kind):
    from femtools.batch.kinds import DEFAULT_KINDS
    from femtools.batch.manifest import option_problems

    k = DEFAULT_KINDS[kind]
    cls = k.options_type()
    assert cls is {"fit": FitOptions, "track": TrackOptions}[kind]
    every = json.loads(json.dumps(options_summary(cls())))
    assert option_problems(k, every) == []
    assert build_options(cls, every) == cls()


# ---------------------------------------------------------------------------- one declaration each
def test_the_tracker_terms_are_built_on_the_frame_terms_of_the_fit():
    shared = [f.name for f in dataclasses.fields(FrameTermsOptions)]
    assert {"landmark_sigma_px", "depth_sigma_mm", "depth_loss", "depth_loss_scale_mm", "depth_max_distance_mm",
            "lambda_exp"} <= set(shared)
    assert issubclass(TrackTermsOptions, FrameTermsOptions) and issubclass(FitTermsOptions, FrameTermsOptions)
    for name in shared:  # the same declaration (default, help, range), not a copy
        assert TrackTermsOptions.__dataclass_fields__[name] is FitTermsOptions.__dataclass_fields__[name]
    for cls in CLASSES:  # and no other options class declares them again
        own = set(vars(cls).get("__annotations__", {}))
        if cls is not FrameTermsOptions:
            assert not own & {"landmark_sigma_px", "depth_sigma_mm", "depth_loss", "depth_loss_scale_mm",
                              "depth_max_distance_mm"}, cls


def test_the_tracker_defaults_did_not_change():
    t = TrackTermsOptions()
    assert dataclasses.asdict(t) == {
        "landmark_sigma_px": 2.0, "depth_sigma_mm": 1.5, "depth_loss": "huber", "depth_loss_scale_mm": 2.0,
        "depth_max_distance_mm": 3.0, "lambda_exp": 1.0, "contour_mode": "auto", "reinit_distance_mm": (15.0, 6.0), "depth_region": "all",
        "visibility": "normals", "ray_gate_factor": 1.5, "color_weight": 0.0, "color_sigma": 0.02,
        "color_loss": "cauchy", "edge_jump_mm": 10.0}
    f = FitTermsOptions()
    assert (f.landmark_sigma_px, f.depth_sigma_mm, f.depth_loss, f.depth_loss_scale_mm, f.depth_max_distance_mm,
            f.lambda_exp, f.lambda_id, f.contour_sigma_px) == (2.0, 1.5, "huber", 2.0, 3.0, 1.0, 1.0, 2.0)


def test_every_loss_option_takes_the_one_loss_type():
    losses = [(cls, name) for cls in CLASSES for name, tp in get_type_hints(cls).items()
              if name == "loss" or name.endswith("_loss")]
    assert len(losses) >= 5, losses
    for cls, name in losses:
        assert get_type_hints(cls)[name] == Loss, f"{cls.__name__}.{name}: declare it as femtools.solvers.losses.Loss"
        with pytest.raises(femtools.errors.OptionsError, match=name):
            cls(**{name: "tukey"})
        for loss in LOSSES:
            assert getattr(cls(**{name: loss}), name) == loss


def test_the_loss_names_are_written_once():
    """No module but solvers/losses.py spells out the robust losses (a copy drifts: the tracker's
    lacked arctan)."""
    copies = []
    for path in sorted((ROOT / "femtools").rglob("*.py")):
        if path.relative_to(ROOT).as_posix() == "femtools/solvers/losses.py":
            continue
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if re.search(r"[\(\[]\s*\"(huber|cauchy|soft_l1|linear)\"\s*,\s*\"(huber|cauchy|soft_l1|linear|arctan)\"", line):
                copies.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert copies == []
