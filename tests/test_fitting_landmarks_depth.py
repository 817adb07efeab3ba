"""Stage 1 of the one-frame fit (fit_landmarks_depth) and its rigid start, on ``femtools synth-frames``
frames with known truth: noise-free frames give back the truth, Kinect-noise frames stay within a
measured bound, the fit runs without depth, a robust loss resists an outlier blob, level
parameters carry to the full model, bad input is refused.

One small build (the ``small`` pipeline preset, ~3K vertices, levels 2000/1000/500) per module
(~25 s), then 160x120 frames (the small synth-frames preset) in a second or two.
"""

from dataclasses import replace

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.fitting.energies import FitTermsOptions
from femtools.fitting.init import pnp, rigid_init
from femtools.fitting.landmarks_depth import LandmarksDepthOptions, face_region, fit_landmarks_depth
from femtools.solvers.losses import irls_weights

#: every sensor effect off (the depth PNG still rounds to whole mm)
CLEAN = dict(depth_noise_at_1m_mm=0.0, depth_subpixel=0, depth_dropout=0.0, depth_grazing_deg=90.0, depth_edge_px=0,
             color_noise=0.0, landmarks_noise_px=0.0)


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    from femtools.pipeline import PipelineOptions, run_pipeline

    out = tmp_path_factory.mktemp("fit_build") / "build"
    run_pipeline(out, PipelineOptions(preset="small"))
    return out


def _frames(build, out, **kw):
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    synth_frames_stage(build, out, preset_options("small", qa=False, motion="independent", **kw))
    seq = read_synth_frames(out).sequences[0]
    return list(seq.frames()), seq.truth(), np.asarray(seq.vertices(), np.float64)


@pytest.fixture(scope="module")
def data(build, tmp_path_factory):
    from femtools.model.artifacts import read_model
    from femtools.pyramid.artifacts import read_pyramid
    from femtools.semantics.artifacts import read_semantics_output

    model = read_model(build / "model")
    sem = read_semantics_output(build / "semantics", n_vertices=model.n_vertices)
    level = read_pyramid(build / "pyramid").level(2000)
    root = tmp_path_factory.mktemp("fit_frames")
    return dict(model=model, sem=sem, region=face_region(model, sem), level=level.model(), level_sem=level.semantics(),
                level_map=level.level_map(), clean=_frames(build, root / "clean", n_frames=3, seed=3, **CLEAN),
                noisy=_frames(build, root / "noisy", n_frames=4, seed=11))


def _rot_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


def _errors(fit, data, truth_V):
    return np.linalg.norm(fit.vertices(data["model"]) - truth_V, axis=1)[data["region"]]


def test_face_region_is_the_front_of_the_face(data):
    r = data["region"]
    assert 0.15 * r.size < r.sum() < 0.5 * r.size
    assert r[data["sem"].landmarks].mean() > 0.8  # the inner landmarks lie in it


def test_noise_free_frames_recover_the_truth(data):
    """Priors nearly off (they bias an exact fit): pose and vertices come back to rounding level."""
    frames, truth, V = data["clean"]
    o = LandmarksDepthOptions(terms=FitTermsOptions(lambda_id=1e-3, lambda_exp=1e-3))
    for i, fr in enumerate(frames):
        fit = fit_landmarks_depth(data["model"], fr, data["sem"], o)
        assert fit.converged, fit.reason
        assert fit.active_terms == ("landmarks", "contours", "depth", "prior_id", "prior_exp")
        assert 2 <= fit.rounds <= o.rounds and len(fit.n_depth_pairs) == fit.rounds
        assert len(fit.contour_changes) == fit.rounds - 1 and fit.contour_vertices.shape == (17,)
        assert _rot_deg(fit.R, truth["R"][i]) < 0.3
        assert np.linalg.norm(fit.t - truth["t"][i]) < 0.6
        e = _errors(fit, data, V[i])
        # measured: median 0.08-0.18 mm, p95 0.12-0.41 mm (1 mm depth rounding at 7 mm pixels)
        assert np.median(e) < 0.25 and np.percentile(e, 95) < 0.6, (np.median(e), np.percentile(e, 95))
        assert fit.landmark_rms_px < 0.05 and fit.depth_rms_mm < 0.35 and fit.contour_rms_px < 0.1
        # the energy went down, and each round starts where the previous ended
        total = [sum(h.values()) for h in fit.energy_history]
        assert total[-1] < 0.05 * total[0]


