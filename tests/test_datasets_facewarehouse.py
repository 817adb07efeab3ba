import shutil

import numpy as np
import pytest

from femtools.datasets.facewarehouse import infer_unit, read_facewarehouse, write_facewarehouse
from femtools.datasets.shape_bs import read_shape_bs, read_shape_bs_header, write_shape_bs
from femtools.errors import DatasetError, MeshFormatError
from femtools.mesh import read_obj, write_obj


@pytest.fixture
def fw_root(tmp_path, grid, fw_tensor):
    _, Q, uv, Quv = grid
    return write_facewarehouse(tmp_path / "FW", fw_tensor, Q, uv, Quv, objs="all")


def test_shape_bs_round_trip(tmp_path, fw_tensor):
    p = write_shape_bs(tmp_path / "shape.bs", fw_tensor[0].astype(np.float64), n_faces=12)
    assert read_shape_bs_header(p) == (4, 20, 12)
    np.testing.assert_array_equal(read_shape_bs(p), fw_tensor[0])
    assert p.stat().st_size == 12 + 4 * 20 * 3 * 4


def test_shape_bs_truncated_and_padded(tmp_path, fw_tensor):
    p = write_shape_bs(tmp_path / "shape.bs", fw_tensor[0], n_faces=12)
    data = p.read_bytes()
    (tmp_path / "cut.bs").write_bytes(data[:-4])
    with pytest.raises(DatasetError, match=r"cut\.bs.*truncated"):
        read_shape_bs(tmp_path / "cut.bs")
    (tmp_path / "pad.bs").write_bytes(data + b"\0" * 4)
    with pytest.raises(DatasetError, match=r"pad\.bs.*trailing"):
        read_shape_bs(tmp_path / "pad.bs")
    (tmp_path / "head.bs").write_bytes(data[:8])
    with pytest.raises(DatasetError, match=r"head\.bs.*header"):
        read_shape_bs(tmp_path / "head.bs")


@pytest.mark.parametrize("source", ["auto", "bs", "obj"])
def test_round_trip(fw_root, grid, fw_tensor, source):
    calls = []
    d = read_facewarehouse(fw_root, source=source, progress=lambda a, b: calls.append((a, b)))
    assert d.tensor.dtype == np.float32 and d.tensor.shape == fw_tensor.shape
    np.testing.assert_allclose(d.tensor, fw_tensor, rtol=1e-6, atol=1e-4)
    assert not d.tensor.flags.writeable
    assert d.tester_names == ("Tester_1", "Tester_2", "Tester_3")
    assert d.source["unit"] == "mm" and d.source["unit_inferred"]
    assert set(d.source["source"].values()) == {"obj" if source == "obj" else "bs"}
    np.testing.assert_array_equal(d.template.faces, grid[1])
    np.testing.assert_array_equal(d.template.faces_uv, grid[3])
    np.testing.assert_allclose(d.template.V, d.tensor[0, 0])
    assert calls == [(1, 3), (2, 3), (3, 3)]


def test_numeric_tester_order_and_selection(tmp_path, grid, fw_tensor):
    _, Q, uv, Quv = grid
    root = write_facewarehouse(tmp_path / "FW", fw_tensor, Q, uv, Quv, tester_names=["Tester_10", "Tester_2", "Tester_1"])
    d = read_facewarehouse(root)
    assert d.tester_names == ("Tester_1", "Tester_2", "Tester_10")
    np.testing.assert_allclose(d.tensor[2], fw_tensor[0], atol=1e-4)  # Tester_10 was written first
    d2 = read_facewarehouse(root, testers=[10, "Tester_1"], n_expressions=2)
    assert d2.tester_names == ("Tester_10", "Tester_1") and d2.tensor.shape[:2] == (2, 2)
    assert read_facewarehouse(root, testers=2).tester_names == ("Tester_1", "Tester_2")
    with pytest.raises(DatasetError, match="Tester_7"):
        read_facewarehouse(root, testers=["Tester_7"])


