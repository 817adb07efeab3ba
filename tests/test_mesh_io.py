import numpy as np
import pytest
from conftest import ICT_NPZ, quad_grid

from femtools.conventions import face_normals
from femtools.errors import MeshFormatError, MeshValidationError
from femtools.mesh import (
    read_mesh,
    read_obj,
    read_obj_vertices,
    read_ply,
    triangulate,
    write_mesh,
    write_obj,
    write_ply,
)


def test_obj_round_trip_quads_with_uv(tmp_path, grid):
    V, Q, uv, Quv = grid
    p = write_obj(tmp_path / "g.obj", V, Q, uv, Quv)
    m = read_obj(p)
    np.testing.assert_allclose(m.V, V, rtol=1e-8, atol=1e-9)  # 9 significant digits
    np.testing.assert_array_equal(m.faces, Q)
    np.testing.assert_array_equal(m.faces_uv, Quv)
    np.testing.assert_allclose(m.uv, uv, atol=1e-9)
    np.testing.assert_allclose(read_obj_vertices(p), m.V)


def test_obj_mixed_polygons_round_trip(tmp_path):
    V = np.random.default_rng(0).normal(size=(6, 3))
    faces = [[0, 1, 2], [0, 2, 3, 4], [1, 2, 3, 4, 5]]
    m = read_obj(write_obj(tmp_path / "m.obj", V, faces))
    assert [f.tolist() for f in m.faces] == faces and m.uv is None


OBJ_ALL_FORMS = """# comment
mtllib x.mtl
o head
g part
v 0 0 0
v 1 0 0 1.0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
usemtl skin
s 1
f 1/1/1 2/2/1 3/3/1 4/4/1
f -4/-4/1 -2/-2/1 -1/-1/1
"""


def test_obj_all_corner_forms_and_relative_indices(tmp_path):
    (tmp_path / "a.obj").write_text(OBJ_ALL_FORMS)
    m = read_obj(tmp_path / "a.obj")
    assert not m.is_uniform
    assert m.faces[0].tolist() == [0, 1, 2, 3] and m.faces[1].tolist() == [0, 2, 3]
    assert m.faces_uv[1].tolist() == [0, 2, 3]
    (tmp_path / "b.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n")
    b = read_obj(tmp_path / "b.obj")
    assert b.faces.tolist() == [[0, 1, 2]] and b.uv is None


@pytest.mark.parametrize(
    "text, needle",
    [
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "line 4"),  # truncated: vertex 4 missing
        ("v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n", "line 2: 'v' has a NaN"),
        ("v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n", "line 2"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", "line 4"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "at least 3"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "index 0"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nbogus 1\nf 1 2 3\n", "line 4: unknown"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3\n", "mix"),
        ("# nothing\n", "no vertices"),
    ],
)
def test_obj_errors_name_file_and_line(tmp_path, text, needle):
    p = tmp_path / "broken_file.obj"
    p.write_text(text)
    with pytest.raises(MeshFormatError) as exc:
        read_obj(p)
    assert "broken_file.obj" in str(exc.value) and needle in str(exc.value)


def test_obj_missing_file(tmp_path):
    with pytest.raises(MeshFormatError, match="not found"):
        read_obj(tmp_path / "nope.obj")


def test_obj_keeps_vertex_order_with_duplicates_and_unused(tmp_path):
    V = np.array([[0, 0, 0], [0, 0, 0], [5, 5, 5], [1, 0, 0], [0, 1, 0.0]])  # dup + unused
    m = read_obj(write_obj(tmp_path / "o.obj", V, [[0, 3, 4]]))
    np.testing.assert_array_equal(m.V, V)


def _fast_path_only(monkeypatch):
    """Make the line parser fail the test: the file must be read by the numpy fast path."""
    import femtools.mesh.obj as obj

    def line_parser(lines, path, vertices_only=False):
        raise AssertionError(f"{path}: fell back to the line parser")

    monkeypatch.setattr(obj, "_slow_parse", line_parser)


