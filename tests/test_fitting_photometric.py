"""Photometric refinement (femtools.fitting.photometric, stage 5 of paper III-A) on a scene with known
truth: the conftest ``small_registration_case`` model (~3K vertices) posed, shaded with a textured
per-vertex albedo under order-2 SH, and rendered by the ray-cast renderer at 320x240 (depth at
160x120 in its own camera). Analytic Jacobians against central differences for every sample kind,
the residual exact at the truth, recovery from a perturbed start with the cost never increasing,
scipy ``least_squares`` reaching the same cost, bad input refused.
"""

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from femtools.errors import InputError, OptionsError
from femtools.fitting.build import FitLevel
from femtools.fitting.energies import FitTermsOptions, FrameProblem
from femtools.fitting.params import pack, unpack
from femtools.fitting.photometric import PhotometricOptions, PhotometricProblem, refine_photometric
from femtools.fitting.photometric_samples import SAMPLE_KINDS, ColorImage, color_samples
from femtools.geometry import sh
from femtools.geometry.camera import Camera, Pose
from femtools.geometry.raycast import Renderer
from femtools.geometry.surface import vertex_normals
from femtools.rgbd.frame import Frame
from femtools.solvers.lm import LMOptions, levenberg_marquardt

CAM = Camera(fx=290.0, fy=290.0, cx=159.5, cy=119.5, width=320, height=240)
#: priors nearly off: they bias an exact fit
TERMS = FitTermsOptions(lambda_id=1e-3, lambda_exp=1e-3)


@pytest.fixture(scope="module")
def scene(small_registration_case):
    from scipy.spatial.transform import Rotation

    m = small_registration_case.model
    rng = np.random.default_rng(7)
    a = m.mu_alpha + 0.8 * m.sigma_alpha * rng.normal(size=m.id_dims)
    b = m.mu_beta + 0.8 * m.sigma_beta * rng.normal(size=m.exp_dims)
    V, V0 = m.synthesize(a, b), m.synthesize(m.mu_alpha, m.mu_beta)
    R = Rotation.from_euler("xyz", [8.0, -20.0, 3.0], degrees=True).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    t = np.array([5.0, -5.0, 600.0]) - R @ V.mean(axis=0)
    pose = Pose(R, t)
    d_cam = Camera(fx=145.0, fy=145.0, cx=79.5, cy=59.5, width=160, height=120)
    d2c = Pose(Rotation.from_rotvec([0.004, -0.003, 0.002]).as_matrix(), np.array([-25.0, 0.0, 0.0]))
    # texture on the mean shape (it moves with the face), a few mm to cm across
    albedo = np.clip(np.array([0.62, 0.48, 0.42]) + 0.18 * np.sin(V0[:, :1] / 7.0) * np.cos(V0[:, 1:2] / 9.0)
                     + 0.05 * np.sin(V0[:, 2:3] / 5.0 + np.arange(3)), 0.05, 0.95)
    light = sh.ambient_directional(0.45, (0.3, -0.4, -0.8), 0.55, 2)
    rgb = Renderer(CAM, m.faces).render(V, pose, albedo=albedo, coeffs=light, background=0.3).color
    assert 0.0 <= rgb.min() and rgb.max() <= 1.0
    depth = Renderer(d_cam, m.faces).cast(V, d2c.inverse().compose(pose)).depth
    lv = rng.choice(np.flatnonzero(Renderer(CAM, m.faces).visible_vertices(V, pose)), 49, replace=False)
    L = np.full((66, 2), np.nan)
    L[:49] = CAM.project(pose.apply(V[lv]))
    frame = Frame(rgb=rgb, depth=depth, color_camera=CAM, depth_camera=d_cam, depth_to_color=d2c, landmarks=L,
                  landmark_scheme="inner49_contour17", max_missing_landmarks=1.0)
    region = vertex_normals(V0, m.faces)[:, 2] > 0.3  # the front of the head
    level = FitLevel("test", m, SimpleNamespace(landmarks=lv), None, None, np.arange(m.n_vertices), region)
    return SimpleNamespace(model=m, x=pack(R, t, a, b), V=V, pose=pose, frame=frame, level=level, albedo=albedo,
                           light=light, truth=pose.apply(V))


