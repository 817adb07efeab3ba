"""Focal-length estimation in the colour-only fit (``FitOptions.estimate_focal``, :mod:`femtools.fitting.focal`)
on synthetic photos of known focal (``benchmarks/focal_case.py``) of the small build."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from focal_case import photo_camera, render_photo, with_focal  # noqa: E402

from femtools.fitting.fit import FitOptions, fit_frame  # noqa: E402

F_TRUE = 600.0
#: the small build's levels 500 / 2000 at 160 / 320 px wide, stage 1 only (the appearance is not tested here)
SCHEDULE = dict(level_schedule=("500", "2000"), image_widths=(160, 320), appearance_levels=(), photometric_levels=(),
                use_depth=False)


@pytest.fixture(scope="module")
def fb(small_build):
    from femtools.fitting.build import load_fit_build

    return load_fit_build(small_build)


@pytest.fixture(scope="module")
def inputs(small_build):
    from femtools.rgbd.synth_frames import read_build

    return read_build(small_build)


def _photo(inputs, *, yaw, face_px, seed, noise_px=0.0):
    return render_photo(inputs, photo_camera(F_TRUE), yaw_deg=yaw, face_px=face_px, seed=seed, noise_px=noise_px)[0]


def test_focal_jacobian_matches_finite_differences(fb, inputs):
    from femtools.fitting.init import inner_landmarks, rigid_init
    from femtools.fitting.landmarks_depth import LandmarksDepthOptions, _Rounds, _start
    from femtools.fitting.params import pack

    lvl = fb.level("2000")
    frame = _photo(inputs, yaw=30, face_px=200, seed=1, noise_px=1.0)
    init = rigid_init(lvl.model, frame, lvl.semantics, use_depth=False)
    timings = dict.fromkeys(("init", "associate", "contours", "solve"), 0.0)
    rounds = _Rounds(lvl.model, frame, inner_landmarks(frame), lvl.semantics, LandmarksDepthOptions(use_depth=False),
                     init, False, timings, focal=True)
    x = np.append(pack(*_start(lvl.model, init)), 0.1)
    p = rounds.problem(rounds.associate(x, 0, 0.0))
    assert {"landmarks", "contours"} <= set(p.terms)
    x[:6] += np.random.default_rng(0).normal(0.0, 0.01, 6)
    J = p.jacobian(x)
    assert J.shape[1] == len(x)
    # the pose and focal columns (alpha and beta act through float32 rows: finite differences in them are noisy)
    for k in (*range(6), len(x) - 1):
        d = np.zeros(len(x))
        d[k] = 1e-6
        fd = (p.residuals(x + d) - p.residuals(x - d)) / 2e-6
        np.testing.assert_allclose(J[:, k], fd, rtol=0, atol=1e-5 * max(np.abs(fd).max(), 1.0))
    # the focal column is u - c (whitened): du/ds = fx X/Z
    assert np.abs(J[:, -1]).max() > 1.0
    # the normal equations are those of the residuals (H in the rotation's increment: compare the rest)
    ne = p(x)
    np.testing.assert_allclose(ne.cost, 0.5 * np.sum(p.residuals(x) ** 2), rtol=1e-9)
    np.testing.assert_allclose(ne.H[-1, 3:], (J.T @ J)[-1, 3:], rtol=1e-6, atol=1e-9 * np.abs(ne.H).max())


@pytest.mark.parametrize("yaw,start,seed", [(35, 0.72, 0), (40, 1.28, 1), (30, 0.75, 3)])
def test_turned_face_estimate_from_a_wrong_focal(fb, inputs, yaw, start, seed):
    frame = with_focal(_photo(inputs, yaw=yaw, face_px=240, seed=seed), start * F_TRUE)
    r = fit_frame(fb, frame, FitOptions(estimate_focal=True, **SCHEDULE))
    f = r.focal
    # measured within 13 % of the truth (1.5 sigma) over 4 faces x 4 starts; 20 % leaves a margin,
    # against the 25-28 % of the start
    assert f.used and abs(f.estimate_px / F_TRUE - 1.0) < 0.20, f
    assert 0 < f.std_log < 0.15 and f.start_px == pytest.approx(start * F_TRUE)
    assert r.camera.fx == pytest.approx(f.estimate_px) and r.camera.cx == frame.color_camera.cx
    assert r.camera.fy / r.camera.fx == pytest.approx(frame.color_camera.fy / frame.color_camera.fx)
    assert r.status in ("converged", "not_converged") and not r.warnings
    assert r.summary()["focal"]["used"] is True
    off = fit_frame(fb, frame, FitOptions(**SCHEDULE))
    # the same image in a camera of another focal: the face at a distance scaled with it
    assert r.t[2] / off.t[2] == pytest.approx(f.estimate_px / f.start_px, rel=0.15)


def test_small_frontal_face_falls_back(fb, inputs):
    frame = with_focal(_photo(inputs, yaw=0, face_px=60, seed=0), 0.72 * F_TRUE)
    off = fit_frame(fb, frame, FitOptions(**SCHEDULE))
    r = fit_frame(fb, frame, FitOptions(estimate_focal=True, **SCHEDULE))
    assert not r.focal.used and r.focal.std_log > 0.15 and np.isfinite(r.focal.estimate_px)
    assert r.camera == frame.color_camera
    assert "not estimated" in r.warnings[-1] and "focal_max_rel_std" in r.warnings[-1]
    assert r.status in ("converged", "not_converged")  # the note does not make the fit unreliable
    # the fall-back is the fit without the option
    np.testing.assert_allclose(r.alpha, off.alpha, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.t, off.t, rtol=0, atol=1e-9)


def test_frame_with_depth_ignores_the_option(fb, small_frames):
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    frame = read_synth_frames(small_frames).sequences[0].frames()[0]
    o = dict(level_schedule=("500",), image_widths=(160,), appearance_levels=(), photometric_levels=())
    r = fit_frame(fb, frame, FitOptions(estimate_focal=True, **o))
    off = fit_frame(fb, frame, FitOptions(**o))
    assert not r.focal.used and "depth" in r.focal.note and r.warnings[-1] == r.focal.note
    assert r.camera == frame.color_camera and r.status == off.status
    np.testing.assert_allclose(r.alpha, off.alpha, rtol=0, atol=1e-12)


def test_stage1_refuses_the_focal_with_depth(fb, small_frames):
    from femtools.errors import OptionsError
    from femtools.fitting.landmarks_depth import fit_landmarks_depth
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    frame = read_synth_frames(small_frames).sequences[0].frames()[0]
    lvl = fb.level("500")
    with pytest.raises(OptionsError, match="depth fixes the focal"):
        fit_landmarks_depth(lvl.model, frame, lvl.semantics, estimate_focal=True)


def test_options_check():
    from femtools.errors import OptionsError

    with pytest.raises(OptionsError, match="focal_max_rel_std"):
        FitOptions(focal_max_rel_std=0.0)


def test_cli_estimate_focal_writes_it(small_build, inputs, tmp_path):
    from click.testing import CliRunner

    from femtools.rgbd.folder import write_folder
    from femtools_cli.main import main

    frame = with_focal(_photo(inputs, yaw=35, face_px=240, seed=0), 0.72 * F_TRUE)
    folder = write_folder(tmp_path / "photo", [frame])
    out = tmp_path / "fit"
    args = ["fit", str(small_build), str(folder), str(out), "--no-use-depth", "--estimate-focal",
            "--level-schedule", "500,2000", "--image-widths", "160,320", "--appearance-levels", "",
            "--photometric-levels", ""]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "fit: focal: used True" in res.output
    rec = json.loads((out / "fit.json").read_text())
    assert rec["focal"]["used"] is True and abs(rec["focal"]["focal_px"] / F_TRUE - 1) < 0.2
    assert rec["camera"]["intrinsic_matrix"][0] == pytest.approx(rec["focal"]["focal_px"], rel=1e-6)
    # a frontal face far away: the fall-back, said in a warning
    small = with_focal(_photo(inputs, yaw=0, face_px=60, seed=0), 0.72 * F_TRUE)
    write_folder(tmp_path / "photo", [small])
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "fit: warning: the focal length was not estimated" in res.output
    assert json.loads((out / "fit.json").read_text())["focal"]["used"] is False
