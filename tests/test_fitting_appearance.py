"""Appearance fit (SH lighting and albedo, paper III-A) against known truth: renders of a sphere
with a known albedo model, lighting and coefficients, made here with the ray-cast renderer."""

from __future__ import annotations

import numpy as np
import pytest

from femtools.errors import InputError, OptionsError
from femtools.fitting.appearance import AppearanceOptions, fit_appearance
from femtools.fitting.appearance_linear import albedo_vertices, fit_albedo, fit_lighting
from femtools.fitting.appearance_pixels import albedo_at_hits, interpolate_at_hits, pixel_samples
from femtools.geometry import sh
from femtools.geometry.camera import Camera, Pose
from femtools.geometry.raycast import Renderer
from femtools.rgbd.synth_frames_sensor import color_sensor
from femtools.transfer.albedo import AlbedoModel

RADIUS, DIST, M = 60.0, 700.0, 10
CAMERA = Camera(fx=525.0, fy=525.0, cx=79.5, cy=63.5, width=160, height=128)
POSE = Pose.facing_camera(DIST)
LIGHT_DIR = np.array([0.4, -0.6, -0.7])


def _light(order):
    return sh.ambient_directional([0.32, 0.3, 0.27], LIGHT_DIR, [0.6, 0.65, 0.7], order)


def _icosphere(level):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_icosahedron(radius=1.0).subdivide_midpoint(level)
    V = np.asarray(m.vertices, dtype=np.float64)
    return RADIUS * V / np.linalg.norm(V, axis=1, keepdims=True), np.asarray(m.triangles, dtype=np.int64)


@pytest.fixture(scope="module")
def scene():
    """Sphere, an albedo model whose components vary per vertex (so they cannot pass for
    shading), true coefficients, and the renderer."""
    V, F = _icosphere(4)
    rng = np.random.default_rng(7)
    mean = np.array([0.65, 0.5, 0.45]) + 0.05 * np.sin(V / 15.0)
    basis = rng.normal(size=(3 * len(V), M))
    basis /= np.linalg.norm(basis, axis=0)
    model = AlbedoModel(mean=mean, basis=basis.astype(np.float32), std=np.linspace(2.5, 0.6, M))
    c_true = 0.8 * rng.normal(size=M)
    albedo = albedo_vertices(model, c_true)
    assert 0.05 < albedo.min() and albedo.max() < 0.95  # no clipping anywhere: the truth is linear
    return {"V": V, "F": F, "model": model, "c": c_true, "albedo": albedo, "renderer": Renderer(CAMERA, F)}


def _render(scene, order, albedo=None):
    return scene["renderer"].render(scene["V"], POSE, albedo=scene["albedo"] if albedo is None else albedo,
                                    coeffs=_light(order))


def _rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b))


