"""Physical appearance (issue 20): the fitted irradiance >= 0 towards the camera, the albedo in
[0, 1], the albedo/light sign pinned; and the constrained quadratic solver behind them.

The frame: a sphere rendered under a positive light with an albedo model whose first component
is the mean albedo itself (so ``-albedo`` is in the model's span at a negligible prior cost),
fitted from the negated light and albedo: the unconstrained fit then stays on the mirror solution
``(-albedo) x (-light)``, which renders the same image."""

from __future__ import annotations

import numpy as np
import pytest

from femtools.fitting.appearance import AppearanceOptions, fit_appearance
from femtools.fitting.appearance_bounds import AppearanceBounds, camera_hemisphere
from femtools.fitting.appearance_linear import albedo_vertices, fit_lighting
from femtools.fitting.appearance_pixels import pixel_samples
from femtools.geometry import sh
from femtools.geometry.camera import Camera, Pose
from femtools.geometry.raycast import Renderer
from femtools.solvers.constrained import InfeasibleError, quadratic_min_inequality
from femtools.transfer.albedo import AlbedoModel

CAMERA = Camera(fx=525.0, fy=525.0, cx=79.5, cy=63.5, width=160, height=128)
POSE = Pose.facing_camera(700.0)
M = 8
#: irradiance tolerance on random camera-facing normals (not the constraint's lattice), relative
#: to the channel's median there: the constraint rows hold exactly, the dips between them are small
TOL_E = 1e-3


def _random_hemisphere(k=20000):
    n = np.random.default_rng(11).standard_normal((2 * k, 3))
    n = n[n[:, 2] <= 0][:k]
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _light(order):
    return sh.ambient_directional([0.32, 0.3, 0.27], [0.4, -0.6, -0.7], [0.6, 0.65, 0.7], order)


@pytest.fixture(scope="module")
def scene():
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_icosahedron(radius=1.0).subdivide_midpoint(4)
    V = np.asarray(m.vertices, dtype=np.float64)
    V = 60.0 * V / np.linalg.norm(V, axis=1, keepdims=True)
    F = np.asarray(m.triangles, dtype=np.int64)
    rng = np.random.default_rng(7)
    mean = np.array([0.6, 0.45, 0.4]) + 0.05 * np.sin(V / 15.0)
    basis = rng.normal(size=(3 * len(V), M))
    basis[:, 0] = mean.ravel()  # the mean's own direction: the albedo's sign is in the span
    basis /= np.linalg.norm(basis, axis=0)
    model = AlbedoModel(mean=mean, basis=basis.astype(np.float32), std=np.r_[2.0 * np.linalg.norm(mean),
                                                                             np.linspace(1.5, 0.5, M - 1)])
    c_true = np.r_[0.0, 0.3 * rng.normal(size=M - 1)]
    albedo = albedo_vertices(model, c_true)
    assert 0.0 < albedo.min() and albedo.max() < 1.0
    # the mirror albedo: c0 = -1 takes the mean to -mean
    return {"V": V, "F": F, "model": model, "albedo": albedo, "renderer": Renderer(CAMERA, F),
            "c_mirror": np.r_[-1.0, -c_true[1:]]}


def _fit(scene, order, **options):
    out = scene["renderer"].render(scene["V"], POSE, albedo=scene["albedo"], coeffs=_light(order))
    s = pixel_samples(out, scene["F"], out.color)
    o = AppearanceOptions(order=order, loss="linear", **options)
    return s, fit_appearance(s, scene["model"], o, lighting=-_light(order), albedo_coeffs=scene["c_mirror"])


@pytest.mark.parametrize("order", [1, 2])
def test_unconstrained_fit_from_a_negative_light_stays_on_the_mirror_solution(scene, order):
    s, fit = _fit(scene, order, light_normals=0, albedo_in_range=False)
    E = sh.irradiance(camera_hemisphere(4096), fit.sh)
    a = albedo_vertices(scene["model"], fit.albedo_coeffs)[s.barycentric.vertices]
    # every channel negative on the whole hemisphere, paid for by a negative albedo
    assert (E.max(axis=0) < 0).all() and (a < 0).mean() > 0.99
    assert fit.albedo.residual_rms < 1e-3  # the image is rendered as well


