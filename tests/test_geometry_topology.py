"""mesh_stats on tiny meshes whose answers are known by hand."""

from pathlib import Path

import numpy as np
import pytest

from femtools.errors import MeshValidationError
from femtools.geometry.topology import MeshStats, boundary_loops, mesh_stats

ICT = Path(__file__).resolve().parents[1].parent / "shared/data/ict_facekit/ict_face_light.npz"


def triangle():
    return np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]])


def tetrahedron():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])  # CCW seen from outside
    return V, F


def grid(n=5, hole=True):
    """n x n unit quads in the z=0 plane, split into triangles; optionally drop the centre quad."""
    xs = np.arange(n + 1, dtype=np.float64)
    X, Y = np.meshgrid(xs, xs, indexing="xy")
    V = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    F = []
    for j in range(n):
        for i in range(n):
            if hole and i == n // 2 and j == n // 2:
                continue
            a = j * (n + 1) + i
            b, c, d = a + 1, a + n + 2, a + n + 1
            F += [[a, b, c], [a, c, d]]
    return V, np.array(F)


def test_single_triangle():
    s = mesh_stats(*triangle())
    assert (s.n_vertices, s.n_faces, s.n_edges) == (3, 1, 3)
    assert s.n_boundary_loops == 1 and s.boundary_loop_lengths == (3,)
    assert s.boundary_loop_perimeters_mm[0] == pytest.approx(2 + np.sqrt(2))
    assert s.euler_characteristic == 1 and s.n_components == 1
    assert s.surface_area_mm2 == pytest.approx(0.5)
    assert s.edge_length_min_mm == pytest.approx(1.0)
    assert s.edge_length_max_mm == pytest.approx(np.sqrt(2))
    assert s.edge_length_median_mm == pytest.approx(1.0)
    assert s.extent_mm == (1.0, 1.0, 0.0)
    assert s.is_clean and not s.is_closed


def test_closed_tetrahedron():
    s = mesh_stats(*tetrahedron())
    assert s.n_boundary_loops == 0 and s.n_boundary_edges == 0 and s.is_closed
    assert s.euler_characteristic == 2
    assert s.n_edges == 6 and s.n_inconsistent_edges == 0 and s.is_clean
    assert s.surface_area_mm2 == pytest.approx(1.5 + np.sqrt(3) / 2)


def test_flipped_face_is_inconsistent():
    V, F = tetrahedron()
    F = F.copy()
    F[3] = F[3, ::-1]
    s = mesh_stats(V, F)
    assert s.n_inconsistent_edges == 3  # each edge of the flipped face
    # Two triangles sharing an edge, one wound the other way.
    V2 = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    s2 = mesh_stats(V2, np.array([[0, 1, 2], [0, 2, 3]]))
    s3 = mesh_stats(V2, np.array([[0, 1, 2], [0, 3, 2]]))
    assert s2.n_inconsistent_edges == 0 and s3.n_inconsistent_edges == 1
    assert s3.examples["inconsistent_edges"] == [[0, 2]]
    assert s3.n_boundary_loops == 1 and s3.boundary_loop_lengths == (4,)


def test_grid_with_hole_has_two_loops():
    s = mesh_stats(*grid(5, hole=True))
    assert s.n_boundary_loops == 2
    assert s.boundary_loop_lengths == (20, 4)  # outer rim first (longest perimeter)
    assert s.boundary_loop_perimeters_mm == pytest.approx((20.0, 4.0))
    assert s.euler_characteristic == 0  # disc with one hole
    assert s.surface_area_mm2 == pytest.approx(24.0)
    assert s.n_edges == 60 + 24  # grid edges (the hole keeps its rim) + one diagonal per quad
    no_hole = mesh_stats(*grid(5, hole=False))
    assert no_hole.n_boundary_loops == 1 and no_hole.euler_characteristic == 1


def test_boundary_fallback_agrees_with_igl():
    V, F = grid(4, hole=True)
    s = mesh_stats(V, F)
    from femtools.geometry.topology import _unique_rows  # noqa: PLC0415

    half = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    E, inv = _unique_rows(np.sort(half, axis=1))
    Eb = E[np.bincount(inv) == 1]
    fallback = boundary_loops(F, Eb, manifold=False)
    assert sorted(sorted(loop) for loop in fallback) == sorted(sorted(loop) for loop in s.boundary_loops)
    # Each walked loop visits its vertices in boundary order: consecutive vertices share an edge.
    edges = {frozenset(e) for e in Eb.tolist()}
    for loop in fallback:
        assert all(frozenset((loop[i], loop[(i + 1) % len(loop)])) in edges for i in range(len(loop)))