def test_obj_facewarehouse_size_round_trips_exactly_on_the_fast_path(tmp_path, monkeypatch):
    """The read's speed is benchmarks/bench_io_queries.py's; here: what the fast path returns."""
    from femtools.mesh.obj import _read_lines, _slow_parse

    V, Q, uv, Quv = quad_grid(110, 104)  # 11,655 vertices, 11,440 quads, like FaceWarehouse
    V = V + 0.123456
    p9 = write_obj(tmp_path / "big9.obj", V, Q, uv, Quv)  # the default 9 digits, as femtools writes
    # the fast path and the line parser give the same bits (both convert correctly rounded)
    slow = _slow_parse(_read_lines(p9), p9)
    p17 = write_obj(tmp_path / "big17.obj", V, Q, uv, Quv, precision=17)  # 17 digits: float64 exactly
    _fast_path_only(monkeypatch)
    m9 = read_obj(p9)
    for got, want in zip((m9.V, m9.faces, m9.uv, m9.faces_uv), slow):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(m9.V, V, rtol=6e-9, atol=0)  # half a unit in the 9th digit
    m = read_obj(p17)
    assert m.n_vertices == 11655 and m.faces.shape == (11440, 4)
    np.testing.assert_array_equal(m.V, V)
    np.testing.assert_array_equal(m.faces, Q)
    np.testing.assert_array_equal(m.uv, uv)
    np.testing.assert_array_equal(m.faces_uv, Quv)
    np.testing.assert_array_equal(read_obj_vertices(p17), V)


def test_triangulate_keeps_vertices_and_winding(grid):
    V, Q, _, _ = grid
    F, src = triangulate(Q)
    assert F.shape == (2 * len(Q), 3) and src.tolist() == np.repeat(np.arange(len(Q)), 2).tolist()
    np.testing.assert_array_equal(F[0], [Q[0, 0], Q[0, 1], Q[0, 2]])
    np.testing.assert_array_equal(F[1], [Q[0, 0], Q[0, 2], Q[0, 3]])
    assert (face_normals(V, F)[:, 2] > 0).all()  # CCW quads -> CCW triangles
    assert set(F.ravel()) == set(Q.ravel())


def test_triangulate_shorter_diagonal_and_ngon():
    # Quad sheared so that b-d is much shorter than a-c.
    V = np.array([[0, 0, 0], [3, 0, 0], [4, 1, 0], [1, 1, 0.0]])
    F_fixed, _ = triangulate([[0, 1, 2, 3]])
    F_short, _ = triangulate([[0, 1, 2, 3]], V)
    assert F_fixed.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert F_short.tolist() == [[0, 1, 3], [1, 2, 3]]
    assert (face_normals(V, F_short)[:, 2] > 0).all()
    F, src = triangulate([[0, 1, 2], [0, 1, 2, 3, 4]])
    assert F.tolist() == [[0, 1, 2], [0, 1, 2], [0, 2, 3], [0, 3, 4]] and src.tolist() == [0, 1, 1, 1]


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip_exact(tmp_path, grid, binary):
    V, Q, _, _ = grid
    F, _ = triangulate(Q, V)
    Vr = V + np.random.default_rng(3).normal(size=V.shape) * 1e-3
    m = read_ply(write_ply(tmp_path / "m.ply", Vr, F, binary=binary))
    np.testing.assert_array_equal(m.V, Vr)
    np.testing.assert_array_equal(m.F, F)


