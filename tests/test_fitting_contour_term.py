"""The contour term of stage 1 (femtools.fitting.energies ``contours`` block, ContourSelector,
fit_landmarks_depth's re-selection): point-to-line residuals with analytic Jacobians, the
silhouette picks at the truth, and fits at yaw 0, +-30 and +-60 degrees with and without it.

Frames are rendered here with the renderer and the rule ``femtools synth-frames`` uses (49 inner
landmark vertices, then :func:`silhouette_vertices` with the renderer's visibility and normals),
at chosen poses, on the ``small``-preset model built in memory (~3K vertices, 20 x 10 dims, <1 s)
with its synthetic semantics.
"""

from dataclasses import replace

import numpy as np
import pytest

from femtools.errors import InputError, OptionsError
from femtools.fitting.contours import ContourSelector, contour_landmarks, image_contour_normals
from femtools.fitting.energies import FitTermsOptions, FrameProblem
from femtools.fitting.init import inner_landmarks
from femtools.fitting.landmarks_depth import LandmarksDepthOptions, face_region, fit_landmarks_depth
from femtools.fitting.params import pack
from femtools.geometry.camera import Camera, Pose
from femtools.geometry.raycast import Renderer
from femtools.geometry.silhouette import silhouette_vertices
from femtools.rgbd.frame import Frame
from femtools.rgbd.synth_frames_render import project_landmarks
from femtools.solvers.lm import normal_equations

CAM = Camera.kinect_v1()
YAWS = (-60.0, -30.0, 0.0, 30.0, 60.0)


@pytest.fixture(scope="module")
def face():
    from femtools.model import BuildOptions, build_bilinear
    from femtools.semantics.synthetic import synthetic_semantics
    from femtools.synth import preset_options
    from femtools.synth.stage import generate_tensor

    template, _, tensor = generate_tensor(preset_options("small"))
    model = build_bilinear(tensor, BuildOptions(), faces=template.triangles())
    sem = synthetic_semantics(template, model.faces)
    return dict(model=model, sem=sem, region=face_region(model, sem),
                centre=model.synthesize(model.mu_alpha, model.mu_beta).mean(axis=0))


def head_pose(face, yaw, pitch=0.0, distance=800.0):
    """The mean head's centre at ``distance`` on the optical axis, turned by yaw then pitch (degrees)."""
    from scipy.spatial.transform import Rotation

    R = Pose.facing_camera(distance).R @ Rotation.from_euler("yx", [yaw, pitch], degrees=True).as_matrix()
    return Pose(R, np.array([0.0, 0.0, distance]) - R @ face["centre"])


def render(face, alpha, beta, pose, cam=CAM, *, depth=False, noise_px=0.0, rng=None):
    """A frame of the face at ``pose`` (landmarks as synth-frames places them) and the true contour picks."""
    m, sem = face["model"], face["sem"]
    V = m.synthesize(alpha, beta)
    r = Renderer(cam, m.faces)
    visible = r.visible_vertices(V, pose)
    hits = r.cast(V, pose)
    Vc = pose.apply(V)
    picks = silhouette_vertices(Vc, hits.vertex_normals, visible, sem.contours)
    idx = np.concatenate([np.where(visible[sem.landmarks], sem.landmarks, -1), picks])
    uv, kept = project_landmarks(cam, Vc, idx)
    if noise_px:
        uv = uv + rng.normal(0.0, noise_px, uv.shape)
    frame = Frame(rgb=np.zeros(cam.shape + (3,)), depth=hits.depth if depth else np.full(cam.shape, np.nan),
                  color_camera=cam, depth_camera=cam, depth_to_color=Pose(np.eye(3), np.zeros(3)), landmarks=uv,
                  landmark_scheme="inner49_contour17", max_missing_landmarks=1.0)
    return frame, kept[49:], Vc


def person(face, rng, exp=0.5):
    m = face["model"]
    return (m.mu_alpha + m.sigma_alpha * rng.normal(size=m.id_dims),
            m.mu_beta + exp * m.sigma_beta * rng.normal(size=m.exp_dims))


def rot_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