def _perturbed(s, seed=1, scale=1.0):
    rng = np.random.default_rng(seed)
    m = s.model
    x = s.x.copy()
    x[:3] += scale * rng.normal(scale=0.01, size=3)
    x[3:6] += scale * rng.normal(scale=1.5, size=3)
    x[6:6 + m.id_dims] += scale * 0.3 * m.sigma_alpha * rng.normal(size=m.id_dims)
    x[6 + m.id_dims:] += scale * 0.3 * m.sigma_beta * rng.normal(size=m.exp_dims)
    return x


def _start(s, x):
    R, t, a, b = unpack(x, s.model)
    return SimpleNamespace(R=R, t=t, alpha=a, beta=b)


def _problem(s, kind="pixel", x=None, options=None, terms=TERMS, pairs=None, max_samples=0, landmarks=True):
    """A problem at ``x``'s samples, every core row in float64 (exact arithmetic for differences)."""
    m = s.model
    o = options or PhotometricOptions(samples=kind, max_samples=max_samples)
    R, t, a, b = unpack(s.x if x is None else x, m)
    samples = color_samples(Renderer(CAM, m.faces), m.synthesize(a, b), Pose(R, t), s.level.face_region,
                            kind=o.samples, min_view_cos=o.min_view_cos, max_samples=o.max_samples)
    L = s.frame.landmarks[:49] if landmarks else np.full((49, 2), np.nan)
    base = FrameProblem(m, CAM, s.level.semantics.landmarks, L, pairs, terms, widen_below=10 ** 6)
    return PhotometricProblem(base, ColorImage(s.frame.rgb, o.smooth_px), samples, s.albedo, s.light, o,
                              widen_below=10 ** 6)


def _vertex_error(s, fit):
    """Median and p95 vertex error (mm) over the face region of anything with ``R, t, alpha, beta``."""
    V = s.model.synthesize(fit.alpha, fit.beta) @ fit.R.T + fit.t
    e = np.linalg.norm(V - s.truth, axis=1)[s.level.face_region]
    return float(np.median(e)), float(np.percentile(e, 95))


@pytest.mark.parametrize("kind", SAMPLE_KINDS)
def test_jacobian_matches_central_differences(scene, kind):
    s = scene
    x = _perturbed(s)
    # samples made at the truth, differentiated elsewhere: a point sample starts at its pixel's
    # centre, where the bilinear image has a kink (the one-sided derivative is what LM gets there)
    P = _problem(s, kind, max_samples=300)
    assert P.core.dtype == np.float64 and len(P.samples) >= 290
    r, J = P.photometric(x)
    m = s.model
    h = np.concatenate([np.full(3, 1e-7), np.full(3, 1e-5), 1e-5 * m.sigma_alpha, 1e-5 * m.sigma_beta])
    fd = np.empty_like(J)
    for i in range(P.n_params):
        e = np.zeros(P.n_params)
        e[i] = h[i]
        fd[:, :, i] = (P.photometric(P.retract(x, e), False)[0] - P.photometric(P.retract(x, -e), False)[0]) / (2 * h[i])
    # measured: 1e-8 relative to each column's largest entry (the bilinear image is smooth within a cell)
    err = np.abs(J - fd).reshape(-1, P.n_params) / (np.abs(fd).reshape(-1, P.n_params).max(axis=0) + 1e-12)
    assert err.max() < 1e-5, err.max()
    # without the normal derivative the shading part is missing: the Jacobian is measurably off
    _, J0 = PhotometricProblem(P.base, P.image, P.samples, s.albedo, s.light,
                               replace(P.options, normal_jacobian=False), widen_below=10 ** 6).photometric(x)
    assert np.abs(J0 - fd).max() > 1e-3 * np.abs(fd).max()