@pytest.mark.parametrize("order", [1, 2])
def test_constrained_fit_is_physical_and_pinned(scene, order):
    s, fit = _fit(scene, order)
    E = sh.irradiance(_random_hemisphere(), fit.sh)
    med = np.median(E, axis=0)
    assert (med > 0).all() and (E.min(axis=0) >= -TOL_E * med).all()
    # the constraint normals themselves hold to rounding
    assert sh.irradiance(camera_hemisphere(fit.options.light_normals), fit.sh).min() > -1e-9 * med.max()
    a = albedo_vertices(scene["model"], fit.albedo_coeffs)[s.barycentric.vertices]
    assert a.min() >= -1e-9 and a.max() <= 1 + 1e-9
    # the sign is pinned per channel: the DC irradiance positive, and the truth found again
    assert (fit.sh[0] > 0).all()
    # up to the overall scale albedo x light leaves free (this model's span holds the mean)
    Et = sh.irradiance(_random_hemisphere(), _light(order))
    k = float(np.sum(E * Et) / np.sum(E * E))
    assert np.sqrt(np.mean((k * E - Et) ** 2) / np.mean(Et ** 2)) < 1e-3
    assert fit.albedo.residual_rms < 1e-3


def test_lighting_constraint_binds_on_a_light_the_data_wants_negative():
    # colours from a light with a strong negative lobe on the camera side: the unconstrained fit
    # reproduces it, the constrained one is >= 0 at the constraint normals and fits worse
    rng = np.random.default_rng(2)
    n = camera_hemisphere(600)
    a = rng.uniform(0.3, 0.8, (len(n), 3))
    L = _light(1)
    L[2] = 1.2  # +z lobe: E < 0 where the normal faces the camera
    y = a * sh.irradiance(n, L)
    assert sh.irradiance(n, L).min() < 0
    free = fit_lighting((y, n, a), 1, loss="linear")
    np.testing.assert_allclose(free.coeffs, L, atol=1e-9)
    b = AppearanceBounds.build(1, light_normals=256)
    held = fit_lighting((y, n, a), 1, loss="linear", bounds=b)
    assert sh.irradiance(camera_hemisphere(256), held.coeffs).min() > -1e-9
    assert held.residual_rms > free.residual_rms + 1e-3


def test_albedo_model_outside_range_is_refused(scene):
    from femtools.errors import InputError

    out = scene["renderer"].render(scene["V"], POSE, albedo=scene["albedo"], coeffs=_light(1))
    s = pixel_samples(out, scene["F"], out.color)
    m = scene["model"]
    bad = AlbedoModel(mean=np.asarray(m.mean) + 0.6, basis=m.basis, std=m.std)
    with pytest.raises(InputError, match="outside"):
        fit_appearance(s, bad, AppearanceOptions(order=1))


# ----------------------------------------------------------------------------- the solver
def test_quadratic_min_inequality_satisfies_kkt():
    rng = np.random.default_rng(0)
    for trial in range(5):
        p = 6
        A = rng.normal(size=(20, p))
        H, g = A.T @ A + 0.1 * np.eye(p), 5 * rng.normal(size=p)
        C, d = rng.normal(size=(2000, p)), -np.abs(rng.normal(size=2000))
        sol = quadratic_min_inequality(H, g, C, d)
        x = sol.x
        assert sol.max_violation < 1e-10 and 0 < len(sol.active) <= p
        # KKT: H x + g = C_active^T lambda, lambda >= 0
        lam, *_ = np.linalg.lstsq(C[sol.active].T, H @ x + g, rcond=None)
        np.testing.assert_allclose(C[sol.active].T @ lam, H @ x + g, atol=1e-8)
        assert lam.min() > -1e-8
    # the unconstrained minimiser when it is feasible: no working-set solve
    sol = quadratic_min_inequality(np.eye(2), np.array([-1.0, 0.0]), np.array([[0.0, 1.0]]), np.array([-1.0]))
    np.testing.assert_allclose(sol.x, [1.0, 0.0])
    assert sol.rounds == 0


def test_quadratic_min_inequality_refuses_contradictory_rows():
    C = np.array([[1.0, 0.0], [-1.0, 0.0]])
    with pytest.raises(InfeasibleError):
        quadratic_min_inequality(np.eye(2), np.zeros(2), C, np.array([1.0, 0.0]))
