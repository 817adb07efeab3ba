import numpy as np
import pytest

from femtools.errors import InputError, MeshValidationError
from femtools.mesh import Mesh, PolyMesh, validate_mesh

V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
F = np.array([[0, 1, 2], [0, 2, 3]])


def test_valid_mesh_converts_and_does_not_mutate():
    Vi, Fi = V.astype(np.float32), F.astype(np.int32)
    Vc, Fc = Vi.copy(), Fi.copy()
    Vo, Fo = validate_mesh(Vi, Fi, name="quad")
    assert Vo.dtype == np.float64 and Fo.dtype == np.int64
    np.testing.assert_array_equal(Vi, Vc)
    np.testing.assert_array_equal(Fi, Fc)


@pytest.mark.parametrize("bad, needle", [(-1, "negative"), (4, ">= n_vertices (4)"), (99, ">= n_vertices")])
def test_index_range_both_sides(bad, needle):
    Fb = F.copy()
    Fb[1, 2] = bad
    with pytest.raises(MeshValidationError) as exc:
        validate_mesh(V, Fb, name="head.obj")
    msg = str(exc.value)
    assert "head.obj" in msg and needle in msg and "face 1" in msg and "1 faces" in msg


def test_max_index_checked_even_when_min_is_fine():
    # potpourri3d's bug: only one side checked. Here min >= 0 but max is out of range.
    with pytest.raises(MeshValidationError, match="index >= n_vertices"):
        validate_mesh(V, np.array([[0, 1, 2], [1, 2, 4]]))


def test_shape_dtype_and_nan():
    with pytest.raises(MeshValidationError, match=r"shape \(n, 3\)"):
        validate_mesh(V[:, :2], F)
    with pytest.raises(MeshValidationError, match=r"faces must have shape"):
        validate_mesh(V, F[:, :2])
    with pytest.raises(MeshValidationError, match="not convertible"):
        validate_mesh([["a", "b", "c"]], F)
    with pytest.raises(MeshValidationError, match="non-integer"):
        validate_mesh(V, F.astype(str))
    Vn = V.copy()
    Vn[2, 1] = np.nan
    with pytest.raises(MeshValidationError, match="vertex 2"):
        validate_mesh(Vn, F, name="nan.ply")


def test_degenerate_duplicate_unreferenced():
    with pytest.raises(MeshValidationError, match="degenerate.*face 1"):
        validate_mesh(V, np.array([[0, 1, 2], [0, 0, 3]]))
    validate_mesh(V, np.array([[0, 1, 2], [0, 0, 3]]), allow_degenerate=True)
    collinear = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]])
    validate_mesh(collinear, [[0, 1, 2]])
    with pytest.raises(MeshValidationError, match="area"):
        validate_mesh(collinear, [[0, 1, 2]], area_tol=1e-12)
    with pytest.raises(MeshValidationError, match=r"duplicate.*face 2.*repeats face 0"):
        validate_mesh(V, np.array([[0, 1, 2], [0, 2, 3], [2, 0, 1]]))
    validate_mesh(V, np.array([[0, 1, 2], [2, 1, 0]]), allow_duplicate=True)
    with pytest.raises(MeshValidationError, match="vertex 3"):
        validate_mesh(V, F[:1], allow_unreferenced=False)


def test_validation_errors_reach_the_cli_as_input_errors_naming_the_mesh():
    # the CLI prints an InputError as one line "path: problem" and exits 2
    with pytest.raises(InputError) as exc:
        validate_mesh(V, [[0, 1, 7]], name="head.obj")
    assert type(exc.value) is MeshValidationError and exc.value.path == "head.obj"
    assert str(exc.value).startswith("head.obj: ") and exc.value.problem in str(exc.value)


def test_mesh_is_frozen_and_read_only(grid):
    Vg, Q, uv, Quv = grid
    m = Mesh(V, F)
    assert m.n_vertices == 4 and m.n_faces == 2
    with pytest.raises(ValueError):
        m.V[0, 0] = 5
    with pytest.raises(AttributeError):
        m.V = V
    src = V.copy()
    m2 = Mesh(src, F)
    src[0, 0] = 7  # later edits of the caller's array do not reach the mesh
    assert m2.V[0, 0] == 0
    p = PolyMesh(Vg, Q, uv, Quv)
    assert p.is_uniform and p.faces.shape == (12, 4)
    mixed = PolyMesh(V, [[0, 1, 2], [0, 1, 2, 3]])
    assert not mixed.is_uniform and len(mixed.faces) == 2
    with pytest.raises(MeshValidationError, match="face 1"):
        PolyMesh(V, [[0, 1, 2], [0, 1, 2, 9]])
    with pytest.raises(MeshValidationError, match="together"):
        Mesh(V, F, uv=np.zeros((4, 2)))
