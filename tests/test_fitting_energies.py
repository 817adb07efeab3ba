"""Stage-1 residual blocks (femtools.fitting.energies) and depth association (.association): every analytic Jacobian against central
differences, the absolute-parameter Jacobian scipy sees, scipy least_squares agreeing with our LM
at the optimum, depth normals and association on known geometry.

The model is the conftest ``small_registration_case`` (~3K vertices, built in memory); the depth
is the model itself ray-cast into a 160x120 camera, so association at the true pose is exact.
"""

import numpy as np
import pytest

from femtools.errors import OptionsError
from femtools.fitting.association import DepthMap, associate, associate_pixels, depth_normals, subsample_pairs
from femtools.fitting.energies import FitTermsOptions, FrameProblem
from femtools.fitting.params import pack, unpack
from femtools.geometry.camera import Camera, Pose
from femtools.geometry.raycast import Renderer
from femtools.geometry.rotations import skew, so3_left_jacobian
from femtools.geometry.surface import vertex_normals
from femtools.rgbd.frame import Frame

CAM = Camera.kinect_v1().scaled(0.25)


@pytest.fixture(scope="module")
def scene(small_registration_case):
    """Model, true parameters, a frame (depth in its own camera) and the truth's associations."""
    from scipy.spatial.transform import Rotation

    m = small_registration_case.model
    rng = np.random.default_rng(7)
    a = m.mu_alpha + 0.8 * m.sigma_alpha * rng.normal(size=m.id_dims)
    b = m.mu_beta + 0.8 * m.sigma_beta * rng.normal(size=m.exp_dims)
    V = m.synthesize(a, b)
    c = V.mean(axis=0)
    R = Rotation.from_euler("xyz", [8.0, -20.0, 3.0], degrees=True).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    t = np.array([10.0, -5.0, 800.0]) - R @ c
    d_cam = Camera(fx=145.0, fy=145.0, cx=79.5, cy=59.5, width=160, height=120)
    d2c = Pose(Rotation.from_rotvec([0.004, -0.003, 0.002]).as_matrix(), np.array([-25.0, 0.0, 0.0]))
    depth = Renderer(d_cam, m.faces).cast(V, d2c.inverse().compose(Pose(R, t))).depth
    lv = rng.choice(m.n_vertices, 49, replace=False)
    L = np.full((66, 2), np.nan)
    L[:49] = CAM.project(V[lv] @ R.T + t)
    frame = Frame(rgb=np.zeros(CAM.shape + (3,)), depth=depth, color_camera=CAM, depth_camera=d_cam,
                  depth_to_color=d2c, landmarks=L, landmark_scheme="inner49_contour17", max_missing_landmarks=1.0)
    return dict(model=m, alpha=a, beta=b, R=R, t=t, V=V, frame=frame, lv=lv, L=L[:49])


def _pairs(s, how="pixel", R=None, t=None, **kw):
    m, V = s["model"], s["V"]
    R = s["R"] if R is None else R
    t = s["t"] if t is None else t
    dm = DepthMap.from_frame(s["frame"])
    rej = dict(max_distance_mm=kw.pop("max_distance_mm", 3.0), max_normal_angle_deg=45.0, **kw)
    if how == "pixel":
        hits = Renderer(dm.camera, m.faces).cast(V, dm.color_to_depth.compose(Pose(R, t)))
        return associate_pixels(dm, hits, m.faces, V @ R.T + t, **rej)
    vis = np.flatnonzero(Renderer(dm.camera, m.faces).visible_vertices(V, dm.color_to_depth.compose(Pose(R, t)),
                                                                       front_facing=True))
    return associate(dm, vis, V[vis] @ R.T + t, vertex_normals(V, m.faces)[vis] @ R.T, **rej)


def _perturbed(s, seed=1):
    rng = np.random.default_rng(seed)
    m = s["model"]
    x = pack(s["R"], s["t"], s["alpha"], s["beta"])
    x[:3] += rng.normal(scale=0.02, size=3)
    x[3:6] += rng.normal(scale=2.0, size=3)
    x[6:6 + m.id_dims] += 0.3 * m.sigma_alpha * rng.normal(size=m.id_dims)
    x[6 + m.id_dims:] += 0.3 * m.sigma_beta * rng.normal(size=m.exp_dims)
    return x


