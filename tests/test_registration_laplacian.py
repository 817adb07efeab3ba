"""Step 3 of the registration: Laplacian surface editing onto a donor with known truth."""

from __future__ import annotations

import numpy as np
import pytest

from femtools.errors import InputError, OptionsError
from femtools.geometry.surface import SurfaceQuery
from femtools.registration.laplacian import LaplacianDeformer, LaplacianOptions, boundary_vertices, deform_nonrigid


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _remesh(V, F, target_mm):
    """A denser, unrelated topology of the same surface (pymeshlab isotropic remeshing)."""
    pymeshlab = pytest.importorskip("pymeshlab")
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.ascontiguousarray(V), np.ascontiguousarray(F)))
    ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PureValue(target_mm), iterations=5)
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64)


@pytest.fixture(scope="module")
def scene():
    """A synthetic face with eye and mouth holes (3K vertices), its truth, a donor and a start.

    The donor is the truth surface remeshed to ~3x the vertex count and moved rigidly; the start
    (what step 2 would hand over) is the truth with a smooth ~1 mm displacement, moved alike.
    """
    from femtools.synth.identity import identity_surface, sample_identities
    from femtools.synth.template import build_template

    rng = np.random.default_rng(7)
    tmpl = build_template(3000)
    F = tmpl.triangles()
    z = sample_identities(np.random.default_rng(3), 1)[0]
    V_true = identity_surface(tmpl.theta, tmpl.phi, z)
    Vd, Fd = _remesh(V_true, F, 3.0)
    R, t = _rotation(rng), np.array([12.0, -30.0, 5.0])
    move = lambda P: P @ R.T + t  # noqa: E731
    bump = np.sin(V_true[:, 0] / 25.0) * np.cos(V_true[:, 1] / 30.0)
    V0 = move(V_true + 1.5 * bump[:, None] * np.array([0.3, 0.2, 1.0]))
    # the same donor with its eye and mouth holes closed, like BFM (a disc without holes)
    pymeshlab = pytest.importorskip("pymeshlab")
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(Vd, Fd))
    ms.meshing_close_holes(maxholesize=200)
    m = ms.current_mesh()
    Vc, Fc = np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64)
    return {"F": F, "V_true": move(V_true), "V0": V0, "donor": SurfaceQuery(move(Vd), Fd),
            "disc": SurfaceQuery(move(Vc), Fc),
            "truth": SurfaceQuery(move(V_true), F), "n_donor": len(Vd)}


def test_known_truth_remeshed_donor(scene):
    F, V0 = scene["F"], scene["V0"]
    assert scene["n_donor"] > 2 * len(V0)  # another, denser topology
    before = scene["truth"].closest_points(V0).distance.mean()
    r = deform_nonrigid(V0, F, scene["donor"], LaplacianOptions())
    after = scene["truth"].closest_points(r.V).distance
    assert before > 0.25
    assert after.mean() <= 0.05, after.mean()
    assert r.stats["mean"] <= 0.05 and r.stats["p95"] < before
    np.testing.assert_allclose(r.per_vertex_distance_mm, scene["donor"].closest_points(r.V).distance)
    assert r.name == "laplacian" and r.iterations == len(r.energy_history) >= len(LaplacianOptions().stiffness)
    # within one stiffness the energy (closest-point ICP on a fixed matrix) does not increase
    starts = list(r.stats["level_starts"]) + [len(r.energy_history)]
    for a, b in zip(starts[:-1], starts[1:]):
        e = np.asarray(r.energy_history[a:b])
        assert np.all(np.diff(e) <= 1e-9 * e[0] + 1e-12)


def test_factorised_once_per_stiffness_and_reused(scene):
    F, V0 = scene["F"], scene["V0"]
    opts = LaplacianOptions(stiffness=(3.0, 1.0, 0.3), updates_per_stiffness=4, tol=0.0)
    deformer = LaplacianDeformer(V0, F)
    r = deform_nonrigid(V0, F, scene["donor"], opts, deformer=deformer)
    assert r.iterations == 12  # tol 0: every update runs
    assert deformer.factorizations == 3 == r.stats["factorizations"]
    # a second run with the same solver reuses all three factorisations
    deform_nonrigid(V0, F, scene["donor"], opts, deformer=deformer)
    assert deformer.factorizations == 3
    deformer.solve(0.1, V0)
    assert deformer.factorizations == 4


