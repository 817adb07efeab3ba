"""Correspondence error against a known truth (registration/quality.py), on analytic meshes."""

from __future__ import annotations

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.registration.quality import REGIONS, check_truth, correspondence_quality


def _grid(nx: int, ny: int, spacing: float = 1.0):
    """A flat ``nx x ny`` vertex grid in z = 0 (mm), two CCW triangles per cell (normal +z)."""
    x, y = np.meshgrid(np.arange(nx) * spacing, np.arange(ny) * spacing, indexing="ij")
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]).astype(np.int64)
    return V, F


def test_constant_offset_splits_into_tangential_and_normal():
    V, F = _grid(21, 21)
    q = correspondence_quality(V + [0.3, 0.0, 0.4], V, F)
    np.testing.assert_allclose(q.error, 0.5)
    np.testing.assert_allclose(q.tangential, 0.3, atol=1e-12)
    np.testing.assert_allclose(q.normal, 0.4, atol=1e-12)
    s = q.summary()["regions"]["all"]
    assert s["n"] == 441 and s["mean"] == pytest.approx(0.5) and s["p95"] == pytest.approx(0.5)
    assert s["tangential_mean"] == pytest.approx(0.3) and s["normal_mean"] == pytest.approx(0.4)


def test_regions_near_the_boundary_and_landmarks():
    V, F = _grid(21, 21)  # 20 x 20 mm: the boundary is the square's edge
    rng = np.random.default_rng(0)
    err = rng.uniform(0.0, 1.0, len(V))
    q = correspondence_quality(V + err[:, None] * [1.0, 0.0, 0.0], V, F, landmarks=[0, 220, 220], boundary_mm=5.0)
    to_edge = np.minimum.reduce([V[:, 0], 20 - V[:, 0], V[:, 1], 20 - V[:, 1]])
    np.testing.assert_array_equal(q.regions["interior"], to_edge > 5.0)
    assert q.regions["interior"].sum() == 9 * 9 and q.regions["near_boundary"].sum() == 441 - 81
    assert np.flatnonzero(q.regions["landmarks"]).tolist() == [0, 220]
    s = q.summary()["regions"]
    assert s["interior"]["mean"] == pytest.approx(err[to_edge > 5].mean())
    assert s["near_boundary"]["median"] == pytest.approx(np.median(err[to_edge <= 5]))
    assert s["landmarks"]["mean"] == pytest.approx(err[[0, 220]].mean())
    assert set(s) == set(REGIONS)


def test_vertices_without_truth_are_excluded_and_move_the_boundary():
    V, F = _grid(21, 21)
    truth = V.copy()
    truth[V[:, 0] > 15] = np.nan  # the donor stops at x = 15: a crop line inside the model
    q = correspondence_quality(V + [0.0, 0.2, 0.0], truth, F)
    has = V[:, 0] <= 15
    assert np.isnan(q.error[~has]).all() and np.allclose(q.error[has], 0.2)
    to_edge = np.minimum.reduce([V[:, 0], 15 - V[:, 0], V[:, 1], 20 - V[:, 1]])
    np.testing.assert_array_equal(q.regions["interior"], has & (to_edge > 5))
    assert q.regions["interior"].sum() == 4 * 9
    assert q.summary()["regions"]["all"]["n"] == int(has.sum())


def _cylinder(R=50.0, nt=41, ny=21):
    """A patch of the cylinder x^2 + z^2 = R^2 (axis y), outward CCW triangles."""
    t = np.linspace(-0.6, 0.6, nt)
    y = np.linspace(-20, 20, ny)
    T, Y = np.meshgrid(t, y, indexing="ij")
    V = np.column_stack([R * np.sin(T.ravel()), Y.ravel(), R * np.cos(T.ravel())])
    idx = np.arange(nt * ny).reshape(nt, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.column_stack([a, c, b]), np.column_stack([a, d, c])]).astype(np.int64)
    return V, F, T.ravel()


def test_curved_surface_rotation_is_tangential_and_scaling_normal():
    R = 50.0
    V, F, t = _cylinder(R)
    inner = (np.abs(t) < 0.55) & (np.abs(V[:, 1]) < 19)  # off the patch's edge, where normals are one-sided
    theta = 0.02
    c, s = np.cos(theta), np.sin(theta)
    rot = V @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]).T  # about the cylinder's axis
    q = correspondence_quality(rot, V, F)
    np.testing.assert_allclose(q.tangential[inner], R * np.sin(theta), rtol=1e-3)
    np.testing.assert_allclose(q.normal[inner], R * (1 - np.cos(theta)), rtol=1e-2)
    grown = V * [1.01, 1.0, 1.01]  # radius + 0.5 mm: straight off the surface
    q = correspondence_quality(grown, V, F)
    np.testing.assert_allclose(q.normal[inner], 0.01 * R, rtol=1e-3)
    assert q.tangential[inner].max() < 1e-3 * q.normal[inner].min() + 1e-9


def test_bad_truth_is_refused():
    V, F = _grid(5, 5)
    with pytest.raises(InputError, match=r"\(25, 3\)"):
        correspondence_quality(V, V[:-1], F)
    bad = V.copy()
    bad[3, 1] = np.nan  # a row half NaN: neither a position nor "no counterpart"
    with pytest.raises(InputError, match="all NaN"):
        check_truth(bad, 25)
    bad[3] = np.inf
    with pytest.raises(InputError, match="finite"):
        check_truth(bad, 25)
    with pytest.raises(InputError, match="no model vertex"):
        check_truth(np.full((25, 3), np.nan), 25)


def test_inputs_not_mutated():
    V, F = _grid(6, 6)
    truth = V.copy()
    truth[0] = np.nan
    Vr = V + 0.1
    copies = [a.copy() for a in (Vr, truth, F)]
    correspondence_quality(Vr, truth, F, landmarks=[1, 2])
    for a, b in zip((Vr, truth, F), copies):
        np.testing.assert_array_equal(a, b)


def test_boundary_test_flags_closest_points_on_the_rim():
    """The registration's boundary rejection (femtools.geometry.boundary), on a flat square with a hole."""
    from femtools.geometry.boundary import BoundaryTest
    from femtools.geometry.surface import SurfaceQuery

    V, F = _grid(11, 11)  # 10 x 10 mm
    c = V[F].mean(axis=1)
    F = F[~((np.abs(c[:, 0] - 5) < 1) & (np.abs(c[:, 1] - 5) < 1))]  # a 2 x 2 mm hole in the middle
    rim = BoundaryTest(F, len(V))
    assert rim.vertex_on_boundary.sum() == 40 + 8  # the square's rim and the hole's
    q = SurfaceQuery(V, F)
    P = np.array([[5.0, 2.0, 1.0],    # above the interior: not on the rim
                  [12.0, 5.0, 0.0],   # beyond the right edge: on the rim (an edge)
                  [-1.0, -1.0, 0.5],  # beyond a corner: on the rim (a vertex)
                  [5.0, 5.0, 0.3],    # over the hole: on the hole's rim
                  [9.5, 5.2, 0.2]])   # inside, near the edge: not on the rim
    cp = q.closest_points(P)
    np.testing.assert_array_equal(rim.on_boundary(cp.face, cp.bary), [False, True, True, True, False])
    closed = BoundaryTest(np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]]), 4)  # a tetrahedron
    assert not closed.has_boundary and not closed.on_boundary(np.array([0]), np.array([[1.0, 0, 0]])).any()