def test_absolute_jacobian_for_scipy_matches_differences(scene):
    s = scene
    x = _perturbed(s, seed=2)
    P = _problem(s, max_samples=300)
    h = 1e-6 * np.maximum(np.abs(x), 1.0)
    fd = np.stack([(P.residuals(x + h[i] * e) - P.residuals(x - h[i] * e)) / (2 * h[i])
                   for i, e in enumerate(np.eye(P.n_params))], axis=1)
    J = P.jacobian(x)
    assert J.shape == fd.shape and J.shape[0] == P.base.residuals(x).size + 3 * len(P.samples)
    np.testing.assert_allclose(J, fd, atol=1e-5 * np.abs(fd).max())


def test_pixel_samples_are_exact_at_the_truth(scene):
    """A noise-free Gouraud render: the model colour where each pixel's ray meets its triangle is the
    pixel's colour (measured 2e-7 RMS, float32 ray casting); the point samples agree at the pixel centres."""
    s = scene
    for kind in ("pixel", "point"):
        r, _ = _problem(s, kind).photometric(s.x, False)
        assert len(r) > 3000 and np.sqrt(np.mean(r ** 2)) < 1e-5, kind
    # a blurred image is not the model's colour any more: smooth_px biases the residual
    o = PhotometricOptions(samples="point", smooth_px=1.0)
    r, _ = _problem(s, options=o).photometric(s.x, False)
    assert np.sqrt(np.mean(r ** 2)) > 1e-3


def test_refinement_recovers_the_truth_and_never_increases_the_cost(scene):
    s = scene
    x0 = _perturbed(s)
    start = _start(s, x0)
    before = _vertex_error(s, start)
    fit = refine_photometric(s.level, s.frame, start, s.albedo, s.light, terms=TERMS, widen_below=10 ** 6)
    assert fit.active_terms == ("landmarks", "depth", "prior_id", "prior_exp", "photometric")
    assert fit.converged and fit.reason == "converged", fit.reason
    after = _vertex_error(s, fit)
    # measured: median 2.35 -> 0.0008 mm, p95 3.7 -> 0.003 mm
    assert before[0] > 2.0 and after[0] < 0.01 and after[1] < 0.05, (before, after)
    assert fit.depth_pairs is not None and len(fit.n_depth_pairs) == fit.rounds and fit.landmark_rms_px < 0.01
    # the colour residual of the pixels the face covers (measured RMS 0.034 -> 1.5e-5)
    x1 = pack(fit.R, fit.t, fit.alpha, fit.beta)
    rms = [np.sqrt(np.mean(_problem(s, x=x).photometric(x, False)[0] ** 2)) for x in (x0, x1)]
    assert rms[0] > 0.02 and rms[1] < 1e-4, rms
    # LM accepts only decreases: within each round the total cost never goes up
    total = [sum(h.values()) for h in fit.energy_history]
    bounds = list(fit.round_starts) + [len(total)]
    for a, b in zip(bounds[:-1], bounds[1:]):
        assert all(total[i + 1] <= total[i] for i in range(a, b - 1))
    assert all("photometric" in h for h in fit.energy_history)


def test_colour_alone_moves_towards_the_truth(scene):
    """No landmarks, no depth, no measured depth: the colour term and the priors."""
    s = scene
    frame = replace(s.frame, depth=np.full_like(s.frame.depth, np.nan), landmarks=None, landmark_scheme=None)
    start = _start(s, _perturbed(s))
    fit = refine_photometric(s.level, frame, start, s.albedo, s.light, terms=TERMS)
    assert fit.active_terms == ("prior_id", "prior_exp", "photometric")
    assert fit.depth_pairs is None and fit.n_depth_pairs == () and np.isnan(fit.depth_rms_mm)
    # measured: median 2.35 -> 1.05 mm (colour leaves depth and scale loosely pinned)
    assert _vertex_error(s, fit)[0] < 1.5