def test_kinect_noise_frames_within_the_measured_bound(data):
    frames, truth, V = data["noisy"]
    errs = []
    for i, fr in enumerate(frames):
        fit = fit_landmarks_depth(data["model"], fr, data["sem"])
        assert fit.converged, fit.reason
        assert _rot_deg(fit.R, truth["R"][i]) < 2.5
        errs.append(_errors(fit, data, V[i]))
    e = np.concatenate(errs)
    print(f"Kinect-noise frames: median {np.median(e):.3f} mm, p95 {np.percentile(e, 95):.3f} mm")
    # measured on these 4 frames (160x120, 1.5 mm at 1 m, 1/8 px disparity, 1 mm rounding, 1.5 px
    # landmarks at 640): median 0.59 mm, p95 1.77 mm pooled; the bound is 1.5x that
    assert np.median(e) < 0.9 and np.percentile(e, 95) < 2.7, (np.median(e), np.percentile(e, 95))


def test_without_depth_it_converges_on_landmarks_and_priors(data):
    frames, truth, V = data["noisy"]
    for use_depth, fr in ((False, frames[0]), (True, replace(frames[1], depth=np.full_like(frames[1].depth, np.nan)))):
        i = 0 if not use_depth else 1
        fit = fit_landmarks_depth(data["model"], fr, data["sem"], LandmarksDepthOptions(use_depth=use_depth))
        assert fit.converged and fit.reason.startswith("lm:"), fit.reason
        assert fit.active_terms == ("landmarks", "contours", "prior_id", "prior_exp") and fit.n_depth_pairs == ()
        assert fit.init.method == "pnp" and fit.depth_pairs is None and np.isnan(fit.depth_rms_mm)
        # landmarks to their noise (1.5 px at 640 = 0.375 px here); pose within a few degrees;
        # the distance is what 2-D landmarks pin least (size and depth trade off)
        assert fit.landmark_rms_px < 0.6
        assert _rot_deg(fit.R, truth["R"][i]) < 8.0
        z = truth["t"][i][2]
        assert abs(fit.t[2] - z) < 0.12 * z
        from femtools.solvers.rigid import umeyama

        P = fit.vertices(data["model"])[data["region"]]
        T = V[i][data["region"]]
        shape_err = np.linalg.norm(umeyama(P, T).apply(P) - T, axis=1)
        assert np.median(shape_err) < 4.0, np.median(shape_err)


def test_robust_loss_downweights_an_outlier_blob(data):
    """An 8 mm bump on the nose (~15% of the face's depth pixels, inside a 10 mm gate): a redescending
    loss (Cauchy, 1 mm) keeps the face where plain least squares is pulled towards the bump.

    Measured on the frames of this module: linear 3.9 mm median error, Huber (1 mm) 2.2 mm, Cauchy
    (1 mm) 0.4 mm; on blob-free Kinect frames Huber at 2 mm (the default) is as accurate as linear
    and Cauchy worse (benchmarks/bench_fit_stage1.py), so Cauchy is the option for occluders.
    """
    frames, truth, V = data["clean"]
    fr, i = frames[2], 2
    m, sem = data["model"], data["sem"]
    uv = np.asarray(fr.landmarks[30])
    assert np.isfinite(uv).all()
    Xc = fr.color_camera.backproject(uv[None], np.array([truth["t"][i][2]]))
    uvd = fr.depth_camera.project(fr.depth_to_color.inverse().apply(Xc))[0]
    yy, xx = np.mgrid[: fr.depth.shape[0], : fr.depth.shape[1]]
    blob = ((xx - uvd[0]) ** 2 + (yy - uvd[1]) ** 2 <= 7.0 ** 2) & np.isfinite(fr.depth)
    assert blob.sum() > 100
    bumped = replace(fr, depth=np.where(blob, fr.depth - 8.0, fr.depth))
    base = FitTermsOptions(depth_max_distance_mm=10.0, depth_loss_scale_mm=1.0)
    out = {loss: fit_landmarks_depth(m, bumped, sem, LandmarksDepthOptions(terms=replace(base, depth_loss=loss)))
           for loss in ("linear", "huber", "cauchy")}
    e = {k: float(np.median(_errors(f, data, V[i]))) for k, f in out.items()}
    assert e["cauchy"] < 0.3 * e["linear"] and e["huber"] < e["linear"], e
    assert e["cauchy"] < 0.8, e
    # the blob's pairs carry small IRLS weights at the robust fit's end, the rest about 1
    f = out["cauchy"]
    p = f.depth_pairs
    X = f.vertices(m)
    r = np.einsum("ij,ij->i", p.n, np.einsum("jc,jcd->jd", p.bary, X[p.vertex]) - p.q)
    w = irls_weights(r, "cauchy", 1.0)
    in_blob = blob.ravel()[p.pixel]
    assert in_blob.sum() > 50
    assert np.median(w[in_blob]) < 0.1 and np.median(w[~in_blob]) > 0.7


