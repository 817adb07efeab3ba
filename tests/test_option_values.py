"""Every numeric option of every stage declares its range, and an out-of-range value is one clear
OptionsError (the CLI: one line, exit 2), never a traceback (issue 17, item 10).

Running every stage for every value would take far too long, so the values are checked where the
options are built from text (``femtools.options.build_options``: the CLI flags, ``--set`` and batch
jobs), and a sample of accepted edge values is run through the cheap stage (synth-frames small).
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import pkgutil
from typing import get_args, get_origin

import pytest
from click.testing import CliRunner

import femtools
from femtools.errors import OptionsError
from femtools.options import Range, _strip_optional, build_options, flat_fields

#: modules whose heavy optional imports are not part of the options (none today; kept for clarity)
_SKIP_MODULES: tuple = ()


def _options_classes() -> list[type]:
    """Every options dataclass a stage or a CLI command is configured by: the frozen dataclasses
    named ``*Options`` whose fields carry their help (``femtools.options.opt``)."""
    found = {}
    for mod in pkgutil.walk_packages(femtools.__path__, "femtools."):
        if mod.name in _SKIP_MODULES:
            continue
        m = importlib.import_module(mod.name)
        for obj in vars(m).values():
            if (isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__name__.endswith("Options")
                    and obj.__module__ == m.__name__ and obj.__dataclass_params__.frozen
                    and all("help" in f.metadata for f in dataclasses.fields(obj))):
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return [found[k] for k in sorted(found)]


CLASSES = _options_classes()


def _numeric(tp) -> tuple[type | None, bool]:
    tp = _strip_optional(tp)
    tup = get_origin(tp) is tuple
    base = get_args(tp)[0] if tup else tp
    return (base if base in (int, float) else None), tup


NUMERIC = [(cls, f) for cls in CLASSES for f in flat_fields(cls) if _numeric(f.type)[0] is not None]


def _id(case) -> str:
    cls, f = case[:2]
    return f"{cls.__name__}.{f.name}" + (f"={case[2]}" if len(case) > 2 else "")


def test_the_discovery_finds_the_stages_options():
    names = {c.__name__ for c in CLASSES}
    assert {"SynthFramesOptions", "FitOptions", "TrackOptions", "BatchOptions", "RegisterOptions", "SynthOptions",
            "BuildModelOptions", "DecimateOptions", "PipelineOptions", "DepthOptions"} <= names
    assert len(NUMERIC) > 150


@pytest.mark.parametrize("case", NUMERIC, ids=_id)
def test_every_numeric_option_declares_its_range_and_its_default_is_in_it(case):
    cls, f = case
    assert isinstance(f.range, Range), f"{cls.__name__}.{f.name}: declare its range (opt(..., min=, max=))"
    items = f.default if isinstance(f.default, tuple) else (f.default,)
    assert all(f.range.problem(x) is None for x in items), (f.name, f.default, str(f.range))


def _edge_values(f) -> list[str]:
    base, tup = _numeric(f.type)
    vals = ["-1", "0", "nan", "1e308" if base is float else str(10 ** 12)]
    n = max(len(f.default), 1) if tup else 1
    return [",".join([v] * n) for v in vals]


EDGES = [(cls, f, v) for cls, f in NUMERIC for v in _edge_values(f)]


@pytest.mark.parametrize("case", EDGES, ids=_id)
def test_negative_zero_nan_and_huge_values_are_refused_or_in_range(case):
    cls, f, text = case
    try:
        options = build_options(cls, {f.name: text}, where=lambda n: "--" + n.replace("_", "-"))
    except OptionsError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith(f"--{f.name.replace('_', '-')}:"), msg
        return
    value = options
    for part in f.path:
        value = getattr(value, part)
    items = value if isinstance(value, tuple) else (value,)
    assert all(not (isinstance(x, float) and math.isnan(x)) for x in items), f"{f.name}={text} accepted as NaN"
    assert all(f.range.problem(x) is None for x in items)


def test_nan_is_refused_even_without_a_declared_range():
    from femtools.options import check_value

    with pytest.raises(OptionsError, match=r"^--x: x must be a finite number in \[-1e\+12, 1e\+12\], got nan$"):
        check_value(float, float("nan"), None, "x", "--x")
    with pytest.raises(OptionsError, match=r"^x must be > 0 and|^x must be in \(0, 1e\+12\], got 1e\+308$"):
        # an open upper bound of a float is FLOAT_LIMIT: 1e308 overflowed when squared (fit's sigmas)
        check_value(float, 1e308, Range(gt=0), "x")
    with pytest.raises(OptionsError, match="^each value of x must be >= 0, got 1,-1$"):
        check_value(tuple[int, ...], (1, -1), Range(min=0), "x")
    check_value(int, 10 ** 30, None, "x")  # unbounded ints stay unbounded


def test_python_construction_of_synth_frames_options_checks_the_same_ranges():
    from femtools.rgbd.synth_frames_options import DepthOptions, SynthFramesOptions

    with pytest.raises(OptionsError, match="^seed must be >= 0, got -1$"):
        SynthFramesOptions(seed=-1)
    with pytest.raises(OptionsError, match="^noise_at_1m_mm must be a finite number in"):
        DepthOptions(noise_at_1m_mm=float("nan"))


# ------------------------------------------------------------------------------------ through the CLI


def _cli(*args):
    from femtools_cli.main import main

    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.mark.parametrize("flag,value", [("--seed", "-1"), ("--depth-focal-px", "1e308"),
                                        ("--depth-edge-px", "1000000000000"), ("--faces-id-scale", "nan"),
                                        ("--depth-noise-at-1m-mm", "nan"), ("--fps", "0")])
def test_synth_frames_bad_values_are_one_line_and_exit_2(small_build, tmp_path, flag, value):
    # before issue 17: --seed -1, --depth-focal-px 1e308 and --depth-edge-px 1e12 were tracebacks, and
    # NaN noise ran (frames without depth noise checks); now the options refuse them before any work
    r = _cli("synth-frames", small_build, tmp_path / "f", "--preset", "small", flag, value)
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert flag in r.output
    assert not (tmp_path / "f").exists()


#: accepted edge values, each run through synth-frames small (the upper bounds are the declared ones)
ACCEPTED = [
    {"seed": "1000000000000", "qa_frames": "0", "level": "0"},
    {"depth_focal_px": "100000", "depth_edge_px": "100", "depth_subpixel": "1024", "depth_dropout": "0"},
    {"depth_noise_at_1m_mm": "20", "pose_distance_mm": "8000,8000", "landmarks_noise_px": "1000"},
    {"faces_id_scale": "10", "faces_exp_scale": "0", "faces_albedo_scale": "10", "faces_frequency_hz": "100,100",
     "fps": "1000", "light_strength": "10,10", "light_ambient": "0,0"},
    {"occluder_enabled": "true", "occluder_size_mm": "1000,1000", "occluder_gap_mm": "1000",
     "depth_to_color_mm": "1000,-1000,0", "depth_to_color_deg": "-180,180,0"},
]


@pytest.mark.parametrize("values", ACCEPTED, ids=lambda v: ",".join(v))
def test_accepted_edge_values_run(small_build, tmp_path, values):
    args = [a for k, v in values.items() for a in ((f"--{k.replace('_', '-')}", v) if v != "true"
                                                   else (f"--{k.replace('_', '-')}",))]
    r = _cli("synth-frames", small_build, tmp_path / "f", "--preset", "small", "--no-qa", *args)
    assert r.exit_code == 0, r.output
    assert (tmp_path / "f" / "synth_frames.json").is_file()


def test_a_library_call_checks_the_ranges_before_any_work(tmp_path):
    """The stage skeleton checks the options a Python caller passes as the CLI does: a nested
    step's NaN (registration's dense fit) or an out-of-range value is an OptionsError, and nothing
    is read or written."""
    from femtools.registration.stage import RegisterOptions, register_stage
    from femtools.transfer.sample import SampleOptions, sample_stage

    bad_nested = RegisterOptions()
    bad_nested = dataclasses.replace(bad_nested, dense=dataclasses.replace(bad_nested.dense, max_normal_angle_deg=math.nan))
    with pytest.raises(OptionsError, match="max_normal_angle_deg"):
        register_stage(tmp_path / "no-model", tmp_path / "no-donor.mat", tmp_path / "reg", bad_nested)
    with pytest.raises(OptionsError, match="seed must be >= 0"):
        sample_stage(tmp_path / "no-bundle", tmp_path / "no-transfer", tmp_path / "s",
                     dataclasses.replace(SampleOptions(), seed=-1))
    assert not (tmp_path / "reg").exists() and not (tmp_path / "s").exists()
