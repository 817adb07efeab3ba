"""No public function mutates its inputs (the pyvista habit: one generic test over every
array-taking function). Each call gets writable arrays; afterwards they must be unchanged."""

import copy

import numpy as np
import pytest
from conftest import quad_grid


def _mesh():
    V, Q, uv, Quv = quad_grid(5, 4)
    V = V.copy()
    V[:, 2] = np.sin(V[:, 0] / 40.0) * 10.0
    from femtools.mesh import triangulate

    F, _ = triangulate(Q)
    return V, F, Q, uv, Quv


def _tensor():
    V = _mesh()[0]
    rng = np.random.default_rng(0)
    return (V[None, None] + rng.normal(scale=2.0, size=(4, 3) + V.shape)).astype(np.float32)


def _model():
    from femtools.model import build_bilinear

    return build_bilinear(_tensor(), faces=_mesh()[1])


def _cases():
    from femtools import conventions as C
    from femtools.datasets.facewarehouse import infer_unit
    from femtools.geometry.topology import mesh_stats
    from femtools.mesh import triangulate, validate_mesh
    from femtools.model import build_bilinear, hosvd, project
    from femtools.model.projection import solve_tikhonov

    V, F, Q, uv, Quv = _mesh()
    T = _tensor()
    m = _model()
    rng = np.random.default_rng(1)
    A = rng.normal(size=(30, 4))
    from femtools.geometry.surface import SurfaceQuery, reject_pairs, vertex_normals
    from femtools.solvers.rigid import umeyama
    from femtools.transfer.correspondence import correspondence_map

    P = V + np.array([0.3, -0.2, 1.5])
    cmap = correspondence_map(P, V, F)
    return {
        "umeyama": (umeyama, (V, P), {"scale": True}),
        "vertex_normals": (vertex_normals, (V, F), {}),
        "closest_points": (SurfaceQuery(V, F).closest_points, (P,), {}),
        "reject_pairs": (reject_pairs, (np.abs(P[:, 0]), vertex_normals(V, F), vertex_normals(V, F)), {}),
        "correspondence_map": (correspondence_map, (P, V, F), {}),
        "cmap.apply": (cmap.apply, (rng.random((len(V), 3)),), {}),
        "validate_mesh": (validate_mesh, (V, F), {}),
        "triangulate": (triangulate, (Q,), {"V": V}),
        "mesh_stats": (mesh_stats, (V, F), {}),
        "face_normals": (C.face_normals, (V, F), {}),
        "opencv_to_model": (C.opencv_to_model, (V,), {}),
        "infer_unit": (infer_unit, (V,), {}),
        "hosvd": (hosvd, (T,), {"id_dims": 3, "exp_dims": 2}),
        "build_bilinear": (build_bilinear, (T,), {"faces": F}),
        "synthesize": (m.synthesize, (m.mu_alpha.copy(), m.mu_beta.copy()), {}),
        "identity_basis": (m.identity_basis, (m.mu_beta.copy(),), {}),
        "project": (project, (m, T[1, 2].astype(np.float64)), {"alpha0": m.mu_alpha.copy()}),
        "solve_tikhonov": (solve_tikhonov, (A, rng.normal(size=30), 0.5, np.ones(4), np.zeros(4)), {}),
    }


CASES = list(_cases())


@pytest.mark.parametrize("name", CASES)
def test_inputs_unchanged(name):
    fn, args, kwargs = _cases()[name]
    before = copy.deepcopy((args, kwargs))
    fn(*args, **kwargs)
    for a, b in zip(list(args) + list(kwargs.values()), list(before[0]) + list(before[1].values())):
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=f"{name} changed an input array")


def test_writers_leave_inputs_unchanged(tmp_path):
    from femtools.datasets.facewarehouse import write_facewarehouse
    from femtools.mesh import write_obj, write_ply

    V, F, Q, uv, Quv = _mesh()
    T = _tensor()
    keep = [a.copy() for a in (V, F, Q, uv, Quv, T)]
    write_obj(tmp_path / "a.obj", V, Q, uv, Quv)
    write_ply(tmp_path / "a.ply", V, F)
    write_facewarehouse(tmp_path / "fw", T, Q, uv, Quv)
    for a, b in zip((V, F, Q, uv, Quv, T), keep):
        np.testing.assert_array_equal(a, b)
