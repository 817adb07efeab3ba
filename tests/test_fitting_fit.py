"""The whole one-frame fit (`fit_frame`, `femtools fit`) on synth-frames frames with known truth,
made from the small build: the hierarchy carries parameters unchanged, the outputs, bad input."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from femtools.errors import InputError, OptionsError
from femtools.fitting.fit import FitOptions, fit_frame

#: the small build's pyramid is 2000 / 1000 / 500 vertices and its frames are 160 x 120
SCHEDULE = dict(level_schedule=("500", "2000", "full"), image_widths=(80, 160), rounds=(5, 2),
                iterations_per_round=(6, 4, 3), appearance_levels=("first", "full"))


def _options(**kw):
    return FitOptions(**{**SCHEDULE, "photometric_levels": (), **kw})


@pytest.fixture(scope="module")
def fb(small_build):
    from femtools.fitting.build import load_fit_build

    return load_fit_build(small_build)


@pytest.fixture(scope="module")
def seq(small_frames):
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    s = read_synth_frames(small_frames).sequences[0]
    return {"frames": list(s.frames()), "V": np.asarray(s.vertices(), np.float64), "dir": s.frames_dir}


@pytest.fixture(scope="module")
def fitted(fb, seq):
    return fit_frame(fb, seq["frames"][0], _options())


def _err(fb, fit, V_true):
    e = np.linalg.norm(fit.vertices(fb.full.model) - V_true, axis=1)[fb.full.face_region]
    return float(np.median(e)), float(np.percentile(e, 95))


def test_fit_recovers_truth_and_reports_every_level(fb, seq, fitted):
    med, p95 = _err(fb, fitted, seq["V"][0])
    # measured 0.43 / 2.1 mm on this 160x120 Kinect-noise frame (0.43-0.98 / 1.6-3.0 over the four)
    assert med < 1.5 and p95 < 4.0, (med, p95)
    assert fitted.status != "diverged"
    assert [lv.level for lv in fitted.levels] == ["500", "2000", "full"]
    assert [lv.image_size for lv in fitted.levels] == [(80, 60), (160, 120), (160, 120)]
    assert {"landmarks", "contours", "depth", "prior_id", "prior_exp", "lighting", "albedo"} <= set(fitted.active_terms)
    assert fitted.sh.shape == (9, 3) and np.isfinite(fitted.albedo_coeffs).all()  # order 2 by default
    for lv in fitted.levels:
        assert lv.timings["stage1"] > 0 and lv.stage1.energy_history


def test_parameters_carry_from_level_to_level_unchanged(fb, fitted):
    # a level's vertices are rows of the full model: the same (alpha, beta) give the same points,
    # up to the float32 rounding of a product summed in another order (bound: tests/tolerances.py)
    from tolerances import synthesis_atol

    for lv in fitted.levels[:-1]:
        level = fb.level(lv.level)
        p = lv.last
        np.testing.assert_allclose(level.model.synthesize(p.alpha, p.beta),
                                   fb.full.model.synthesize(p.alpha, p.beta)[level.level_to_full],
                                   atol=synthesis_atol(fb.full.model, p.alpha, p.beta))
    # and each level starts exactly where the previous one ended: no rigid re-initialisation, and the
    # first energy of level k+1 is evaluated at level k's last parameters (the priors, functions of
    # alpha and beta alone, have the same value there)
    for a, b in zip(fitted.levels, fitted.levels[1:]):
        assert b.stage1.init is None
        end, start = a.last.energy_history[-1], b.stage1.energy_history[0]
        for term in ("prior_id", "prior_exp"):
            assert start[term] == pytest.approx(end[term], rel=1e-9, abs=1e-12), term


def test_without_depth_says_so(fb, seq):
    f = seq["frames"][1]
    nodepth = replace(f, depth=np.full_like(f.depth, np.nan))
    r = fit_frame(fb, nodepth, _options(appearance_levels=()))
    assert "depth" not in r.active_terms and "landmarks" in r.active_terms
    assert np.isnan(r.depth_rms_mm)
    # fit.json is strict JSON: the missing figure is null, not NaN
    from femtools.fitting.fit_stage import fit_record

    rec = fit_record(r, nodepth, "build")
    assert rec["depth_rms_mm"] is None and rec["frame"]["has_depth"] is False
    json.dumps(rec, allow_nan=False)
    # off by option: no stage fits the depth, the photometric refinement neither; without depth the
    # refinement runs only when asked for (it trades distance against shading)
    r2 = fit_frame(fb, f, _options(use_depth=False, photometric_levels=("last",)))
    assert "depth" not in r2.active_terms and "photometric" not in r2.active_terms
    r3 = fit_frame(fb, f, _options(use_depth=False, photometric_levels=("last",), photometric_without_depth=True))
    assert "depth" not in r3.active_terms and "photometric" in r3.active_terms


def test_bad_frames_are_refused(fb, seq):
    f = seq["frames"][0]
    with pytest.raises(InputError, match=r"femtools\[detect\]"):
        fit_frame(fb, replace(f, landmarks=None, landmark_scheme=None), _options())
    L = np.full_like(f.landmarks, np.nan)
    L[:5] = f.landmarks[:5]
    with pytest.raises(InputError, match="at least 6"):
        fit_frame(fb, f.with_landmarks(L, f.landmark_scheme), _options())
    with pytest.raises(InputError, match="outside the image"):
        fit_frame(fb, f.with_landmarks(f.landmarks + 1000.0, f.landmark_scheme), _options())


def test_options_are_checked():
    from femtools.fitting.fit import image_scale

    with pytest.raises(OptionsError, match="auto stands alone"):
        FitOptions(level_schedule=("auto", "full"))
    with pytest.raises(OptionsError, match="not in level_schedule"):
        FitOptions(level_schedule=("2000", "full"), appearance_levels=("8000",), photometric_levels=())
    with pytest.raises(OptionsError, match="twice"):
        FitOptions(level_schedule=("2000", "2k"))
    for bad in (-1.0, float("nan")):
        with pytest.raises(OptionsError, match="occlusion_mm"):
            FitOptions(occlusion_mm=bad)
    assert [image_scale(640, w) for w in (160, 320, 640, 1000)] == [0.25, 0.5, 1.0, 1.0]
    assert image_scale(160, 160) == 1.0 and image_scale(170, 80) == 0.5


def test_image_levels_are_whole_reductions_of_the_finest():
    """A 640-wide frame keeps its halvings; a 12 MP photo is fitted at 571 and 142 px (at most the
    targets, so it costs no more than a 640-wide frame), every coarser level a whole reduction of the
    finest (read from the photo once); a width a reduction would cut below 3/4 of the target stays."""
    from femtools.fitting.fit_options import image_scales

    assert image_scales(640, [160, 640]) == [0.25, 1.0]
    assert image_scales(1280, [160, 640]) == [0.125, 0.5]
    k = [round(1 / s) for s in image_scales(4000, [160, 640])]
    assert k == [28, 7] and 480 <= 4000 // k[1] <= 640 and 120 <= 4000 // k[0] <= 160
    assert image_scales(900, [640]) == [1.0] and image_scales(1000, [640]) == [0.5]
    for w in (512, 1000, 3024, 4032, 6000):
        ks = [round(1 / s) for s in image_scales(w, [160, 320, 640])]
        assert all(x % ks[-1] == 0 for x in ks), (w, ks)
        for x, t in zip(ks, (160, 320, 640)):
            assert 0.75 * min(t, w) <= w // x <= max(t, w // ks[-1] if x == ks[-1] else t), (w, ks)


def test_auto_schedule_is_every_level_coarse_to_fine(fb):
    # without a frame size every level; with one, only the coarsest level of each image size (the
    # first always), and the second too when every level sees one image (a small frame)
    assert [n for n, _ in FitOptions().schedule(fb)] == ["500", "1000", "2000", "full"]
    assert FitOptions().schedule(fb, 160) == [("500", 1.0), ("1000", 1.0)]
    assert FitOptions().schedule(fb, 640) == [("500", 0.25), ("1000", 1.0)]
    assert FitOptions(image_widths=(160, 320, 640)).schedule(fb, 640) == [("500", 0.25), ("1000", 0.5),
                                                                          ("2000", 1.0)]
    assert FitOptions(level_schedule=("1000", "full")).schedule(fb, 640) == [("1000", 0.25), ("full", 1.0)]
    assert FitOptions(level_schedule=("1000", "full"), image_widths=(160, 320)).schedule(fb, 640) == \
        [("1000", 0.25), ("full", 0.5)]
    # a schedule shorter than the widths takes the last ones: a one-level (flat) fit sees the whole frame
    assert FitOptions(level_schedule=("full",)).schedule(fb, 640) == [("full", 1.0)]
    assert FitOptions(level_schedule=("full",), image_widths=(160,)).schedule(fb, 640) == [("full", 0.25)]
    assert FitOptions(level_schedule=("1000", "full"), image_widths=(80, 160, 320)).schedule(fb, 640) == \
        [("1000", 0.25), ("full", 0.5)]


def test_build_without_pyramid_names_what_to_run(small_build, tmp_path):
    import shutil

    from femtools.fitting.build import load_fit_build

    b = tmp_path / "b"
    for sub in ("model", "semantics", "transfer"):
        shutil.copytree(small_build / sub, b / sub)
    with pytest.raises(InputError, match="femtools decimate"):
        load_fit_build(b)
    shutil.rmtree(b / "semantics")
    with pytest.raises(InputError, match="femtools semantics"):
        load_fit_build(b)


def test_stage_writes_outputs_and_cli_exit_status(small_build, seq, tmp_path):
    from click.testing import CliRunner

    from femtools.fitting.artifacts import read_fit
    from femtools.fitting.fit_stage import EXIT_DIVERGED
    from femtools_cli.main import main

    out = tmp_path / "fit"
    args = ["fit", str(small_build), str(seq["dir"]), str(out), "--level-schedule", "500,2000,full",
            "--image-widths", "80,160", "--rounds", "5,2", "--iterations-per-round", "6,4,3",
            "--appearance-levels", "first,last", "--photometric-levels", ""]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "fit: status:" in res.output and "active_terms: landmarks" in res.output
    for name in ("fit.json", "parameters.npz", "fit.obj", "fit.mtl", "texture.png", "shaded.png", "options.json",
                 "qa/index.html", "qa/figures/overlay.png", "qa/figures/landmarks.png", "qa/figures/depth_residual.png",
                 "qa/figures/albedo_lighting.png", "qa/figures/energy.png"):
        assert (out / name).is_file(), name
    rec = json.loads((out / "fit.json").read_text())
    assert rec["status"] in ("converged", "not_converged")
    assert [lv["level"] for lv in rec["levels"]] == ["500", "2000", "full"]
    assert len(rec["parameters"]["alpha"]) > 0 and rec["camera"]["width"] == 160
    back = read_fit(out)
    np.testing.assert_allclose(back.alpha, rec["parameters"]["alpha"])
    # a diverged fit: written, marked, and a non-zero exit
    res = CliRunner().invoke(main, args + ["--max-landmark-rms-px", "0.001"])
    assert res.exit_code == EXIT_DIVERGED, res.output
    assert "diverged" in res.output
    assert json.loads((out / "fit.json").read_text())["status"] == "diverged"


def test_frame_pyramid_keeps_geometry_consistent(seq):
    from femtools.fitting.frame_pyramid import downsample_frame

    f = seq["frames"][0]
    h = downsample_frame(f, 0.5)
    assert h.rgb.shape == (60, 80, 3) and h.depth.shape == (f.depth.shape[0] // 2, f.depth.shape[1] // 2)
    # a 3-D point projects onto the half image where its full-size projection maps
    P = np.array([[10.0, -20.0, 900.0], [-35.0, 15.0, 1000.0]])
    np.testing.assert_allclose(h.color_camera.project(P), (f.color_camera.project(P) + 0.5) / 2 - 0.5, atol=1e-9)
    ok = np.isfinite(f.landmarks).all(axis=1)
    np.testing.assert_allclose(h.landmarks[ok], (f.landmarks[ok] + 0.5) / 2 - 0.5)
    # a block across a depth edge is not averaged into a point on neither surface
    d = np.full((4, 4), 800.0)
    d[:, 1::2] = 1200.0
    g = replace(f, depth=np.pad(d, ((0, f.depth.shape[0] - 4), (0, f.depth.shape[1] - 4)), constant_values=np.nan))
    assert np.isnan(downsample_frame(g, 0.5).depth[:2, :2]).all()
    with pytest.raises(InputError, match="1 / k"):
        downsample_frame(f, 0.3)


def test_photometric_refinement_ends_the_fit(fb, seq, fitted):
    r = fit_frame(fb, seq["frames"][0], _options(photometric_levels=("last",)))
    last = r.levels[-1]
    assert last.photometric is not None and "photometric" in r.active_terms
    assert last.photometric.init is None and last.photometric.energy_history
    med, p95 = _err(fb, r, seq["V"][0])
    med0, p950 = _err(fb, fitted, seq["V"][0])
    # measured on the four 160x120 frames: median 0.43/0.54/0.45/0.98 -> 0.40/0.47/0.39/0.70 mm
    assert med < med0 and p95 <= p950 + 0.2, (med, med0, p95, p950)


def test_status_is_the_last_stage_of_the_last_level():
    """A stage 1 that ends its rounds before the photometric refinement is only that stage's start:
    the fit has converged when its last stage has."""
    from types import SimpleNamespace

    from femtools.fitting.fit import LevelFit, _status
    from femtools.geometry.camera import Camera

    cam = Camera(fx=500.0, fy=500.0, cx=319.5, cy=239.5, width=640, height=480)

    def stage(converged):
        return SimpleNamespace(R=np.eye(3), t=np.zeros(3), alpha=np.zeros(2), beta=np.zeros(2), converged=converged,
                               reason="converged" if converged else "rounds", landmark_rms_px=1.0, depth_rms_mm=1.0)

    o = FitOptions()
    with_photo = LevelFit("4000", 4000, (640, 480), stage(False), None, stage(True))
    assert _status([with_photo], o, cam)[:2] == ("converged", "4000:photometric converged")
    stuck = LevelFit("4000", 4000, (640, 480), stage(True), None, stage(False))
    assert _status([stuck], o, cam)[:2] == ("not_converged", "out of iterations in 4000:photometric")
    alone = LevelFit("4000", 4000, (640, 480), stage(False))
    assert _status([alone], o, cam)[:2] == ("not_converged", "out of iterations in 4000:stage1")
    # the coarse levels' budgets do not count
    assert _status([alone, with_photo], o, cam)[0] == "converged"


def test_appearance_keeps_the_face_when_the_depth_covers_all_of_it(fb, seq, fitted):
    """The occlusion test leaves out the face pixels whose depth lies in front of the model; when
    that would leave too few for the lighting (here every pixel: the depth moved 60 mm nearer) the
    appearance fit keeps them all rather than fail."""
    from femtools.fitting.fit import _appearance

    f = seq["frames"][0]
    level = fb.full
    near = replace(f, depth=np.asarray(f.depth) - 60.0)
    last = fitted.levels[-1].stage1
    o = _options()
    app = _appearance(level, near, last, o, None, None)
    ref = _appearance(level, f, last, o, None, None)
    assert app.lighting.n_pixels == ref.lighting.n_pixels > 100
    # and with the test off, the same pixels again
    off = _appearance(level, near, last, replace(o, occlusion_mm=0.0), None, None)
    assert off.lighting.n_pixels == ref.lighting.n_pixels


def test_non_finite_parameters_are_a_diverged_fit_not_an_input_error(fb, seq, monkeypatch):
    """A fit whose parameters went non-finite is diverged (written, exit 4); the checks of an
    unreliable fit must not turn it into an InputError ('pose: t must be 3 finite numbers')."""
    import dataclasses

    from femtools.fitting import fit as fit_module

    real = fit_module._fit_level

    def blown_up(*args, **kwargs):
        lf = real(*args, **kwargs)
        s1 = dataclasses.replace(lf.stage1, t=np.full(3, np.nan))
        return dataclasses.replace(lf, stage1=s1, appearance=None, photometric=None)

    monkeypatch.setattr(fit_module, "_fit_level", blown_up)
    r = fit_frame(fb, seq["frames"][0], _options(level_schedule=("500",), appearance_levels=()))
    assert r.status == "diverged" and "not finite" in r.reason
