"""Spherical harmonics: band counts, orthonormality, Jacobian, lobe convolution, analytic shading."""

from __future__ import annotations

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.geometry import sh


def _unit(rng, k):
    v = rng.normal(size=(k, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_band_counts():
    assert sh.n_bands(1) == 4 and sh.n_bands(2) == 9
    assert sh.order_of(4) == 1 and sh.order_of(9) == 2
    n = _unit(np.random.default_rng(0), 5)
    assert sh.sh_basis(n, 1).shape == (5, 4)
    assert sh.sh_basis(n, 2).shape == (5, 9)
    assert sh.sh_basis_jacobian(n, 1).shape == (5, 4, 3)
    assert sh.sh_basis_jacobian(n, 2).shape == (5, 9, 3)
    # order 1 is a prefix of order 2: coefficients of either order share band meaning
    np.testing.assert_array_equal(sh.sh_basis(n, 2)[:, :4], sh.sh_basis(n, 1))
    assert list(sh.band_degrees(2)) == [0, 1, 1, 1, 2, 2, 2, 2, 2]
    for bad in (0, 3):
        with pytest.raises(InputError):
            sh.n_bands(bad)
    with pytest.raises(InputError):
        sh.order_of(5)


@pytest.mark.parametrize("order", [1, 2])
def test_basis_orthonormal_on_sphere(order):
    from scipy.integrate import lebedev_rule

    # degree-7 Lebedev rule integrates the degree-4 products Y_i Y_j exactly
    x, w = lebedev_rule(7)
    B = sh.sh_basis(x.T, order)
    gram = B.T @ (w[:, None] * B)
    np.testing.assert_allclose(gram, np.eye(sh.n_bands(order)), atol=1e-12)


def test_band_order_and_constants():
    # the documented table: Y1-1 ~ y, Y10 ~ z, Y11 ~ x; Y20 peaks at the poles
    e = np.eye(3)
    B = sh.sh_basis(e, 2)
    c1 = np.sqrt(3 / (4 * np.pi))
    np.testing.assert_allclose(B[:, 1], [0, c1, 0])
    np.testing.assert_allclose(B[:, 2], [0, 0, c1])
    np.testing.assert_allclose(B[:, 3], [c1, 0, 0])
    np.testing.assert_allclose(B[:, 6], np.sqrt(5 / (16 * np.pi)) * np.array([-1, -1, 2]))
    np.testing.assert_allclose(B[:, 8], np.sqrt(15 / (16 * np.pi)) * np.array([1, -1, 0]))
    np.testing.assert_allclose(B[:, 0], 0.5 / np.sqrt(np.pi))


@pytest.mark.parametrize("order", [1, 2])
def test_jacobian_matches_finite_differences(order):
    n = _unit(np.random.default_rng(1), 20)
    J = sh.sh_basis_jacobian(n, order)
    h = 1e-6
    for j in range(3):
        d = np.zeros(3)
        d[j] = h
        fd = (sh.sh_basis(n + d, order) - sh.sh_basis(n - d, order)) / (2 * h)
        np.testing.assert_allclose(J[:, :, j], fd, atol=1e-8)


def test_convolution_of_a_directional_light_is_funk_hecke():
    # a radiance delta at d projects to Y_k(d); lobe-convolved it must give the Funk-Hecke sum
    rng = np.random.default_rng(2)
    d = _unit(rng, 1)[0]
    L = np.repeat(sh.sh_basis(d[None], 2).T, 3, axis=1)
    coeffs = sh.convolve_cosine_lobe(L)
    n = _unit(rng, 50)
    c = n @ d
    expected = 0.25 + 0.5 * c + 5 / 16 * 0.5 * (3 * c**2 - 1)
    np.testing.assert_allclose(sh.irradiance(n, coeffs), np.repeat(expected[:, None], 3, 1),
                               atol=1e-12)


@pytest.mark.parametrize("order,bound", [(1, 0.25), (2, 0.094)])
def test_ambient_directional_matches_analytic_irradiance(order, bound):
    rng = np.random.default_rng(3)
    ambient = np.array([0.3, 0.25, 0.2])
    strength = np.array([0.7, 0.6, 0.5])
    d = np.array([0.3, -0.5, -0.8])
    coeffs = sh.ambient_directional(ambient, d, strength, order)
    assert coeffs.shape == (sh.n_bands(order), 3)
    n = _unit(rng, 2000)
    c = n @ (d / np.linalg.norm(d))
    got = sh.irradiance(n, coeffs)
    # exact: the truncated Funk-Hecke series of the clamped cosine
    series = 0.25 + 0.5 * c + (5 / 32 * (3 * c**2 - 1) if order == 2 else 0.0)
    np.testing.assert_allclose(got, ambient + series[:, None] * strength, atol=1e-12)
    # and within the known truncation error of the true irradiance ambient + s max(0, n.d)
    true = ambient + np.maximum(c, 0)[:, None] * strength
    err = np.abs(got - true) / strength
    assert err.max() <= bound + 1e-9
    assert err.max() > 0.8 * bound  # the bound is tight, so a wrong series would show
    # a pure ambient light shades every normal alike at any order
    flat = sh.irradiance(n, sh.ambient_directional(0.4, d, 0.0, order))
    np.testing.assert_allclose(flat, 0.4, atol=1e-12)


def test_shade_is_albedo_times_irradiance():
    rng = np.random.default_rng(4)
    n = _unit(rng, 10)
    albedo = rng.uniform(0.2, 0.9, size=(10, 3))
    coeffs = sh.ambient_directional(0.2, [0, 0, -1], 0.8, 2)
    np.testing.assert_allclose(sh.shade(albedo, n, coeffs), albedo * sh.irradiance(n, coeffs))
    # a surface facing a light at the camera: ambient + strength (+ order-2 overshoot 1/16)
    face = sh.shade(np.ones((1, 3)), np.array([[0.0, 0.0, -1.0]]), coeffs)
    np.testing.assert_allclose(face, 0.2 + 0.8 * (1 + 1 / 16))


def test_bad_input():
    n = _unit(np.random.default_rng(5), 3)
    with pytest.raises(InputError, match="normals"):
        sh.sh_basis(n[:, :2], 1)
    with pytest.raises(InputError, match="normals"):
        sh.sh_basis(np.array([[np.nan, 0, 1]]), 1)
    with pytest.raises(InputError, match="coeffs"):
        sh.irradiance(n, np.zeros((5, 3)))
    with pytest.raises(InputError, match="coeffs"):
        sh.irradiance(n, np.zeros(4))
    with pytest.raises(InputError, match="albedo"):
        sh.shade(np.ones((2, 3)), n, np.zeros((4, 3)))
    with pytest.raises(InputError, match="direction"):
        sh.ambient_directional(0.1, [0, 0, 0], 1.0, 1)
    with pytest.raises(InputError, match="ambient"):
        sh.ambient_directional([0.1, 0.2], [0, 0, 1], 1.0, 1)