def test_nonmanifold_fan():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]])
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    s = mesh_stats(V, F)
    assert s.n_nonmanifold_edges == 1
    assert s.examples["nonmanifold_edges"] == [[0, 1]]
    assert not s.boundary_manifold and not s.is_clean
    assert s.n_boundary_edges == 6


def test_bowtie_nonmanifold_vertex():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]])
    s = mesh_stats(V, np.array([[0, 1, 2], [0, 3, 4]]))
    assert s.n_nonmanifold_vertices == 1 and s.examples["nonmanifold_vertices"] == [0]
    assert s.n_nonmanifold_edges == 0
    assert sum(s.boundary_loop_lengths) == s.n_boundary_edges == 6


def test_duplicate_and_degenerate_faces():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]])
    F = np.array([[0, 1, 2], [2, 0, 1], [0, 0, 1], [0, 1, 3]])  # dup (rotated), repeated index, collinear
    s = mesh_stats(V, F)
    assert s.n_duplicate_faces == 1 and s.examples["duplicate_faces"] == [1]
    assert s.n_degenerate_faces == 2 and s.examples["degenerate_faces"] == [2, 3]
    # A duplicate face wound the other way (a two-sided patch) is also a duplicate.
    s2 = mesh_stats(V[:3], np.array([[0, 1, 2], [0, 2, 1]]))
    assert s2.n_duplicate_faces == 1 and s2.n_boundary_loops == 1


def test_unreferenced_vertex_and_components():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [50, 50, 50], [5, 0, 0], [6, 0, 0], [5, 1, 0]])
    s = mesh_stats(V, np.array([[0, 1, 2], [4, 5, 6]]))
    assert s.n_unreferenced_vertices == 1 and s.examples["unreferenced_vertices"] == [3]
    assert s.n_components == 2 and s.n_boundary_loops == 2
    assert s.bbox_max_mm == (6.0, 1.0, 0.0)  # the stray vertex is not part of the surface
    assert s.euler_characteristic == 2


def test_to_dict_json_ready_and_frozen():
    import json

    s = mesh_stats(*grid(3))
    d = s.to_dict()
    assert "boundary_loops" not in d and len(s.to_dict(loops=True)["boundary_loops"]) == 2
    json.dumps(d, allow_nan=False)
    assert d["is_closed"] is False and d["n_boundary_loops"] == 2
    with pytest.raises(AttributeError):
        s.n_faces = 3  # frozen
    rows = s.summary_rows()
    assert {"quantity": "boundary loops", "value": 2} in rows
    empty = mesh_stats(np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int64)).to_dict()
    assert empty["edge_length_mean_mm"] is None and empty["n_components"] == 0


def test_inputs_not_mutated_and_readonly_ok():
    V, F = grid(3)
    V0, F0 = V.copy(), F.copy()
    V.setflags(write=False)
    F.setflags(write=False)
    mesh_stats(V, F)
    assert np.array_equal(V, V0) and np.array_equal(F, F0)
    mesh_stats(V.astype(np.float32), F.astype(np.int32))  # other dtypes are accepted


@pytest.mark.parametrize(
    "V, F, match",
    [
        (np.zeros((3, 3)), np.array([[0, 1, 3]]), "index >= n_vertices"),
        (np.zeros((3, 3)), np.array([[0, -1, 2]]), "negative"),
        (np.array([[0.0, 0, 0], [np.nan, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]), "NaN"),
        (np.zeros((3, 2)), np.array([[0, 1, 2]]), "shape"),
    ],
)
def test_bad_input_names_mesh(V, F, match):
    with pytest.raises(MeshValidationError, match=match) as exc:
        mesh_stats(V, F, name="bad.obj")
    assert str(exc.value).startswith("bad.obj")


def test_ict_face_light():
    if not ICT.is_file():
        pytest.skip(f"ICT-FaceKit light model absent: {ICT}")
    d = np.load(ICT)
    V = d["neutral"].astype(np.float64) * 10.0  # cm -> mm
    Q = d["quads"].astype(np.int64)
    s = mesh_stats(V, np.concatenate([Q[:, [0, 1, 2]], Q[:, [0, 2, 3]]]))
    assert isinstance(s, MeshStats)
    assert s.n_boundary_loops == 4  # neck rim, mouth, two eyes
    assert s.euler_characteristic == 2 - 4 and s.n_components == 1 and s.is_clean
    assert 200 < s.boundary_loop_perimeters_mm[0] < 1000  # the rim is the longest
    assert 200 < max(s.extent_mm) < 450