# ---------------------------------------------------------------------------------------- the term
def test_image_contour_normals():
    # points on a circle: the chord through the neighbours is perpendicular to the radius
    th = np.radians(np.linspace(-80.0, 80.0, 17))
    U = np.column_stack([300 + 100 * np.sin(th), 200 + 100 * np.cos(th)])
    N = image_contour_normals(U)
    radial = (U - [300, 200]) / 100.0
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", N, radial))[1:-1], 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0)
    # one-sided at the ends and next to a hole; a point without valid neighbours has none
    U[5] = np.nan
    U[10:12] = np.nan
    N = image_contour_normals(U)
    assert np.isnan(N[[5, 10, 11]]).all() and np.isfinite(N[[0, 4, 6, 9, 12, 16]]).all()
    t = U[1] - U[0]
    assert abs(N[0] @ t) < 1e-12 and abs(N[4] @ (U[4] - U[3])) < 1e-12 and abs(N[6] @ (U[7] - U[6])) < 1e-12
    lone = np.array([[0.0, 0.0], [np.nan, np.nan], [5.0, 5.0]])
    assert np.isnan(image_contour_normals(lone)).all()
    with pytest.raises(InputError):
        image_contour_normals(np.zeros((17, 3)))


@pytest.fixture(scope="module")
def scene(face):
    """A frame at yaw 30 (exact landmarks), its truth and its contour picks."""
    rng = np.random.default_rng(5)
    a, b = person(face, rng)
    pose = head_pose(face, 30.0, pitch=-8.0)
    frame, picks, Vc = render(face, a, b, pose)
    return dict(alpha=a, beta=b, pose=pose, frame=frame, picks=picks, x=pack(pose.R, pose.t, a, b))


def _problem(face, scene, **kw):
    opts = kw.pop("options", FitTermsOptions(lambda_id=0.5, lambda_exp=2.0))
    fr = scene["frame"]
    return FrameProblem(face["model"], CAM, face["sem"].landmarks, inner_landmarks(fr), None, opts,
                        contour_vertices=kw.pop("picks", scene["picks"]), contour_landmarks=contour_landmarks(fr),
                        **kw)


def test_contour_residuals_vanish_at_the_truth_and_slide_along_the_contour(face, scene):
    P = _problem(face, scene)
    assert P.terms == ("landmarks", "contours", "prior_id", "prior_exp")
    assert len(P.uv_c) == (scene["picks"] >= 0).sum() >= 12
    blocks = {b.name: b for b in P.blocks(scene["x"], jacobian=False)}
    # the frame's vertices come from the float32 synthesis: 1e-5 px
    assert np.abs(blocks["contours"].r).max() < 1e-4 and np.abs(blocks["landmarks"].r).max() < 1e-4
    # moving detected points along the image contour keeps their residuals (a point's normal is
    # the chord of its neighbours, left in place); across it, the residual is the offset
    U = contour_landmarks(scene["frame"])
    N = image_contour_normals(U)
    moved = np.zeros(17, bool)
    moved[2:15:2] = True
    for step, expect in ((N[:, ::-1] * [3.0, -3.0], 0.0), (-2.5 * N, 2.5)):
        V = U.copy()
        V[moved] += step[moved]
        fr = scene["frame"].with_landmarks(np.vstack([inner_landmarks(scene["frame"]), V]), "inner49_contour17")
        Q = FrameProblem(face["model"], CAM, face["sem"].landmarks, inner_landmarks(fr), None, P.options,
                         contour_vertices=scene["picks"], contour_landmarks=contour_landmarks(fr))
        r = next(b.r for b in Q.blocks(scene["x"], jacobian=False) if b.name == "contours")
        used = (scene["picks"] >= 0) & np.isfinite(N).all(axis=1)
        np.testing.assert_allclose(r[moved[used]], expect, atol=1e-4)


def test_contour_jacobians_match_central_differences(face, scene):
    """Every block's Jacobian in the increment, and the absolute Jacobian scipy sees, against differences."""
    P = _problem(face, scene, widen_below=10 ** 6)
    assert P.core.dtype == np.float64
    m = face["model"]
    rng = np.random.default_rng(2)
    x = scene["x"].copy()
    x[:3] += rng.normal(scale=0.02, size=3)
    x[3:6] += rng.normal(scale=3.0, size=3)
    x[6:] += 0.3 * np.concatenate([m.sigma_alpha, m.sigma_beta]) * rng.normal(size=m.id_dims + m.exp_dims)
    h = np.concatenate([np.full(3, 1e-6), np.full(3, 1e-4), 1e-4 * np.maximum(m.sigma_alpha, 1e-3),
                        1e-4 * np.maximum(m.sigma_beta, 1e-3)])
    for b in P.blocks(x, jacobian=True):
        J = np.zeros((b.r.size, P.n_params))
        J[:, b.cols if b.cols is not None else slice(None)] = b.J

        def r(y, name=b.name):
            return next(c.r for c in P.blocks(y, jacobian=False) if c.name == name)

        fd = np.stack([(r(P.retract(x, h[i] * e)) - r(P.retract(x, -h[i] * e))) / (2 * h[i])
                       for i, e in enumerate(np.eye(P.n_params))], axis=1)
        assert np.max(np.abs(J - fd) / (np.abs(fd).max(axis=0) + 1e-9)) < 2e-4, b.name
    Ja = P.jacobian(x)
    fd = np.stack([(P.residuals(x + h[i] * e) - P.residuals(x - h[i] * e)) / (2 * h[i])
                   for i, e in enumerate(np.eye(P.n_params))], axis=1)
    np.testing.assert_allclose(Ja, fd, atol=2e-4 * np.abs(fd).max())
    # the fused normal equations LM uses are the blocks' own
    for jac in (False, True):
        fused, generic = P(x, jac), normal_equations(P.blocks(x, jac), P.n_params)
        assert fused.cost == pytest.approx(generic.cost, rel=1e-12)
        assert fused.block_costs.keys() == generic.block_costs.keys()
        if jac:
            np.testing.assert_allclose(fused.g, generic.g, rtol=1e-10, atol=1e-10 * np.abs(generic.g).max())
            np.testing.assert_allclose(fused.H, generic.H, rtol=1e-10, atol=1e-10 * np.abs(generic.H).max())


