"""QSlim decimation: vertex subset, counts on target, topology kept, bounded Hausdorff, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from femtools.errors import MeshValidationError, OptionsError
from femtools.geometry.topology import mesh_stats
from femtools.pyramid import (
    decimate_chain,
    decimate_mesh,
    faces_for_vertices,
    flipped_faces,
    surface_distance,
    topology,
)

METHODS = ("pymeshlab", "fast-simplification")


@pytest.fixture(scope="module")
def small_model():
    from femtools.model import BuildOptions, build_bilinear
    from femtools.synth import preset_options
    from femtools.synth.stage import generate_tensor

    template, _, tensor = generate_tensor(preset_options("small"))
    return build_bilinear(tensor, BuildOptions(), faces=template.triangles())


@pytest.fixture(scope="module")
def mean_face(small_model):
    m = small_model
    return m.synthesize(m.mu_alpha, m.mu_beta), np.asarray(m.faces)


def sphere(subdivisions=4, radius=100.0):
    """An icosphere (2562 vertices at 4 subdivisions), CCW outward, made here (no trimesh)."""
    t = (1.0 + 5 ** 0.5) / 2
    V = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    F = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
         (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11),
         (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    V = [np.array(v, float) / np.linalg.norm(v) for v in V]
    for _ in range(subdivisions):
        mid: dict = {}

        def m(a, b):
            key = (min(a, b), max(a, b))
            if key not in mid:
                p = V[a] + V[b]
                V.append(p / np.linalg.norm(p))
                mid[key] = len(V) - 1
            return mid[key]

        F = [f for a, b, c in F for f in ((a, m(a, b), m(c, a)), (b, m(b, c), m(a, b)), (c, m(c, a), m(b, c)),
                                          (m(a, b), m(b, c), m(c, a)))]
    return np.array(V) * radius, np.array(F, dtype=np.int64)


def test_faces_for_vertices_matches_euler_on_the_model(mean_face):
    V, F = mean_face
    st = mesh_stats(V, F)
    assert faces_for_vertices(len(V), st.n_boundary_edges, st.euler_characteristic) == len(F)


@pytest.mark.parametrize("method", METHODS)
def test_decimated_sphere_hausdorff_bounded(method):
    V, F = sphere()
    d = decimate_mesh(V, F, 500, method=method)
    assert abs(d.n_vertices - 500) <= 10
    np.testing.assert_array_equal(d.V, V[d.source_index])
    sd = surface_distance(V, F, d.V, d.F)
    # 500 vertices on a sphere of radius 100 mm: edges ~17 mm, face sagitta ~0.5 mm. Vertex-subset
    # QSlim stays within a few sagittas; fast-simplification's survivors snapped back from their
    # optimal places are looser. A bad decimation (a collapsed region) is off by ~the radius.
    bound = 2.0 if method == "pymeshlab" else 4.0
    assert sd.hausdorff < bound
    assert 0 < sd.mean < bound / 4
    if method == "pymeshlab":  # snapping fast-simplification's survivors back can flip faces
        assert len(flipped_faces(d.V, d.F, V, F)) == 0
    assert topology(d.V, d.F)["euler_characteristic"] == 2


@pytest.mark.parametrize("method", METHODS)
def test_model_levels_on_target_with_topology_kept(mean_face, method):
    V, F = mean_face
    full = mesh_stats(V, F)
    targets = (2400, 1200, 600)
    levels = decimate_chain(V, F, targets, method=method)
    prev = set(range(len(V)))
    for d, k in zip(levels, targets):
        assert abs(d.n_vertices - k) <= 0.02 * k
        np.testing.assert_array_equal(d.V, V[d.source_index])  # kept at original positions
        assert set(d.source_index.tolist()) <= prev             # chained: nested levels
        prev = set(d.source_index.tolist())
        st = mesh_stats(d.V, d.F)
        assert st.n_boundary_loops == full.n_boundary_loops
        assert st.n_nonmanifold_edges == 0 and st.n_nonmanifold_vertices == 0
        assert st.n_inconsistent_edges == 0 and st.n_degenerate_faces == 0
        assert st.n_unreferenced_vertices == 0
        if method == "pymeshlab":
            assert len(flipped_faces(d.V, d.F, V, F)) == 0


def test_from_full_resolution_also_on_target(mean_face):
    V, F = mean_face
    d = decimate_mesh(V, F, 1000)
    assert abs(d.n_vertices - 1000) <= 20
    assert mesh_stats(d.V, d.F).n_boundary_loops == mesh_stats(V, F).n_boundary_loops


def test_non_manifold_mesh_is_refused():
    V, F = sphere(2)
    extra = len(V)
    a, b = F[0, 0], F[0, 1]
    V2 = np.vstack([V, V[[a, b]].mean(axis=0) + 30.0])
    F2 = np.vstack([F, [[a, b, extra]]])  # a third face on edge (a, b)
    with pytest.raises(MeshValidationError, match="non-manifold"):
        decimate_mesh(V2, F2, 50, name="bad.ply")


def test_bad_targets_are_refused(mean_face):
    V, F = mean_face
    with pytest.raises(OptionsError, match="above"):
        decimate_mesh(V, F, len(V) + 1)
    with pytest.raises(OptionsError, match="boundary"):
        decimate_mesh(V, F, 10)
    with pytest.raises(OptionsError, match="decreasing"):
        decimate_chain(V, F, (1000, 2000))
    with pytest.raises(OptionsError, match="method"):
        decimate_mesh(V, F, 1000, method="vertex-clustering")


def test_inputs_not_mutated(mean_face):
    V, F = mean_face
    V0, F0 = V.copy(), F.copy()
    decimate_mesh(V, F, 1500, method="fast-simplification")
    decimate_mesh(V, F, 1500, method="pymeshlab")
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)