def test_units_inferred_and_explicit(tmp_path, grid, fw_tensor):
    _, Q, uv, Quv = grid
    root = write_facewarehouse(tmp_path / "FWm", fw_tensor / 1000.0, Q, uv, Quv)  # metres on disk
    d = read_facewarehouse(root)
    assert d.source["unit"] == "m" and d.source["unit_factor"] == 1000.0
    np.testing.assert_allclose(d.tensor, fw_tensor, rtol=1e-5, atol=1e-3)
    d_cm = read_facewarehouse(root, units="cm")
    np.testing.assert_allclose(d_cm.tensor, fw_tensor / 100.0, rtol=1e-5, atol=1e-5)
    with pytest.raises(DatasetError, match="cannot infer"):
        infer_unit(np.array([[0, 0, 0], [3e5, 0, 0]]), name="x.obj")
    with pytest.raises(DatasetError, match="unknown units"):
        read_facewarehouse(root, units="furlong")


def test_missing_root_and_testers(tmp_path, fw_root):
    with pytest.raises(DatasetError, match="not found"):
        read_facewarehouse(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no Tester_"):
        read_facewarehouse(tmp_path / "empty")
    shutil.rmtree(fw_root / "Tester_2" / "Blendshape")
    with pytest.raises(DatasetError, match=r"Tester_2.*Blendshape"):
        read_facewarehouse(fw_root)


def test_missing_shape_files(fw_root):
    (fw_root / "Tester_3" / "Blendshape" / "shape_2.obj").unlink()
    with pytest.raises(DatasetError, match=r"shape_2\.obj"):
        read_facewarehouse(fw_root, source="obj")
    (fw_root / "Tester_3" / "Blendshape" / "shape.bs").unlink()
    with pytest.raises(DatasetError, match=r"Tester_3.*shape\.bs"):
        read_facewarehouse(fw_root, source="bs")
    with pytest.raises(DatasetError, match=r"Tester_3.*2 expressions .*but 4"):
        read_facewarehouse(fw_root)  # auto falls back to OBJs, which now stop at shape_1
    (fw_root / "Tester_1" / "Blendshape" / "shape_0.obj").unlink()
    with pytest.raises(DatasetError, match=r"Tester_1.*shape_0\.obj"):
        read_facewarehouse(fw_root, testers=[1])


def test_vertex_count_mismatch_and_header_disagreement(fw_root, fw_tensor, grid):
    _, Q, _, _ = grid
    bad = fw_root / "Tester_2" / "Blendshape" / "shape_1.obj"
    write_obj(bad, fw_tensor[1, 1, :16], Q[:6])
    with pytest.raises(DatasetError, match=r"Tester_2.*shape_1\.obj.*16 vertices"):
        read_facewarehouse(fw_root, source="obj")
    write_shape_bs(fw_root / "Tester_2" / "Blendshape" / "shape.bs", fw_tensor[1, :, :16], n_faces=12)
    with pytest.raises(DatasetError, match=r"Tester_2.*shape\.bs.*nVerts=16"):
        read_facewarehouse(fw_root)
    write_shape_bs(fw_root / "Tester_2" / "Blendshape" / "shape.bs", fw_tensor[1], n_faces=99)
    with pytest.raises(DatasetError, match=r"nFaces=99"):
        read_facewarehouse(fw_root)


def test_nan_and_truncated_in_dataset(fw_root, fw_tensor):
    T = fw_tensor[2].copy()
    T[1, 5, 0] = np.nan
    p = fw_root / "Tester_3" / "Blendshape" / "shape.bs"
    p.write_bytes(np.array([3, 20, 12], "<i4").tobytes() + T.astype("<f4").tobytes())
    with pytest.raises(DatasetError, match=r"Tester_3.*NaN.*shape 1, vertex 5"):
        read_facewarehouse(fw_root)
    p.write_bytes(p.read_bytes()[:100])
    with pytest.raises(DatasetError, match=r"Tester_3.*truncated"):
        read_facewarehouse(fw_root)
    obj = fw_root / "Tester_1" / "Blendshape" / "shape_3.obj"
    obj.write_text(obj.read_text().replace("v ", "v nan ", 1))
    with pytest.raises(MeshFormatError, match=r"shape_3\.obj: line"):
        read_facewarehouse(fw_root, source="obj", testers=[1])


def test_too_few_expressions(fw_root):
    with pytest.raises(DatasetError, match="4 expressions but 9"):
        read_facewarehouse(fw_root, n_expressions=9)


def test_writer_objs_modes_and_atomic(tmp_path, grid, fw_tensor):
    _, Q, uv, Quv = grid
    root = write_facewarehouse(tmp_path / "FW", fw_tensor, Q, uv, Quv, objs="neutral")
    assert sorted(p.name for p in (root / "Tester_1" / "Blendshape").iterdir()) == ["shape.bs", "shape_0.obj"]
    assert read_obj(root / "Tester_2" / "Blendshape" / "shape_0.obj").faces_uv is not None
    before = sorted(str(p) for p in root.rglob("*"))
    with pytest.raises(Exception):
        write_facewarehouse(root, fw_tensor, Q + 100)  # bad faces: fails before the swap
    assert sorted(str(p) for p in root.rglob("*")) == before
    root2 = write_facewarehouse(tmp_path / "FW2", fw_tensor, Q, objs="none")
    assert not list(root2.rglob("*.obj"))
    with pytest.raises(DatasetError, match="tensor must be"):
        write_facewarehouse(tmp_path / "FW3", fw_tensor[0], Q)
    with pytest.raises(DatasetError, match="tester_names"):
        write_facewarehouse(tmp_path / "FW3", fw_tensor, Q, tester_names=["a", "b", "c"])


@pytest.mark.parametrize("inward", [False, True], ids=["CCW", "CW"])
def test_inward_polygons_are_reversed_with_their_uv_and_a_warning(tmp_path, recwarn, grid, fw_tensor, inward):
    """Issue 17 item 17: the FaceWarehouse reader checks the template's winding like the BFM readers."""
    from femtools.geometry.orientation import OrientationWarning, reverse_faces

    V, Q, uv, Quv = grid  # a flat grid facing +z, CCW
    faces, faces_uv = (reverse_faces(Q), reverse_faces(Quv)) if inward else (Q, Quv)
    root = write_facewarehouse(tmp_path / "FW", fw_tensor, faces, uv, faces_uv)
    d = read_facewarehouse(root)
    np.testing.assert_array_equal(d.template.faces, Q)
    np.testing.assert_array_equal(d.template.faces_uv, Quv)  # each corner keeps its uv
    assert d.source["orientation"]["flipped"] is inward
    tri = d.template.triangulated()
    a, b, c = (tri.V[tri.F[:, k]] for k in range(3))
    assert (np.cross(b - a, c - a)[:, 2] > 0).all()  # the model's triangles face +z
    got = [str(w.message) for w in recwarn if issubclass(w.category, OrientationWarning)]
    obj = root / "Tester_1" / "Blendshape" / "shape_0.obj"
    assert got == ([f"{obj}: the polygons face inward (mean normal . +z -1.00): reversed to face outward "
                    "(counter-clockwise seen from outside, femtools' convention)"] if inward else [])


def test_build_model_reports_a_reversed_template_among_its_warnings(tmp_path, recwarn, grid, fw_tensor):
    from femtools.geometry.orientation import OrientationWarning, reverse_faces
    from femtools.model.stage import BuildModelOptions, build_model_stage

    V, Q, uv, Quv = grid
    root = write_facewarehouse(tmp_path / "FW", fw_tensor, reverse_faces(Q), uv, reverse_faces(Quv))
    r = build_model_stage(root, tmp_path / "model", BuildModelOptions(qa=False))
    obj = root / "Tester_1" / "Blendshape" / "shape_0.obj"
    assert [w for w in r.warnings if w.startswith(f"{obj}: the polygons face inward")], r.warnings
    assert not [w for w in recwarn if issubclass(w.category, OrientationWarning)]  # told once, as the stage's