def _fd_increment(P, x, name, h):
    """Central differences of block ``name`` along each increment ``retract(x, +-h e_i)``."""
    def r(y):
        return next(b.r for b in P.blocks(y, jacobian=False) if b.name == name)

    cols = []
    for i in range(P.n_params):
        e = np.zeros(P.n_params)
        e[i] = h[i]
        cols.append((r(P.retract(x, e)) - r(P.retract(x, -e))) / (2 * h[i]))
    return np.stack(cols, axis=1)


def _steps(P):
    m = P.model
    return np.concatenate([np.full(3, 1e-6), np.full(3, 1e-4), 1e-4 * np.maximum(m.sigma_alpha, 1e-3),
                           1e-4 * np.maximum(m.sigma_beta, 1e-3)])


@pytest.mark.parametrize("how", ["pixel", "vertex"])
def test_every_block_jacobian_matches_central_differences(scene, how):
    s = scene
    pairs = _pairs(s, how)
    assert len(pairs) > 200
    opts = FitTermsOptions(lambda_id=0.5, lambda_exp=2.0)
    # float64 rows (the float32 rounding of a large subset is ~1e-5 mm, too coarse for differences)
    P = FrameProblem(s["model"], CAM, s["lv"], s["L"], pairs, opts, widen_below=10 ** 6)
    assert P.core.dtype == np.float64 and P.terms == ("landmarks", "depth", "prior_id", "prior_exp")
    x = _perturbed(s)
    h = _steps(P)
    for b in P.blocks(x, jacobian=True):
        J = np.zeros((b.r.size, P.n_params))
        J[:, b.cols if b.cols is not None else slice(None)] = b.J
        fd = _fd_increment(P, x, b.name, h)
        scale = np.abs(fd).max(axis=0) + 1e-9
        assert np.max(np.abs(J - fd) / scale) < 2e-4, b.name


def test_absolute_jacobian_for_scipy_matches_differences(scene):
    s = scene
    P = FrameProblem(s["model"], CAM, s["lv"], s["L"], _pairs(s), FitTermsOptions(), widen_below=10 ** 6)
    x = _perturbed(s, seed=2)
    h = _steps(P)
    J = P.jacobian(x)
    fd = np.stack([(P.residuals(x + h[i] * e) - P.residuals(x - h[i] * e)) / (2 * h[i])
                   for i, e in enumerate(np.eye(P.n_params))], axis=1)
    assert J.shape == fd.shape
    np.testing.assert_allclose(J, fd, atol=2e-4 * np.abs(fd).max())


def test_so3_left_jacobian():
    from scipy.spatial.transform import Rotation

    phi = np.array([0.3, -0.5, 0.2])
    Jl = so3_left_jacobian(phi)
    R0 = Rotation.from_rotvec(phi).as_matrix()
    for i in range(3):
        d = np.zeros(3)
        d[i] = 1e-6
        # expm([phi + d]) R0^T = expm([Jl d]): the increment's skew part
        W = Rotation.from_rotvec(phi + d).as_matrix() @ R0.T
        w = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2
        np.testing.assert_allclose(w / 1e-6, Jl[:, i], atol=1e-5)
    np.testing.assert_allclose(so3_left_jacobian(np.zeros(3)), np.eye(3))
    np.testing.assert_allclose(so3_left_jacobian(np.full(3, 1e-8)), np.eye(3) + 0.5 * skew(np.full(3, 1e-8)))