def test_scipy_least_squares_reaches_the_same_cost(scene):
    """One fixed set of samples and depth pairs, linear losses: femtools' LM and scipy's trf agree."""
    from scipy.optimize import least_squares

    from femtools.fitting.association import DepthMap, associate_pixels

    s = scene
    m = s.model
    x0 = _perturbed(s, seed=3, scale=0.3)
    R, t, a, b = unpack(x0, m)
    V = m.synthesize(a, b)
    dm = DepthMap.from_frame(s.frame)
    pairs = associate_pixels(dm, Renderer(dm.camera, m.faces).cast(V, dm.color_to_depth.compose(Pose(R, t))), m.faces,
                             V @ R.T + t, max_distance_mm=10.0, max_normal_angle_deg=45.0)
    terms = replace(TERMS, depth_loss="linear")
    P = _problem(s, x=x0, options=PhotometricOptions(loss="linear", max_samples=1500), terms=terms, pairs=pairs)
    lm = levenberg_marquardt(P, x0, retract=P.retract, options=LMOptions(max_iter=100, ftol=1e-12, xtol=1e-12,
                                                                          gtol=1e-12))
    sp = least_squares(P.residuals, x0, jac=P.jacobian, method="trf", x_scale="jac", ftol=1e-12, xtol=1e-12,
                       gtol=1e-12)
    c0 = P(x0, False).cost
    print(f"cost {c0:.2f} -> femtools {lm.cost:.6f} ({lm.iterations} steps), scipy {sp.cost:.6f} ({sp.nfev} evaluations)")
    assert lm.converged and lm.cost < 0.2 * c0
    assert abs(lm.cost - sp.cost) <= 1e-6 * c0, (lm.cost, sp.cost, c0)
    np.testing.assert_allclose(0.5 * np.sum(P.residuals(lm.x) ** 2), lm.cost, rtol=1e-10)


def test_bad_input_is_refused(scene):
    s = scene
    start = _start(s, s.x)
    with pytest.raises(InputError, match="albedo"):
        refine_photometric(s.level, s.frame, start, s.albedo[:-1], s.light)
    with pytest.raises(InputError, match="bands"):
        refine_photometric(s.level, s.frame, start, s.albedo, np.zeros((5, 3)))
    with pytest.raises(OptionsError):
        refine_photometric(s.level, s.frame, start, s.albedo, s.light, options=TERMS)
    for bad in (dict(color_sigma=0.0), dict(loss="l1"), dict(samples="triangle"), dict(rounds=0),
                dict(min_view_cos=1.0), dict(depth_weight=-1.0)):
        with pytest.raises(OptionsError):
            PhotometricOptions(**bad)
    with pytest.raises(InputError):
        ColorImage(np.zeros((1, 5, 3)))


def _occluded(s, box=(130, 190, 100, 160), colour=(0.1, 0.8, 0.2), lift_mm=40.0):
    """The scene's frame with a patch in front of the face: a flat colour over the colour pixels
    ``box = (c0, c1, r0, r1)`` and the depth there ``lift_mm`` nearer (the depth pixels whose point
    projects into the box)."""
    from femtools.fitting.association import DepthMap

    f = s.frame
    rgb = np.array(f.rgb)
    c0, c1, r0, r1 = box
    rgb[r0:r1, c0:c1] = colour
    dm = DepthMap.from_frame(f)
    uv = CAM.project(dm.points)
    inside = np.isfinite(uv).all(axis=1) & (uv[:, 0] >= c0) & (uv[:, 0] < c1) & (uv[:, 1] >= r0) & (uv[:, 1] < r1)
    depth = np.array(f.depth, np.float64).reshape(-1)
    depth[inside] -= lift_mm
    assert inside.sum() > 100
    return replace(f, rgb=rgb, depth=depth.reshape(f.depth.shape).astype(f.depth.dtype))