def test_scipy_least_squares_agrees_with_lm_on_the_contour_problem(face, scene):
    from scipy.optimize import least_squares

    from femtools.solvers.lm import LMOptions, levenberg_marquardt

    P = _problem(face, scene, options=FitTermsOptions(lambda_id=0.1, lambda_exp=0.1), widen_below=10 ** 6)
    x0 = scene["x"].copy()
    x0[:3] += [0.03, -0.04, 0.01]
    x0[3:6] += [5.0, -4.0, 20.0]
    lm = levenberg_marquardt(P, x0, retract=P.retract, options=LMOptions(max_iter=200, ftol=1e-14, xtol=1e-14,
                                                                         gtol=1e-14))
    sp = least_squares(P.residuals, x0, jac=P.jacobian, method="trf", x_scale="jac", ftol=1e-14, xtol=1e-14,
                       gtol=1e-14, max_nfev=400)
    assert lm.converged
    assert lm.cost == pytest.approx(sp.cost, rel=1e-7)
    np.testing.assert_allclose(P.posed(lm.x), P.posed(sp.x), atol=1e-3)


def test_missing_points_unpicked_lines_and_the_switch(face, scene):
    U = contour_landmarks(scene["frame"])
    picks = scene["picks"].copy()
    n0 = int(((picks >= 0) & np.isfinite(image_contour_normals(U)).all(axis=1)).sum())
    picks[3] = -1
    P = _problem(face, scene, picks=picks)
    assert len(P.uv_c) == n0 - (scene["picks"][3] >= 0)
    L = np.vstack([inner_landmarks(scene["frame"]), U])
    L[49 + 8] = np.nan  # the chin: its neighbours lose a side (one-sided normals), itself is skipped
    fr = scene["frame"].with_landmarks(L, "inner49_contour17")
    Q = FrameProblem(face["model"], CAM, face["sem"].landmarks, inner_landmarks(fr), None, FitTermsOptions(),
                     contour_vertices=scene["picks"], contour_landmarks=contour_landmarks(fr))
    assert len(Q.uv_c) == n0 - 1
    off = FrameProblem(face["model"], CAM, face["sem"].landmarks, inner_landmarks(fr), None,
                       FitTermsOptions(use_contours=False), contour_vertices=scene["picks"],
                       contour_landmarks=contour_landmarks(fr))
    assert "contours" not in off.terms and len(off.uv_c) == 0
    with pytest.raises(InputError):
        _problem(face, scene, picks=scene["picks"][:5])
    with pytest.raises(OptionsError):
        FitTermsOptions(contour_sigma_px=0.0)
    with pytest.raises(OptionsError):
        LandmarksDepthOptions(contour_visibility="zbuffer")
    assert FitTermsOptions().contour_sigma_for(CAM.scaled(0.25)) == pytest.approx(0.5)


