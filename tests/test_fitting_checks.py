"""A wrong fit is not reported as a success (issue 17 item 4), and depth in another unit is refused
up front naming the depth file (item 11): the checks of `femtools.fitting.checks` on synth-frames
frames of the small build, modified in numpy (flat grey colour, a wall, no depth, shifted landmarks)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from femtools.errors import InputError, OptionsError
from femtools.fitting.checks import FitChecksOptions
from femtools.fitting.fit import FitOptions, fit_frame

#: a quick schedule on the small build's 160x120 frames, with every stage (lighting, albedo, photometric)
FAST = dict(level_schedule=("500", "full"), image_widths=(80, 160), rounds=(4, 2), iterations_per_round=(5, 3),
            appearance_levels=("last",), photometric_levels=("last",))


@pytest.fixture(scope="module")
def fb(small_build):
    from femtools.fitting.build import load_fit_build

    return load_fit_build(small_build)


@pytest.fixture(scope="module")
def frames(small_frames):
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    return list(read_synth_frames(small_frames).sequences[0].frames())


def _fit(fb, frame, **kw):
    return fit_frame(fb, frame, FitOptions(**{**FAST, **kw}))


def test_good_frames_fit_without_a_warning(fb, frames):
    # measured on these four frames: depth ratio 0.984-1.000, 79-81 % of the face's pixels paired with
    # the depth, colour standard deviation 0.108-0.110 (640x480 frames: 0.988-1.014, 76-85 %, 0.108-0.125)
    for f in frames[::3]:
        r = _fit(fb, f)
        assert r.status in ("converged", "not_converged") and r.warnings == (), (r.status, r.warnings)
        c = r.checks
        assert 0.9 < c["depth_ratio"] < 1.1 and c["depth_face_share"] > 0.7 and c["color_std"] > 0.05, c


def test_depth_scale_holds_for_turned_and_far_faces(fb, small_build, tmp_path):
    """No false alarm before the fit: 16 frames, each a new face, pose (yaw up to 60 degrees) and
    light at 0.6-1.2 m (measured: ratio 0.88-1.07, 29-47 landmarks with depth)."""
    from femtools.fitting.checks import depth_scale
    from femtools.rgbd.synth_frames import synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames
    from femtools.rgbd.synth_frames_options import preset_options

    out = tmp_path / "frames"
    synth_frames_stage(small_build, out, preset_options("small", qa=False, motion="independent", n_frames=16))
    level = fb.level("500")
    for f in read_synth_frames(out).sequences[0].frames():
        fig, warnings = depth_scale(level.model, level.semantics, f, FitChecksOptions())
        assert warnings == [] and 0.8 < fig["depth_ratio"] < 1.2, (f.index, fig, warnings)


def test_a_covered_face_is_unreliable(fb, frames):
    """Flat grey colour and a flat wall at 500 mm in front of a face at ~830 mm, the true landmarks:
    was ``converged`` (or ``not_converged``) with the face put on the wall, and no warning."""
    f = frames[0]
    covered = replace(f, rgb=np.full_like(f.rgb, 0.5), depth=np.full_like(f.depth, 500.0))
    r = _fit(fb, covered)
    assert r.status in ("unreliable", "diverged"), r.status
    text = " | ".join(r.warnings)
    assert "lies far in front of where their spread puts the face" in text, text
    assert "no face texture" in text, text
    assert r.checks["depth_ratio"] < 0.75 and r.checks["color_std"] < 0.01
    # the colour alone (good depth): only the texture warning
    grey = _fit(fb, replace(f, rgb=np.full_like(f.rgb, 0.5)))
    assert grey.status == "unreliable" and len(grey.warnings) == 1 and "no face texture" in grey.warnings[0]
    assert grey.reason == grey.warnings[0]


def test_depth_that_drops_out_is_said(fb, frames):
    f = frames[1]
    # all-zero depth in the file: NaN inside femtools, so no depth term
    r = _fit(fb, replace(f, depth=np.full_like(f.depth, np.nan)))
    assert r.status == "unreliable" and "depth" not in r.active_terms
    assert any("no valid depth" in w and "depth term dropped out" in w for w in r.warnings), r.warnings
    # the user said so: no warning
    ok = _fit(fb, f, use_depth=False, photometric_levels=())
    assert ok.status in ("converged", "not_converged") and ok.warnings == (), ok.warnings
    # landmarks 70 px (of a 640-wide image) off: no depth where they put the face
    shifted = f.with_landmarks(f.landmarks + [70.0 * f.color_camera.width / 640, 0.0], f.landmark_scheme)
    s = _fit(fb, shifted)
    assert s.status == "unreliable", s.status
    assert s.checks["depth_face_share"] < 0.5 and s.checks["n_landmarks_with_depth"] < 6, s.checks


@pytest.mark.parametrize("factor, unit", [(10.0, "1/10 mm"), (0.1, "centimetres")])
def test_depth_in_another_unit_is_refused_naming_the_depth_file(fb, frames, tmp_path, factor, unit):
    """Depth in 1/10 mm of a face at 0.8 m reads ~8000, inside the millimetre range of the values
    alone; it failed after the fit as "pixels: 2 pixels cannot determine 9 SH bands per channel"."""
    from femtools.rgbd.folder import write_folder
    from femtools.rgbd.open import open_frame

    f = frames[0]
    write_folder(tmp_path / "seq", [replace(f, depth=np.asarray(f.depth) * factor)])
    frame = open_frame(tmp_path / "seq")
    with pytest.raises(InputError, match=rf"depth[/\\]0+\.png: depth is evidently in {unit}") as exc:
        _fit(fb, frame)
    assert "femtools expects millimetres" in str(exc.value)


def test_lighting_that_drops_out_is_said(fb, frames, monkeypatch):
    """A lighting solve that refuses its pixels ends the fit with a warning, not with an input
    error naming "pixels" (which no input caused), and the photometric stage says it dropped out."""
    import femtools.fitting.fit as fit_module
    from femtools.errors import NoDataError

    def refuse(*args, **kwargs):
        raise NoDataError("pixels", "3 pixels cannot determine 9 SH bands per channel")

    monkeypatch.setattr(fit_module, "_appearance", refuse)
    r = _fit(fb, frames[0])
    assert r.status == "unreliable" and r.sh is None and "lighting" not in r.active_terms
    assert any("lighting and albedo dropped out at level full: 3 pixels" in w for w in r.warnings), r.warnings
    assert any("photometric refinement dropped out" in w for w in r.warnings), r.warnings

    # a wrong array is a bug, not missing data: it is not hidden as a dropped term
    def wrong(*args, **kwargs):
        raise InputError("pixels", "expected (k, 2) pixels, got (k, 3)")

    monkeypatch.setattr(fit_module, "_appearance", wrong)
    with pytest.raises(InputError, match="expected"):
        _fit(fb, frames[0])


def test_cli_exit_status_and_fit_json_of_an_unreliable_fit(small_build, frames, tmp_path):
    from click.testing import CliRunner

    from femtools.fitting.artifacts import read_fit
    from femtools.fitting.fit_stage import EXIT_UNRELIABLE
    from femtools.rgbd.folder import write_folder
    from femtools_cli.main import main

    f = frames[0]
    seq = write_folder(tmp_path / "seq", [replace(f, depth=np.full_like(f.depth, np.nan))])
    out = tmp_path / "fit"
    args = ["fit", str(small_build), str(seq), str(out), "--level-schedule", "500,full", "--image-widths", "80,160",
            "--rounds", "4,2", "--iterations-per-round", "5,3", "--appearance-levels", "last",
            "--photometric-levels", "last"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == EXIT_UNRELIABLE, res.output
    assert "fit: warning: no valid depth in" in res.output and "fit: status: unreliable" in res.output
    assert "the fit is unreliable" in res.output
    rec = json.loads((out / "fit.json").read_text())
    assert rec["status"] == "unreliable" and any("no valid depth" in w for w in rec["warnings"])
    assert read_fit(out).status == "unreliable"


def test_check_options_are_validated():
    for bad in (dict(depth_scale_tolerance=1.0), dict(depth_scale_tolerance=float("nan")), dict(unit_tolerance=5.0),
                dict(min_depth_face_share=1.5), dict(min_color_std=float("nan")), dict(depth_scale_tolerance=8.0),
                dict(unit_tolerance=1e300), dict(depth_scale_tolerance=float("inf"))):
        with pytest.raises(OptionsError):
            FitChecksOptions(**bad)
    assert FitOptions().checks == FitChecksOptions()
