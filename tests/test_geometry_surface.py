"""SurfaceQuery closest points / barycentrics / nearest vertices, vertex normals, reject_pairs."""

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.geometry.surface import SurfaceQuery, reject_pairs, vertex_normals
from tests.conftest import quad_grid


@pytest.fixture(scope="module")
def plane():
    from femtools.mesh import triangulate

    V, Q, _, _ = quad_grid(6, 5, size=100.0)
    F, _ = triangulate(Q)
    return V, F


@pytest.fixture(scope="module")
def sphere():
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius=50.0, resolution=40)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64)


def test_barycentric_convention_single_triangle():
    V = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]]) + 1000.0  # far from origin
    q = SurfaceQuery(V, np.array([[0, 1, 2]]))
    c = q.closest_points(np.array([[1002.0, 1003.0, 1005.0]]))
    np.testing.assert_allclose(c.bary[0], [0.5, 0.2, 0.3], atol=1e-6)
    np.testing.assert_allclose(c.points[0], [1002.0, 1003.0, 1000.0], atol=1e-5)
    assert c.distance[0] == pytest.approx(5.0, abs=1e-5)
    np.testing.assert_allclose(c.normal[0], [0, 0, 1], atol=1e-12)


def test_points_above_plane(plane):
    V, F = plane
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(5, 95, 200), rng.uniform(5, 75, 200), rng.uniform(-20, 20, 200)])
    c = SurfaceQuery(V, F).closest_points(P)
    np.testing.assert_allclose(c.points, P * [1, 1, 0], atol=1e-5)
    np.testing.assert_allclose(c.distance, np.abs(P[:, 2]), atol=1e-5)
    # Barycentric weights reproduce the points from the reported face corners.
    np.testing.assert_allclose(np.einsum("kj,kjd->kd", c.bary, V[F[c.face]]), c.points, atol=1e-9)
    assert (c.bary >= 0).all() and np.allclose(c.bary.sum(1), 1.0)
    np.testing.assert_allclose(c.normal, np.tile([0, 0, 1.0], (200, 1)), atol=1e-12)
    assert not c.points.flags.writeable


def test_points_near_sphere(sphere):
    V, F = sphere
    rng = np.random.default_rng(1)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(45, 55, size=500)
    c = SurfaceQuery(V, F).closest_points(d * r[:, None])
    # The chordal error of a 40-resolution sphere of radius 50 is below 0.2 mm.
    np.testing.assert_allclose(c.distance, np.abs(r - 50.0), atol=0.2)
    np.testing.assert_allclose(np.linalg.norm(c.points, axis=1), 50.0, atol=0.2)
    assert (np.einsum("ij,ij->i", c.normal, d) > 0.99).all()  # outward


def test_nearest_vertices(sphere):
    V, F = sphere
    q = SurfaceQuery(V, F)
    idx, dist = q.nearest_vertices(V * 1.01)
    np.testing.assert_array_equal(idx, np.arange(len(V)))
    np.testing.assert_allclose(dist, np.linalg.norm(V, axis=1) * 0.01, rtol=1e-9)
    P = np.random.default_rng(2).normal(scale=30, size=(50, 3))
    idx, dist = q.nearest_vertices(P)
    brute = np.linalg.norm(P[:, None] - V[None], axis=2)
    np.testing.assert_array_equal(idx, brute.argmin(1))
    np.testing.assert_allclose(dist, brute.min(1))


def test_vertex_normals_outward(sphere):
    V, F = sphere
    N = vertex_normals(V, F)
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0)
    assert (np.einsum("ij,ij->i", N, V / 50.0) > 0.99).all()
    assert (np.einsum("ij,ij->i", vertex_normals(V, F[:, ::-1]), V) < 0).all()  # CW -> inward


def test_reject_pairs():
    d = np.array([0.5, 2.9, 3.1, np.nan, 1.0, 1.0])
    up = np.tile([0, 0, 1.0], (6, 1))
    tilted = up.copy()
    tilted[4] = [np.sin(np.deg2rad(60)), 0, np.cos(np.deg2rad(60))]  # 60 degrees
    tilted[5] = 0.0  # unknown orientation
    keep = reject_pairs(d, up, tilted * 3.0, max_distance_mm=3.0, max_normal_angle_deg=45.0)
    np.testing.assert_array_equal(keep, [True, True, False, False, False, False])
    keep = reject_pairs(d, up, tilted, max_distance_mm=3.0, max_normal_angle_deg=None)
    np.testing.assert_array_equal(keep, [True, True, False, False, True, True])
    keep = reject_pairs(d, up, tilted, max_distance_mm=None, max_normal_angle_deg=70.0)
    np.testing.assert_array_equal(keep, [True, True, True, False, True, False])


def test_bad_input(plane):
    V, F = plane
    with pytest.raises(InputError, match="donor.bin"):
        SurfaceQuery(V, F + len(V), name="donor.bin")
    q = SurfaceQuery(V, F)
    with pytest.raises(InputError, match="NaN"):
        q.closest_points(np.array([[np.nan, 0, 0]]))
    with pytest.raises(InputError, match=r"\(k, 3\)"):
        q.nearest_vertices(np.zeros((4, 2)))
    with pytest.raises(InputError, match="normals"):
        reject_pairs(np.zeros(3), np.zeros((2, 3)), np.zeros((3, 3)))


def test_full_size_like_queries_agree_with_a_kd_tree_and_the_sphere():
    """11.5K queries near a ~50K-vertex / 100K-face surface, the size of a full model (their
    speed: benchmarks/bench_io_queries.py): nearest vertices are scipy's, closest points lie on
    their triangles, no farther than the nearest vertex, and on the sphere's chordal band."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    m = o3d.geometry.TriangleMesh.create_sphere(radius=80.0, resolution=160)
    V, F = np.asarray(m.vertices), np.asarray(m.triangles, dtype=np.int64)
    q = SurfaceQuery(V, F)
    rng = np.random.default_rng(5)
    P = V[rng.integers(0, len(V), 11500)] * (1 + rng.normal(scale=0.02, size=(11500, 1)))
    c = q.closest_points(P)
    idx, dist = q.nearest_vertices(P)
    d_kd, _ = cKDTree(V).query(P)
    np.testing.assert_allclose(dist, d_kd, rtol=0, atol=1e-9)  # by distance: ties may pick either
    np.testing.assert_allclose(np.linalg.norm(P - V[idx], axis=1), dist, rtol=0, atol=1e-12)
    assert (c.distance <= dist + 1e-4).all()  # the BVH works in float32 (~1e-5 mm here)
    assert (c.bary >= 0).all() and np.allclose(c.bary.sum(1), 1.0)
    np.testing.assert_allclose(np.einsum("kj,kjd->kd", c.bary, V[F[c.face]]), c.points, atol=1e-9)
    # a 160-resolution sphere of radius 80 is within 0.02 mm of the true one (chordal sag)
    r = np.linalg.norm(P, axis=1)
    np.testing.assert_allclose(c.distance, np.abs(r - 80.0), atol=0.02)
    np.testing.assert_allclose(np.linalg.norm(c.points, axis=1), 80.0, atol=0.02)