def test_scipy_least_squares_agrees_with_lm_at_the_optimum(scene):
    """Same residuals, linear losses, fixed association: both reach the same minimum."""
    from scipy.optimize import least_squares

    from femtools.solvers.lm import LMOptions, levenberg_marquardt

    s = scene
    opts = FitTermsOptions(depth_loss="linear", lambda_id=0.1, lambda_exp=0.1)
    P = FrameProblem(s["model"], CAM, s["lv"], s["L"], _pairs(s), opts, widen_below=10 ** 6)
    x0 = _perturbed(s, seed=3)
    lm = levenberg_marquardt(P, x0, retract=P.retract, options=LMOptions(max_iter=100, ftol=1e-14, xtol=1e-14,
                                                                         gtol=1e-14))
    sp = least_squares(P.residuals, x0, jac=P.jacobian, method="trf", x_scale="jac", ftol=1e-14, xtol=1e-14,
                       gtol=1e-14, max_nfev=200)
    assert lm.converged
    assert lm.cost == pytest.approx(sp.cost, rel=1e-8)
    np.testing.assert_allclose(lm.x[:6], sp.x[:6], atol=1e-5)
    Ra, ta, aa, ba = unpack(lm.x, s["model"])
    Rb, tb, ab, bb = unpack(sp.x, s["model"])
    Va = s["model"].synthesize(aa, ba) @ Ra.T + ta
    Vb = s["model"].synthesize(ab, bb) @ Rb.T + tb
    assert np.abs(Va - Vb).max() < 1e-3
    # the gradient of the stacked residuals vanishes at our optimum
    g = P.jacobian(lm.x).T @ P.residuals(lm.x)
    assert np.abs(g).max() < 1e-5 * (np.abs(P.jacobian(x0).T @ P.residuals(x0)).max())


def test_missing_landmarks_are_skipped(scene):
    s = scene
    L = s["L"].copy()
    L[[0, 5, 9]] = np.nan
    P = FrameProblem(s["model"], CAM, s["lv"], L, None, FitTermsOptions())
    b = P.blocks(pack(s["R"], s["t"], s["alpha"], s["beta"]), jacobian=False)[0]
    assert b.name == "landmarks" and b.r.size == 2 * 46
    assert np.abs(b.r).max() < 1e-4  # at the truth (float32 synthesis of the scene)
    assert P.terms == ("landmarks", "prior_id", "prior_exp")


def test_depth_normals_of_a_plane_face_the_camera():
    cam = Camera(fx=100.0, fy=100.0, cx=20.0, cy=15.0, width=40, height=30)
    n_true = np.array([0.3, -0.2, -1.0])
    n_true /= np.linalg.norm(n_true)
    # plane n . X = d with d < 0 (the plane faces the camera), depth along each pixel ray
    d = -900.0 * abs(n_true[2])
    rays = np.concatenate([(cam.pixel_grid() - [cam.cx, cam.cy]) / 100.0, np.ones(cam.shape + (1,))], axis=2)
    depth = d / (rays @ n_true)
    depth[5, 7] = np.nan
    N = depth_normals(cam.backproject_depth(depth))
    ok = np.isfinite(N[..., 0])
    assert ok.sum() == (28 * 38 - 5)  # border, the hole and its 4 neighbours are undefined
    np.testing.assert_allclose(N[ok], np.broadcast_to(n_true, N[ok].shape), atol=1e-9)


def test_association_exact_at_the_truth_and_rejecting(scene):
    s = scene
    for how in ("pixel", "vertex"):
        p = _pairs(s, how)
        R, t = s["R"], s["t"]
        X = (s["V"] @ R.T + t)
        P = np.einsum("jc,jcd->jd", p.bary, X[p.vertex])
        r = np.einsum("ij,ij->i", p.n, P - p.q)
        # pixel: the same mesh cast on the same rays; vertex: the chord of bilinear depth
        assert np.median(np.abs(r)) < (1e-3 if how == "pixel" else 0.3), how
        assert np.abs(r).max() <= 3.0 + 1e-9
    # moved 6 mm along the optical axis: the 3 mm gate keeps only grazing pairs (6 |n . z| <= 3),
    # a 10 mm one nearly all
    n0 = len(_pairs(s))
    t6 = s["t"] + [0.0, 0.0, 6.0]
    p3 = _pairs(s, R=s["R"], t=t6)
    assert len(p3) < 0.2 * n0 and np.all(np.abs(p3.n[:, 2]) <= 0.5 + 0.05)
    assert len(_pairs(s, R=s["R"], t=t6, max_distance_mm=10.0)) > 0.9 * n0
    # the normal-angle test: depth normals turned away from the model's reject (nearly) everything
    from dataclasses import replace

    dm = DepthMap.from_frame(s["frame"])
    turned = replace(dm, normals=-dm.normals)
    m, V, R, t = s["model"], s["V"], s["R"], s["t"]
    hits = Renderer(dm.camera, m.faces).cast(V, dm.color_to_depth.compose(Pose(R, t)))
    assert len(associate_pixels(turned, hits, m.faces, V @ R.T + t, max_distance_mm=3.0,
                                max_normal_angle_deg=45.0)) < 0.01 * n0