# ---------------------------------------------------------------------------------------- the picks
@pytest.mark.parametrize("yaw", YAWS)
def test_picks_at_the_truth_match_the_frames(face, yaw):
    """Ray-cast visibility: the frame's own picks, exactly; back-face visibility: nearly, never across sides."""
    m, sem = face["model"], face["sem"]
    sel = ContourSelector(m, sem.contours)
    rng = np.random.default_rng(int(yaw) + 100)
    V0 = m.synthesize(m.mu_alpha, m.mu_beta)
    agree = total = 0
    for pitch in (-10.0, 10.0):
        a, b = person(face, rng)
        pose = head_pose(face, yaw, pitch)
        _, truth, _ = render(face, a, b, pose)
        visible = Renderer(CAM, m.faces).visible_vertices(m.synthesize(a, b), pose)
        ray = sel.select(a, b, pose.R, pose.t, visibility="raycast", visible=visible)
        seen = truth >= 0
        np.testing.assert_array_equal(ray[seen], truth[seen])
        back = sel.select(a, b, pose.R, pose.t)
        assert sel.on_lines(back) and sel.on_lines(ray)
        agree += int((back[seen] == truth[seen]).sum())
        total += int(seen.sum())
        for p in (ray, back):  # each line's pick on the subject's own side (model x of the mean face)
            assert (V0[p[:8][p[:8] >= 0], 0] < 0).all() and (V0[p[9:][p[9:] >= 0], 0] > 0).all()
    # measured over these frames: 94-100% of the visible lines agree (the rest one vertex along
    # the line, where the ray grazes past a triangle facing away)
    assert agree >= 0.85 * total, (agree, total)