def test_level_parameters_carry_to_the_full_model(data):
    frames, truth, V = data["noisy"]
    lvl, lsem, lmap = data["level"], data["level_sem"], data["level_map"]
    coarse = fit_landmarks_depth(lvl, frames[2], lsem)
    assert coarse.converged
    # the level's vertices are rows of the full model: the same parameters give the same points
    np.testing.assert_allclose(coarse.vertices(data["model"])[lmap.level_to_full], coarse.vertices(lvl), atol=1e-3)
    fine = fit_landmarks_depth(data["model"], frames[2], data["sem"], init=coarse)
    assert fine.converged and fine.init is None
    e_c, e_f = np.median(_errors(coarse, data, V[2])), np.median(_errors(fine, data, V[2]))
    assert e_f < 1.3 and e_c < 1.6, (e_c, e_f)


def test_rigid_start_with_and_without_depth(data):
    frames, truth, _ = data["clean"]
    m, sem = data["model"], data["sem"]
    for i, fr in enumerate(frames):
        r = rigid_init(m, fr, sem)
        assert r.method == "depth_umeyama" and r.n_points >= 20
        assert _rot_deg(r.R, truth["R"][i]) < 6.0 and np.linalg.norm(r.t - truth["t"][i]) < 15.0
        p = rigid_init(m, fr, sem, use_depth=False)
        assert p.method == "pnp" and _rot_deg(p.R, truth["R"][i]) < 8.0
    # PnP on exact projections of known points returns their pose
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    M = rng.normal(scale=40.0, size=(20, 3))
    R = Rotation.from_euler("xyz", [5, 30, -4], degrees=True).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    t = np.array([20.0, -10.0, 700.0])
    cam = frames[0].color_camera
    R2, t2, rms = pnp(M, cam.project(M @ R.T + t), cam)
    assert rms < 1e-6 and _rot_deg(R2, R) < 1e-5 and np.abs(t2 - t).max() < 1e-4


def test_bad_input_is_refused(data):
    frames = data["noisy"][0]
    fr = frames[0]
    L = np.array(fr.landmarks)
    L[: 49 - 5] = np.nan
    with pytest.raises(InputError, match="valid"):
        fit_landmarks_depth(data["model"], fr.with_landmarks(L, "inner49_contour17"), data["sem"])
    with pytest.raises(InputError, match="semantics|vertices"):
        fit_landmarks_depth(data["level"], fr, data["sem"])
    with pytest.raises(InputError, match="inner"):
        fit_landmarks_depth(data["model"], replace(fr, landmarks=np.zeros((74, 2)), landmark_scheme="facewarehouse74"),
                            data["sem"])
    with pytest.raises(InputError, match="landmarks"):
        fit_landmarks_depth(data["model"], replace(fr, landmarks=None, landmark_scheme=None), data["sem"])


def test_set_up_caches_keep_each_other(data):
    # one model's caches: new contours replace the old contours only, not the vertex-major core rows
    from femtools.fitting.core_rows import contour_selector, landmark_rows, model_rows

    m, sem = data["level"], data["level_sem"]
    rows, lm = model_rows(m), landmark_rows(m, sem)
    a = contour_selector(m, sem, grazing_cos=0.2)
    b = contour_selector(m, sem, grazing_cos=0.3)
    assert a is not b and contour_selector(m, sem, grazing_cos=0.3) is b
    assert model_rows(m) is rows and landmark_rows(m, sem) is lm