def test_nearest_lookup_offsets_sideways_bilinear_stays_on_the_ray(scene):
    s = scene
    dm = DepthMap.from_frame(s["frame"])
    X = s["V"] @ s["R"].T + s["t"]
    qb, _, _ = dm.lookup(X, "bilinear")
    qn, _, _ = dm.lookup(X, "nearest")
    ok = np.isfinite(qb[:, 2]) & np.isfinite(qn[:, 2])
    ray = X[ok] - dm.color_to_depth.inverse().t  # from the depth camera's centre
    side = lambda q: np.linalg.norm(np.cross(q - dm.color_to_depth.inverse().t, ray), axis=1) / np.linalg.norm(ray, axis=1)  # noqa: E731
    assert np.median(side(qb[ok])) < 1e-6
    assert np.median(side(qn[ok])) > 1.0  # ~ a third of the 5.5 mm pixel footprint


def test_options_validated():
    with pytest.raises(OptionsError):
        FitTermsOptions(depth_loss="tukey")
    with pytest.raises(OptionsError):
        FitTermsOptions(landmark_sigma_px=0.0)
    with pytest.raises(OptionsError):
        FitTermsOptions(depth_association="closest")
    assert FitTermsOptions().landmark_sigma_for(CAM) == pytest.approx(0.5)


def test_subsample_keeps_the_weight(scene):
    p = _pairs(scene)
    sub, f = subsample_pairs(p, 100)
    assert 70 <= len(sub) <= 100 and f == pytest.approx(len(p) / len(sub))
    assert np.all(np.diff(sub.pixel) > 0) and np.isin(sub.pixel, p.pixel).all()
    # the choice is by pixel: an association that gained or lost pairs keeps the same pixels
    drop = np.arange(len(p)) % 7 != 3
    from femtools.fitting.association import DepthPairs

    fewer = DepthPairs(vertex=p.vertex[drop], bary=p.bary[drop], q=p.q[drop], n=p.n[drop], pixel=p.pixel[drop],
                       n_candidates=p.n_candidates)
    sub2 = subsample_pairs(fewer, int(round(100 * len(fewer) / len(p))))[0]
    np.testing.assert_array_equal(sub2.pixel, sub.pixel[np.isin(sub.pixel, fewer.pixel)])
    # spread over the face: no quarter of the pixel list is left without pairs
    q = np.searchsorted(p.pixel, sub.pixel) * 4 // len(p)
    assert set(q.tolist()) == {0, 1, 2, 3}
    assert subsample_pairs(p, 0)[0] is p and subsample_pairs(p, len(p))[1] == 1.0


def test_fast_rotations_match_scipy():
    """The scalar Rodrigues, quaternion composition and matrix logarithm the LM evaluations use."""
    from scipy.spatial.transform import Rotation

    from femtools.geometry.rotations import compose_rotvec, matrix_rotvec, rotvec_matrix

    rng = np.random.default_rng(4)
    for angle in (0.0, 1e-10, 1e-6, 0.3, 2.0, 3.1, np.pi - 1e-9):
        for _ in range(20):
            axis = rng.normal(size=3)
            phi = angle * axis / np.linalg.norm(axis)
            w = rng.normal(scale=max(angle, 1e-8), size=3)
            np.testing.assert_allclose(rotvec_matrix(phi), Rotation.from_rotvec(phi).as_matrix(), atol=1e-14)
            got = Rotation.from_rotvec(compose_rotvec(w, phi))
            assert (got.inv() * (Rotation.from_rotvec(w) * Rotation.from_rotvec(phi))).magnitude() < 1e-12
            back = matrix_rotvec(Rotation.from_rotvec(phi).as_matrix())
            assert np.linalg.norm(back) <= np.pi + 1e-12
            assert (Rotation.from_rotvec(back).inv() * Rotation.from_rotvec(phi)).magnitude() < 1e-12
            if angle < 3.0:
                np.testing.assert_allclose(back, phi, atol=1e-12)