def test_ply_quads_triangulated_and_float32(tmp_path, grid):
    V, Q, _, _ = grid
    hdr = (
        "ply\nformat binary_little_endian 1.0\nelement vertex %d\nproperty float x\nproperty float y\n"
        "property float z\nproperty uchar red\nelement face %d\nproperty list uchar int vertex_indices\nend_header\n"
        % (len(V), len(Q))
    ).encode()
    vd = np.zeros(len(V), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1")])
    vd["x"], vd["y"], vd["z"] = V.T
    fd = np.zeros(len(Q), dtype=[("n", "u1"), ("i", "<i4", (4,))])
    fd["n"], fd["i"] = 4, Q
    (tmp_path / "q.ply").write_bytes(hdr + vd.tobytes() + fd.tobytes())
    m = read_ply(tmp_path / "q.ply")
    np.testing.assert_allclose(m.V, V.astype(np.float32))
    assert m.n_faces == 2 * len(Q)


def test_ply_errors(tmp_path, grid):
    V, Q, _, _ = grid
    F, _ = triangulate(Q)
    p = write_ply(tmp_path / "t.ply", V, F)
    data = p.read_bytes()
    (tmp_path / "trunc.ply").write_bytes(data[:-7])
    with pytest.raises(MeshFormatError, match="trunc.ply.*truncated"):
        read_ply(tmp_path / "trunc.ply")
    (tmp_path / "junk.ply").write_bytes(b"solid stl\n")
    with pytest.raises(MeshFormatError, match="junk.ply"):
        read_ply(tmp_path / "junk.ply")
    bad = np.array(F)
    bad[0, 0] = len(V) + 3
    q = tmp_path / "range.ply"
    faces = np.zeros(len(bad), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"], faces["i"] = 3, bad
    header = data[: data.index(b"end_header\n") + len(b"end_header\n")]
    q.write_bytes(header + V.astype("<f8").tobytes() + faces.tobytes())
    with pytest.raises(MeshValidationError, match="range.ply"):
        read_ply(q)


def test_read_mesh_dispatch(tmp_path, grid):
    V, Q, uv, Quv = grid
    m = read_mesh(write_obj(tmp_path / "g.obj", V, Q, uv, Quv))
    assert m.n_faces == 2 * len(Q) and m.F_uv.shape == m.F.shape
    # uv corners follow the same split as the vertex corners
    np.testing.assert_array_equal(m.F, m.F_uv)
    m2 = read_mesh(write_mesh(tmp_path / "g.ply", m))
    np.testing.assert_array_equal(m2.F, m.F)
    with pytest.raises(MeshFormatError, match="unknown mesh format"):
        read_mesh(tmp_path / "g.stl")


def test_real_ict_quads_read_equals_the_npz(tmp_path, monkeypatch):
    """ICT-FaceKit's float32 mesh written at 9 digits reads back to the npz's values on the
    fast path (its speed: benchmarks/bench_io_queries.py)."""
    if not ICT_NPZ.is_file():
        pytest.skip(f"ICT-FaceKit npz absent: {ICT_NPZ}")
    d = np.load(ICT_NPZ)
    p = write_obj(tmp_path / "ict.obj", d["neutral"], d["quads"], d["uv"], d["quads_uv"])
    _fast_path_only(monkeypatch)
    m = read_obj(p)
    assert m.n_vertices == 11248 and m.V.dtype == np.float64
    # 9 significant digits round-trip float32 exactly
    np.testing.assert_array_equal(m.V.astype(np.float32), d["neutral"])
    np.testing.assert_array_equal(m.uv.astype(np.float32), d["uv"])
    np.testing.assert_array_equal(m.faces, d["quads"])
    np.testing.assert_array_equal(m.faces_uv, d["quads_uv"])


def test_obj_writer_shares_topology_and_checks_counts(tmp_path, grid):
    from femtools.errors import MeshValidationError
    from femtools.mesh.obj import ObjWriter

    V, Q, uv, Quv = grid
    w = ObjWriter(Q, uv, Quv, n_vertices=len(V))
    for k in range(2):
        w.write(tmp_path / f"s{k}.obj", V + k)
        write_obj(tmp_path / f"ref{k}.obj", V + k, Q, uv, Quv)
        assert (tmp_path / f"s{k}.obj").read_bytes() == (tmp_path / f"ref{k}.obj").read_bytes()
    with pytest.raises(MeshValidationError, match="bad.obj.*vertices"):
        w.write(tmp_path / "bad.obj", V[:-1])
    assert not (tmp_path / "bad.obj").exists()