def test_samples_behind_an_occluder_are_dropped_and_do_not_pull_the_shape(scene):
    from femtools.fitting.association import DepthMap

    s = scene
    box = (130, 190, 100, 160)
    fr = _occluded(s, box)
    dm = DepthMap.from_frame(fr)
    m = s.model
    R, t, a, b = unpack(s.x, m)
    V = m.synthesize(a, b)
    r = Renderer(CAM, m.faces)
    every = color_samples(r, V, Pose(R, t), s.level.face_region)
    kept = color_samples(r, V, Pose(R, t), s.level.face_region, occluded=lambda X: dm.in_front(X, 10.0))
    rows, cols = np.divmod(every.pixels, CAM.width)
    under = (cols >= box[0]) & (cols < box[1]) & (rows >= box[2]) & (rows < box[3])
    away = (cols < box[0] - 3) | (cols >= box[1] + 3) | (rows < box[2] - 3) | (rows >= box[3] + 3)
    assert under.sum() > 200
    # every sample away from the patch is kept (a depth pixel spans 2x2 colour pixels here, so its
    # edge is blurred by a pixel or two), nearly all under it dropped
    assert np.isin(every.pixels[away], kept.pixels).all()
    assert np.isin(every.pixels[under], kept.pixels).mean() < 0.05
    # the depth test itself: points behind the patch are covered, the same points without it not
    P = Pose(R, t).apply(V)
    uv = CAM.project(P)
    behind = (uv[:, 0] >= box[0] + 3) & (uv[:, 0] < box[1] - 3) & (uv[:, 1] >= box[2] + 3) & (uv[:, 1] < box[3] - 3)
    vis = r.visible_vertices(V, Pose(R, t))
    assert dm.in_front(P[behind & vis], 10.0).mean() > 0.9  # measured 0.94: the rest unseen by the depth camera
    # without the patch only the points the depth camera (25 mm aside) sees behind the face's own
    # relief (the nose) are marked: dropped samples, not wrong ones
    assert DepthMap.from_frame(s.frame).in_front(P[vis], 10.0).mean() < 0.03
    # the refinement with the test on ends near the truth; without it the patch's colour pulls
    start = _start(s, _perturbed(s))
    on = refine_photometric(s.level, fr, start, s.albedo, s.light, terms=TERMS, widen_below=10 ** 6)
    off = refine_photometric(s.level, fr, start, s.albedo, s.light, PhotometricOptions(occlusion_mm=0.0),
                             terms=TERMS, widen_below=10 ** 6)
    e_on, e_off = _vertex_error(s, on), _vertex_error(s, off)
    # the pull is local (behind the patch): p95 measured 0.036 with the test, 0.16 mm without
    assert e_on[0] < 0.05 and e_on[1] < 0.08 and e_on[1] < 0.5 * e_off[1], (e_on, e_off)


def test_depth_map_is_made_once_per_depth_array(scene):
    import gc

    from femtools.fitting import association
    from femtools.fitting.association import DepthMap

    f = scene.frame
    assert DepthMap.from_frame(f) is DepthMap.from_frame(f)
    g = replace(f, depth=np.array(f.depth))
    assert DepthMap.from_frame(g) is not DepthMap.from_frame(f)
    # a writable depth changed in place is not the same depth any more (Frame's are read-only)
    class Writable:  # a frame-like object with a writable depth (weak-referenceable, as Frame is)
        def __init__(self, depth, depth_camera, depth_to_color):
            self.depth, self.depth_camera, self.depth_to_color = depth, depth_camera, depth_to_color

    h = Writable(np.array(f.depth), f.depth_camera, f.depth_to_color)
    first = DepthMap.from_frame(h)
    assert DepthMap.from_frame(h) is first
    h.depth.reshape(-1)[np.flatnonzero(np.isfinite(h.depth))[:50]] = np.nan
    again = DepthMap.from_frame(h)
    assert again is not first and again.n_valid == first.n_valid - 50
    # the map goes with its frame (it holds the frame's depth)
    key = (id(h), 1)
    assert key in association._MAPS
    del h, first, again
    gc.collect()
    assert key not in association._MAPS
    for bad in (-1.0, float("nan")):
        with pytest.raises(OptionsError, match="occlusion_mm"):
            PhotometricOptions(occlusion_mm=bad)