def test_selector_on_lines_rejects_foreign_picks(face):
    sel = ContourSelector(face["model"], face["sem"].contours)
    good = np.array([c[len(c) // 2] for c in face["sem"].contours])
    assert sel.on_lines(good) and sel.on_lines(np.full(17, -1))
    assert not sel.on_lines(good[::-1]) and not sel.on_lines(good[:16]) and not sel.on_lines(good + 0.5)


# ---------------------------------------------------------------------------------------- the fits
def _fit_errors(face, fit, Vc):
    from femtools.solvers.rigid import umeyama

    P = fit.vertices(face["model"])[face["region"]]
    T = Vc[face["region"]]
    # shape after a rigid alignment: what 2-D landmarks determine (distance and size trade off)
    return float(np.median(np.linalg.norm(umeyama(P, T).apply(P) - T, axis=1)))


@pytest.fixture(scope="module")
def landmark_fits(face):
    """Fits without depth of 6 noisy frames (1.5 px) per yaw, with and without contours (~4 s)."""
    m = face["model"]
    out = {}
    for yaw in YAWS:
        rng = np.random.default_rng(int(abs(yaw)) * 3 + (yaw < 0))
        rows = []
        for _ in range(6):
            a, b = person(face, rng)
            pose = head_pose(face, yaw, rng.uniform(-10.0, 10.0), distance=rng.uniform(700.0, 1000.0))
            frame, truth, Vc = render(face, a, b, pose, noise_px=1.5, rng=rng)
            fits = {on: fit_landmarks_depth(m, frame, face["sem"], LandmarksDepthOptions(
                use_depth=False, terms=FitTermsOptions(use_contours=on))) for on in (True, False)}
            rows.append(dict(pose=pose, truth=truth, Vc=Vc, frame=frame, fits=fits))
        out[yaw] = rows
    return out


def test_landmark_fit_with_contours_at_least_as_accurate(face, landmark_fits):
    """Rotation and shape (after a rigid alignment) with contours no worse than without: pooled over
    yaw 0, +-30, +-60, and per yaw within a margin (6 frames each are noisy: at -60 degrees on this
    20 x 10 model, with 7 lines hidden, the shape is as often better as worse)."""
    err = {True: {}, False: {}}
    for yaw, rows in landmark_fits.items():
        for on in (True, False):
            err[on][yaw] = np.array([(rot_deg(r["fits"][on].R, r["pose"].R), _fit_errors(face, r["fits"][on], r["Vc"]))
                                     for r in rows])
        for r in rows:
            fit = r["fits"][True]
            assert fit.converged and fit.reason.startswith("lm:"), fit.reason
            assert fit.active_terms == ("landmarks", "contours", "prior_id", "prior_exp")
            assert 1 <= fit.rounds <= 3 and len(fit.contour_changes) <= 3
            assert fit.contour_rms_px < 3.0 and fit.landmark_rms_px < 3.0
            off = r["fits"][False]
            assert off.rounds == 1 and off.contour_vertices is None and np.isnan(off.contour_rms_px)
            assert "contours" not in off.active_terms
        on, off = err[True][yaw].mean(axis=0), err[False][yaw].mean(axis=0)
        print(f"yaw {yaw:+.0f}: rotation {on[0]:.2f} vs {off[0]:.2f} deg, shape {on[1]:.3f} vs {off[1]:.3f} mm")
        assert on[0] <= off[0] + 0.5 and on[1] <= off[1] + 0.15, (yaw, on, off)
    on = np.concatenate(list(err[True].values())).mean(axis=0)
    off = np.concatenate(list(err[False].values())).mean(axis=0)
    # measured (8 frames per yaw): rotation 1.83 vs 2.45 deg, shape 1.21 vs 1.28 mm; at the 2K level of
    # the default build 2.14 vs 2.71 deg, 1.55 vs 1.73 mm
    assert on[0] < off[0] and on[1] < off[1], (on, off)


@pytest.mark.parametrize("yaw", (-60.0, 60.0))
def test_left_and_right_never_exchanged_at_60_degrees(face, landmark_fits, yaw):
    m = face["model"]
    V0 = m.synthesize(m.mu_alpha, m.mu_beta)
    for r in landmark_fits[yaw]:
        fit = r["fits"][True]
        p = fit.contour_vertices
        for k, v in enumerate(p):
            assert v == -1 or v in face["sem"].contours[k]
        # each line's pick on its own side of the face, and the right ones left of the left ones in the image
        assert (V0[p[:8][p[:8] >= 0], 0] < 0).all() and (V0[p[9:][p[9:] >= 0], 0] > 0).all()
        uv = CAM.project(fit.pose.apply(m.synthesize(fit.alpha, fit.beta)[np.maximum(p, 0)]))
        for k in range(8):
            if p[k] >= 0 and p[16 - k] >= 0:
                assert uv[k, 0] < uv[16 - k, 0], (yaw, k)
        # the fitted picks are the truth's but for a vertex or so along some lines
        seen = (r["truth"] >= 0) & (p >= 0)
        assert (p[seen] == r["truth"][seen]).mean() >= 0.5


def test_warm_start_reuses_the_picks_of_a_previous_fit(face, landmark_fits, monkeypatch):
    """Tracking: a fit started from the previous frame's fit takes its picks for the first round
    (one selection fewer) and ends where a fit from the rigid start does."""
    from scipy.spatial.transform import Rotation

    m = face["model"]
    r = landmark_fits[30.0][0]
    prev = r["fits"][True]
    # the next frame: 2 degrees more yaw, 3 mm to the side
    pose = Pose(r["pose"].R @ Rotation.from_euler("y", 2.0, degrees=True).as_matrix(), r["pose"].t + [3.0, 0, 0])
    frame, truth, Vc = render(face, prev.alpha, prev.beta, pose, noise_px=1.5, rng=np.random.default_rng(3))
    calls = []
    select = ContourSelector.select
    monkeypatch.setattr(ContourSelector, "select", lambda self, *a, **k: calls.append(1) or select(self, *a, **k))
    o = LandmarksDepthOptions(use_depth=False)
    warm = fit_landmarks_depth(m, frame, face["sem"], o, init=prev)
    n_warm = len(calls)
    cold = fit_landmarks_depth(m, frame, face["sem"], o)
    assert warm.converged and warm.init is None and warm.active_terms == cold.active_terms
    assert n_warm == len(warm.contour_changes) >= 1  # every selection compared with the reused picks
    assert warm.iterations <= cold.iterations
    assert np.abs(warm.vertices(m) - cold.vertices(m))[face["region"]].max() < 1.0
    # picks that are not on their own lines (here: mirrored) fail the test and are picked afresh
    calls.clear()
    again = fit_landmarks_depth(m, frame, face["sem"], o, init=replace(prev, contour_vertices=prev.contour_vertices[::-1]))
    assert len(calls) == len(again.contour_changes) + 1


def test_depth_fit_with_contours(face):
    """With depth (160x120, exact), the contours are picked by ray cast each round and fitted with the rest."""
    cam = Camera.kinect_v1().scaled(0.25)
    rng = np.random.default_rng(11)
    a, b = person(face, rng)
    pose = head_pose(face, 30.0, 5.0, distance=800.0)
    frame, truth, Vc = render(face, a, b, pose, cam, depth=True)
    m = face["model"]
    fits = {on: fit_landmarks_depth(m, frame, face["sem"], LandmarksDepthOptions(
        terms=FitTermsOptions(use_contours=on, lambda_id=1e-3, lambda_exp=1e-3))) for on in (True, False)}
    fit = fits[True]
    assert fit.converged and fit.active_terms == ("landmarks", "contours", "depth", "prior_id", "prior_exp")
    assert len(fit.contour_changes) == fit.rounds - 1 and fit.contour_rms_px < 0.1
    seen = truth >= 0
    assert (fit.contour_vertices[seen] == truth[seen]).mean() >= 0.8
    e = {on: np.median(np.linalg.norm(f.vertices(m) - Vc, axis=1)[face["region"]]) for on, f in fits.items()}
    assert e[True] < 0.5 and e[True] <= e[False] + 0.05, e