# ----------------------------------------------------------------------------- pixel helpers
def test_pixel_helpers_interpolate_the_hit_triangle(scene):
    out = scene["renderer"].cast(scene["V"], POSE)
    F, model = scene["F"], scene["model"]
    # barycentric interpolation of the posed vertices is the hit point itself
    P = POSE.apply(scene["V"])
    np.testing.assert_allclose(interpolate_at_hits(out, F, P), out.hit_points, atol=2e-3)
    mean, rows = albedo_at_hits(out, F, model)
    k = len(out.pixels)
    assert mean.shape == (k, 3) and rows.shape == (3 * k, M)
    # rows of the scaled basis: the albedo at the pixels of any coefficients
    c = np.random.default_rng(1).normal(size=M)
    np.testing.assert_allclose(mean.ravel() + rows @ c,
                               interpolate_at_hits(out, F, albedo_vertices(model, c)).ravel(), atol=1e-12)
    # against a loop over a few pixels
    basis = model.basis.astype(np.float64)
    for i in (0, k // 3, k - 1):
        corners = F[out.hit_face[i]]
        for ch in range(3):
            want = sum(out.hit_bary[i, j] * basis[3 * corners[j] + ch] * model.std for j in range(3))
            np.testing.assert_allclose(rows[3 * i + ch], want, atol=1e-12)
    s = pixel_samples(out, F, np.zeros(CAMERA.shape + (3,)))
    np.testing.assert_array_equal(s.normals, out.hit_normal)  # the normal at each hit
    np.testing.assert_allclose(s.interpolate(P), out.hit_points, atol=2e-3)


# ----------------------------------------------------------------------------- lighting
@pytest.mark.parametrize("order", [1, 2])
def test_lighting_exact_from_noise_free_render(scene, order):
    out = _render(scene, order)
    s = pixel_samples(out, scene["F"], out.color)
    fit = fit_lighting(s, order, albedo=scene["albedo"])
    np.testing.assert_allclose(fit.coeffs, _light(order), atol=1e-10)
    assert fit.converged and fit.residual_rms < 1e-12 and fit.weights.min() > 0.999
    # the per-pixel form: colour = albedo * E(normal) at arbitrary normals of a hemisphere
    rng = np.random.default_rng(3)
    n = rng.normal(size=(500, 3))
    n[:, 2] = -np.abs(n[:, 2])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    a = rng.uniform(0.2, 0.9, (500, 3))
    colors = sh.shade(a, n, _light(order))
    fit = fit_lighting((colors, n, a), order, loss="linear")
    np.testing.assert_allclose(fit.coeffs, _light(order), atol=1e-10)
    assert fit.iterations == 1


def _corrupt(out, image):
    """A specular blob (bright, 5 % of the pixels) and a cast shadow (x0.3, 5 %)."""
    w = CAMERA.width
    img = np.array(image).reshape(-1, 3)
    rows, cols = np.divmod(out.pixels, w)
    d2 = (rows - rows.mean() + 12) ** 2 + (cols - cols.mean() - 8) ** 2
    blob = d2 <= np.quantile(d2, 0.05)
    img[out.pixels[blob]] += 0.1 + 0.6 * np.exp(-2 * d2[blob] / d2[blob].max())[:, None]
    band = (cols - rows) <= np.quantile(cols - rows, 0.05)
    img[out.pixels[band]] *= 0.3
    assert 0.09 < (blob | band).mean() < 0.11
    return img.reshape(image.shape)


@pytest.mark.parametrize("order", [1, 2])
def test_lighting_robust_to_highlights_and_shadows(scene, order):
    out = _render(scene, order)
    s = pixel_samples(out, scene["F"], _corrupt(out, out.color))
    L = _light(order)
    plain = fit_lighting(s, order, albedo=scene["albedo"], loss="linear")
    robust = fit_lighting(s, order, albedo=scene["albedo"])  # cauchy, automatic scale
    huber = fit_lighting(s, order, albedo=scene["albedo"], loss="huber")
    assert _rel(plain.coeffs, L) > 0.3  # measured 0.47 (order 1), 1.08 (order 2)
    assert _rel(robust.coeffs, L) < 2e-3  # measured 1e-4, 4e-4
    assert _rel(huber.coeffs, L) < 0.1 * _rel(plain.coeffs, L)  # measured 0.007, 0.033
    # the corrupted pixels are the ones weighted down
    clean = np.isclose(s.colors, out.hit_color).all(axis=1)
    assert robust.weights[~clean].mean() < 0.05 < 0.95 < robust.weights[clean].mean()
    assert robust.inlier_rms < 1e-3 < robust.residual_rms


def test_lighting_design_too_narrow_raises():
    # a plane has one normal: the first-order bands are not separable
    V = np.array([[-50.0, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    out = Renderer(CAMERA, F).render(V, POSE, albedo=np.full((4, 3), 0.5), coeffs=_light(1))
    s = pixel_samples(out, F, out.color)
    with pytest.raises(InputError, match="normals determine only"):
        fit_lighting(s, 1, albedo=np.full((4, 3), 0.5))


# ----------------------------------------------------------------------------- albedo
def test_albedo_recovered_with_known_lighting(scene):
    order = 2
    out = _render(scene, order)
    model, c = scene["model"], scene["c"]
    s = pixel_samples(out, scene["F"], out.color)
    fit = fit_albedo(s, model, lighting=_light(order), prior_weight=0.0)
    np.testing.assert_allclose(fit.coeffs, c, atol=1e-9)
    # the prior pulls towards 0, by little at a small weight
    fit = fit_albedo(s, model, lighting=_light(order), prior_weight=1e-7)
    assert 0 < np.linalg.norm(fit.coeffs) < np.linalg.norm(c) and np.abs(fit.coeffs - c).max() < 0.01
    # the per-pixel form from the helpers
    mean, rows = albedo_at_hits(out, scene["F"], model)
    E = sh.irradiance(s.normals, _light(order))
    colors = E * (mean + (rows @ c).reshape(-1, 3))
    fit = fit_albedo((colors, E, mean, rows), prior_weight=0.0, loss="linear")
    np.testing.assert_allclose(fit.coeffs, c, atol=1e-9)
    # 8-bit sensor noise (sigma 0.01, then quantised), as synth-frames makes it
    noisy = color_sensor(out.color, np.random.default_rng(11), noise=0.01)
    fit = fit_albedo(pixel_samples(out, scene["F"], noisy), model, lighting=_light(order), prior_weight=0.0)
    err = fit.coeffs - c
    assert np.sqrt(np.mean(err ** 2)) < 0.025 and np.abs(err).max() < 0.05  # measured 0.011, 0.023


# ----------------------------------------------------------------------------- alternation
@pytest.mark.parametrize("order", [1, 2])
def test_alternation_converges_to_the_truth(scene, order):
    out = _render(scene, order)
    s = pixel_samples(out, scene["F"], out.color)
    o = AppearanceOptions(order=order, prior_weight=1e-9, robust_scale=0.02, alternations=30, tol=1e-9)
    fit = fit_appearance(s, scene["model"], o)
    assert fit.converged and 2 <= fit.passes < 30
    np.testing.assert_allclose(fit.sh, _light(order), atol=1e-5)
    np.testing.assert_allclose(fit.albedo_coeffs, scene["c"], atol=1e-3)
    # at a fixed robust scale no solve increases the energy, and the colour settles
    e = np.asarray(fit.energy_history)
    assert (np.diff(e) <= 1e-12 * e[0]).all() and e[-1] < 1e-3 * e[0]
    assert fit.color_change[-1] < fit.color_change[0]
    assert len(fit.timings["lighting_ms"]) == fit.passes


def test_alternation_with_noise_and_highlights(scene):
    out = _render(scene, 1)
    noisy = color_sensor(_corrupt(out, out.color), np.random.default_rng(5), noise=0.01)
    fit = fit_appearance(pixel_samples(out, scene["F"], noisy), scene["model"], AppearanceOptions(order=1))
    assert _rel(fit.sh, _light(1)) < 0.03  # measured 0.010
    assert np.sqrt(np.mean((fit.albedo_coeffs - scene["c"]) ** 2)) < 0.04  # measured 0.013
    plain = fit_appearance(pixel_samples(out, scene["F"], noisy), scene["model"],
                           AppearanceOptions(order=1, loss="linear"))
    assert _rel(plain.sh, _light(1)) > 10 * _rel(fit.sh, _light(1))  # measured 0.46


@pytest.mark.parametrize("gain", [0.6, 1.5])
def test_scale_ambiguity_goes_to_the_lighting(scene, gain):
    """``gain x`` the image is ``gain x albedo`` under the same light, or the same albedo under
    ``gain x`` the light: the fit keeps the albedo at the model's level (its mean and prior) and
    scales every SH band, the l = 0 band carrying the brightness."""
    out = _render(scene, 1)
    # the plain loss: a robust weight compares residuals with a scale in colour units, which a
    # gain changes (by ~1e-4 here, where the floor of the automatic scale is reached)
    o = AppearanceOptions(order=1, loss="linear", prior_weight=1e-8, alternations=30, tol=1e-11)
    ref = fit_appearance(pixel_samples(out, scene["F"], out.color), scene["model"], o)
    fit = fit_appearance(pixel_samples(out, scene["F"], gain * np.asarray(out.color)), scene["model"], o)
    # the same coefficients at any prior weight (the data term is relative to the colour)
    np.testing.assert_allclose(fit.albedo_coeffs, ref.albedo_coeffs, atol=1e-6)
    np.testing.assert_allclose(fit.sh, gain * ref.sh, rtol=1e-6, atol=1e-9)
    # and near the truth: the brightness in every band of the lighting, l = 0 included
    np.testing.assert_allclose(fit.albedo_coeffs, scene["c"], atol=0.02)
    np.testing.assert_allclose(fit.sh, gain * _light(1), rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(fit.sh[0] / ref.sh[0], gain, rtol=1e-6)
    # the other reading, albedo x gain under the true light, is not in the model: most of the
    # mean lies outside the components' span
    Bs = scene["model"].basis.astype(np.float64) * scene["model"].std
    mean = scene["model"].mean.ravel()
    off = mean - Bs @ np.linalg.lstsq(Bs, mean, rcond=None)[0]
    assert np.linalg.norm(off) > 0.9 * np.linalg.norm(mean)


def test_level_carry(scene):
    """A coarser level (vertices = the first rows of the sphere, half the image) fitted with the
    level's rows of the albedo model gives the same lighting and albedo coefficients."""
    V3, F3 = _icosphere(3)
    V = scene["V"]
    np.testing.assert_array_equal(V3, V[: len(V3)])
    rng = np.random.default_rng(2)
    # components smooth over the surface, so that the coarse mesh represents them
    X = V / RADIUS
    mono = np.column_stack([np.ones(len(V)), X, X ** 2, X[:, [0]] * X[:, [1]], np.sin(3 * X)])
    basis = np.einsum("nd,dcm->ncm", mono, rng.normal(size=(mono.shape[1], 3, M))).reshape(3 * len(V), M)
    basis /= np.linalg.norm(basis, axis=0)
    full = AlbedoModel(mean=scene["model"].mean, basis=basis.astype(np.float32), std=np.linspace(4, 1, M))
    level = AlbedoModel(mean=full.mean[: len(V3)], basis=full.basis[: 3 * len(V3)], std=full.std)
    L = _light(1)
    c = 0.8 * rng.normal(size=M)
    out = scene["renderer"].render(V, POSE, albedo=albedo_vertices(full, c), coeffs=L)
    half = CAMERA.scaled(0.5)
    out3 = Renderer(half, F3).cast(V3, POSE)
    # the half-size image: means of 2x2 blocks
    img = np.asarray(out.color).reshape(half.height, 2, half.width, 2, 3).mean(axis=(1, 3))
    mask = np.asarray(out.mask).reshape(half.height, 2, half.width, 2).all(axis=(1, 3))
    s3 = pixel_samples(out3, F3, img, mask=mask)
    fit = fit_albedo(s3, level, lighting=L, prior_weight=0.0)
    assert np.abs(fit.coeffs - c).max() < 0.05  # measured 0.016: the coarse mesh's interpolation
    light = fit_lighting(s3, 1, albedo=albedo_vertices(level, c))
    assert _rel(light.coeffs, L) < 0.01  # measured 0.004


# ----------------------------------------------------------------------------- bad input
def test_bad_input(scene):
    V, F, model = scene["V"], scene["F"], scene["model"]
    out = _render(scene, 1)
    img = np.asarray(out.color)
    away = Pose(np.eye(3), np.array([0.0, 0.0, -DIST]))  # the sphere behind the camera
    with pytest.raises(InputError, match="no visible pixels"):
        pixel_samples(scene["renderer"].cast(V, away), F, img)
    with pytest.raises(InputError, match="no visible pixels"):
        pixel_samples(out, F, img, mask=np.zeros(CAMERA.shape, bool))
    with pytest.raises(InputError, match="image"):
        pixel_samples(out, F, img[:-1])
    with pytest.raises(InputError, match="hit_face"):
        pixel_samples(out, F[:10], img)
    bad = img.copy()
    bad[out.mask] = np.nan
    with pytest.raises(InputError, match="NaN"):
        pixel_samples(out, F, bad)
    s = pixel_samples(out, F, img)
    with pytest.raises(InputError, match="albedo"):
        fit_lighting(s, 1)
    with pytest.raises(InputError, match="rows"):
        fit_lighting(s, 1, albedo=scene["albedo"][:-1])
    with pytest.raises(InputError, match="order"):
        fit_lighting(s, 3, albedo=scene["albedo"])
    with pytest.raises(InputError, match="weights"):
        fit_lighting(s, 1, albedo=scene["albedo"], weights=np.zeros(s.n_pixels))
    with pytest.raises(InputError, match="normals"):
        fit_lighting((s.colors, s.normals[:-1], s.colors), 1)
    with pytest.raises(InputError, match="no visible pixels"):
        fit_lighting((np.zeros((0, 3)),) * 3, 1)
    with pytest.raises(InputError, match="black"):
        fit_lighting(pixel_samples(out, F, np.zeros_like(img)), 1, albedo=scene["albedo"])
    with pytest.raises(InputError, match="loss"):
        fit_lighting(s, 1, albedo=scene["albedo"], loss="tukey")
    with pytest.raises(InputError, match="lighting"):
        fit_albedo(s, model)
    small = AlbedoModel(mean=model.mean[:-1], basis=model.basis[:-3], std=model.std)
    with pytest.raises(InputError, match="vertices"):
        fit_albedo(s, small, lighting=_light(1))
    with pytest.raises(InputError, match="rows"):
        fit_albedo((s.colors, s.colors, s.colors, np.zeros((3, M))), prior_weight=0.0)
    with pytest.raises(InputError, match="prior_weight"):
        fit_albedo(s, model, lighting=_light(1), prior_weight=-1.0)
    with pytest.raises(InputError, match="lighting"):
        fit_appearance(s, model, AppearanceOptions(order=2), lighting=_light(1))
    with pytest.raises(InputError, match="PixelSamples"):
        fit_appearance((s.colors, s.normals, s.colors), model)
    for bad_options in ({"order": 3}, {"loss": "tukey"}, {"prior_weight": -1.0}, {"alternations": 0},
                        {"shading": "flat"}):
        with pytest.raises(OptionsError):
            AppearanceOptions(**bad_options)


def test_inputs_unchanged_and_results_read_only(scene):
    out = _render(scene, 1)
    img = np.array(out.color)
    albedo = scene["albedo"].copy()
    s = pixel_samples(out, scene["F"], img)
    before = (img.copy(), albedo.copy())
    light = fit_lighting(s, 1, albedo=albedo)
    fit = fit_appearance(s, scene["model"], AppearanceOptions(alternations=2))
    np.testing.assert_array_equal(img, before[0])
    np.testing.assert_array_equal(albedo, before[1])
    for a in (s.colors, s.weights, light.coeffs, light.weights, fit.albedo_coeffs, fit.sh):
        assert not a.flags.writeable


def test_max_pixels_keeps_an_even_subset(scene):
    out = _render(scene, 1)
    s = pixel_samples(out, scene["F"], out.color, max_pixels=1000)
    assert s.n_pixels == 1000 and np.isin(s.pixels, out.pixels).all()
    assert np.ptp(s.pixels) > 0.95 * np.ptp(out.pixels)  # spread over the whole face
    np.testing.assert_allclose(fit_lighting(s, 1, albedo=scene["albedo"]).coeffs, _light(1), atol=1e-10)
    assert pixel_samples(out, scene["F"], out.color, max_pixels=10 ** 6).n_pixels == len(out.pixels)
    with pytest.raises(InputError, match="max_pixels"):
        pixel_samples(out, scene["F"], out.color, max_pixels=0)


@pytest.mark.parametrize("order", [1, 2])
def test_joint_steps_finish_what_the_alternation_starts(scene, order):
    """Two alternations leave the shared directions of lighting and albedo unsettled; the joint
    Gauss-Newton steps on both (appearance_joint) reach the truth of a noise-free render, never
    raising the energy."""
    out = _render(scene, order)
    s = pixel_samples(out, scene["F"], out.color)
    base = dict(order=order, prior_weight=1e-9, robust_scale=0.02, alternations=2, tol=0.0)
    alone = fit_appearance(s, scene["model"], AppearanceOptions(**base, joint_iterations=0))
    joint = fit_appearance(s, scene["model"], AppearanceOptions(**base, joint_iterations=10, joint_tol=1e-12))
    err = lambda f: np.sqrt(np.mean((f.albedo_coeffs - scene["c"]) ** 2))  # noqa: E731
    # measured: order 1 1e-5 against 5e-4, order 2 likewise or more
    assert err(joint) < 1e-4 and err(joint) < 0.1 * err(alone)
    np.testing.assert_allclose(joint.sh, _light(order), atol=1e-5)
    e = np.asarray(joint.energy_history)
    assert (np.diff(e) <= 1e-12 * e[0]).all() and len(e) > len(alone.energy_history)
    assert joint.timings["joint_ms"] > 0 and alone.timings["joint_ms"] == 0
    # the results carry the joint fit's coefficients and residuals
    assert joint.lighting.residual_rms < alone.lighting.residual_rms
    for bad in (-1, 2.5):
        with pytest.raises(OptionsError):
            AppearanceOptions(joint_iterations=bad)
    assert not joint.lighting.weights.flags.writeable