def test_solver_reproduces_rest_shape_and_translations(scene):
    F, V0 = scene["F"], scene["V0"]
    d = LaplacianDeformer(V0, F, boundary_weight=0.0)
    np.testing.assert_allclose(d.solve(1.0, V0), V0, atol=1e-8)
    # the Laplacian is blind to translation, so translated targets are met exactly
    c = np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(d.solve(0.3, V0 + c), V0 + c, atol=1e-8)
    assert np.all(d.weights[d.boundary] == 0) and np.all(d.weights[~d.boundary] == 1)
    np.testing.assert_allclose(np.abs(d.L.diagonal()).mean(), 1.0)


@pytest.mark.parametrize("donor,boundary_weight", [("disc", 1.0), ("disc", 0.0), ("donor", 1.0)])
def test_holes_neither_tear_nor_collapse(scene, donor, boundary_weight):
    import igl

    from femtools.geometry.topology import mesh_stats

    if donor == "disc":  # the closed donor really has no eye / mouth holes left
        assert mesh_stats(scene["disc"].V, scene["disc"].F).to_dict()["n_boundary_loops"] == 1
    F, V0 = scene["F"], scene["V0"]
    r = deform_nonrigid(V0, F, scene[donor], LaplacianOptions(boundary_weight=boundary_weight))
    loops = igl.boundary_loop_all(F)
    assert len(loops) == 4  # outer rim, two eyes, mouth

    def perimeter(V, loop):
        P = V[np.asarray(loop)]
        return np.linalg.norm(P - np.roll(P, -1, axis=0), axis=1).sum()

    for loop in loops:
        p0, p1 = perimeter(V0, loop), perimeter(r.V, loop)
        assert abs(p1 - p0) <= 0.03 * p0, (len(loop), p0, p1)

    def face_normals(V):
        n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    assert np.all(np.einsum("ij,ij->i", face_normals(V0), face_normals(r.V)) > 0.5)
    assert boundary_vertices(F, len(V0)).sum() == sum(len(l) for l in loops)


def test_no_overlap_is_a_clear_error(scene):
    F, V0 = scene["F"], scene["V0"]
    far = SurfaceQuery(scene["donor"].V + np.array([0.0, 0.0, 500.0]), scene["donor"].F)
    with pytest.raises(InputError, match="do not overlap"):
        deform_nonrigid(V0, F, far, LaplacianOptions(stiffness=(1.0,)))


def test_inputs_not_mutated(scene):
    F, V0 = scene["F"].copy(), scene["V0"].copy()
    F.setflags(write=False)
    V0.setflags(write=False)
    deform_nonrigid(V0, F, scene["donor"], LaplacianOptions(stiffness=(1.0,), updates_per_stiffness=2))
    np.testing.assert_array_equal(V0, scene["V0"])
    np.testing.assert_array_equal(F, scene["F"])


@pytest.mark.parametrize("kwargs", [{"stiffness": ()}, {"stiffness": (1.0, -1.0)}, {"updates_per_stiffness": 0},
                                    {"max_distance_mm": 0.0}, {"max_normal_angle_deg": 200.0},
                                    {"boundary_weight": 2.0}, {"tol": -1.0}])
def test_bad_options(kwargs):
    with pytest.raises(OptionsError):
        LaplacianOptions(**kwargs)


def test_options_cli_compatible():
    import dataclasses
    import typing

    hints = typing.get_type_hints(LaplacianOptions)
    for f in dataclasses.fields(LaplacianOptions):
        assert f.metadata.get("help"), f.name
        assert hints[f.name] in (int, float, bool, str, tuple[float, ...], tuple[int, ...]), f.name
