"""The ``femtools qa`` stage on a mesh file, a FaceWarehouse layout and a BFM donor."""

import dataclasses
import json
import typing

import numpy as np
import pytest

from femtools.errors import FemtoolsError, InputError, OptionsError
from femtools.qa.stage import QAOptions, qa_stage
from femtools.reporting.render import rendering_available

OK, WHY = rendering_available()
NO_RENDER = QAOptions(render=False)


def holey_grid(n=6, scale=10.0):
    """An n x n quad grid (scale mm per quad) with the centre quad missing: two loops."""
    xs = np.arange(n + 1, dtype=np.float64) * scale
    X, Y = np.meshgrid(xs, xs, indexing="xy")
    V = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    Q = [[j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i]
         for j in range(n) for i in range(n) if (i, j) != (n // 2, n // 2)]
    return V, np.array(Q)


def test_mesh_file_stats_only(tmp_path):
    from femtools.mesh import write_obj

    V, Q = holey_grid()
    write_obj(tmp_path / "g.obj", V, Q)
    res = qa_stage(tmp_path / "g.obj", tmp_path / "qa", NO_RENDER)
    assert res.kind == "mesh" and res.stats.n_boundary_loops == 2 and res.warnings == ()
    qa = json.loads(res.qa_json.read_text())
    assert qa["stats"]["n_boundary_loops"] == 2 and len(qa["stats"]["boundary_loops"]) == 2
    assert qa["stats"]["euler_characteristic"] == 0 and qa["figures"] == []
    page = res.report_path.read_text()
    assert "No problems found." in page and "Boundary loops" in page
    opts = json.loads((tmp_path / "qa/options.json").read_text())
    assert opts["stage"] == "qa" and opts["options"]["render"] is False
    assert "sha256" in opts["inputs"]["input"]
    # 7 x 7 grid points, 35 quads = 70 triangles, one component with an outer and an inner loop
    assert res.summary() == {"kind": "mesh", "vertices": 49, "faces": 70, "components": 1, "boundary_loops": 2,
                             "nonmanifold_edges": 0, "degenerate_faces": 0, "figures": [], "warnings": []}


def test_read_qa_round_trip_and_bad_folders(tmp_path):
    from femtools.mesh import write_obj
    from femtools.qa.artifacts import read_qa

    write_obj(tmp_path / "g.obj", *holey_grid())
    res = qa_stage(tmp_path / "g.obj", tmp_path / "qa", NO_RENDER)
    out = read_qa(tmp_path / "qa")
    assert out.kind == "mesh" and out.warnings == () and out.stats["n_boundary_loops"] == 2
    assert out.path("report") == res.report_path and out.meta["input"] == str(tmp_path / "g.obj")
    with pytest.raises(InputError, match="does not exist"):
        read_qa(tmp_path / "nowhere")
    (tmp_path / "other").mkdir()
    with pytest.raises(InputError, match=r"other: not a qa output \(no qa.json\)"):
        read_qa(tmp_path / "other")
    (tmp_path / "qa" / "qa.json").write_text('{"stage": "uv"}')
    with pytest.raises(InputError, match="qa.json: not the record"):
        read_qa(tmp_path / "qa")


def test_units_scale_mesh(tmp_path):
    from femtools.mesh import write_ply

    V, Q = holey_grid(4, scale=1.0)
    F = np.concatenate([Q[:, [0, 1, 2]], Q[:, [0, 2, 3]]])
    write_ply(tmp_path / "g.ply", V, F)
    res = qa_stage(tmp_path / "g.ply", tmp_path / "qa", QAOptions(render=False, units="cm"))
    assert res.stats.extent_mm[0] == pytest.approx(40.0)
    assert res.details["unit_factor"] == 10.0


def test_broken_mesh_warnings(tmp_path):
    from femtools.mesh import write_ply

    V = np.array([[0.0, 0, 0], [10, 0, 0], [5, 10, 0], [5, -10, 0], [5, 0, 10], [99, 99, 99]])
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [0, 1, 2]])
    write_ply(tmp_path / "bad.ply", V, F)
    res = qa_stage(tmp_path / "bad.ply", tmp_path / "qa", NO_RENDER)
    text = " | ".join(res.warnings)
    for what in ("non-manifold edges", "duplicate faces", "unreferenced vertices"):
        assert what in text
    assert "Problems found" in res.report_path.read_text()


@pytest.mark.skipif(not OK, reason=f"off-screen rendering unavailable: {WHY}")
def test_mesh_with_figure(tmp_path):
    from PIL import Image

    from femtools.mesh import write_obj

    V, Q = holey_grid()
    write_obj(tmp_path / "g.obj", V, Q)
    res = qa_stage(tmp_path / "g.obj", tmp_path / "qa", QAOptions(views="front", image_size=(200, 160)))
    assert res.figures == ("mesh",)
    img = Image.open(tmp_path / "qa/figures/mesh.png")
    assert img.size[0] >= 200 and img.size[1] >= 160
    assert 'src="figures/mesh.png"' in res.report_path.read_text()


def write_fw(root, n_testers=3, n_shapes=4):
    from femtools.datasets.facewarehouse import write_facewarehouse

    V, Q = holey_grid(6, scale=30.0)  # 180 mm across: head-sized, so units infer as mm
    rng = np.random.default_rng(0)
    T = V[None, None] + rng.normal(0, 0.5, (n_testers, n_shapes) + V.shape)
    write_facewarehouse(root, T.astype(np.float32), Q)
    return V, Q


def test_facewarehouse_dataset(tmp_path):
    write_fw(tmp_path / "FW")
    res = qa_stage(tmp_path / "FW", tmp_path / "qa", NO_RENDER)
    assert res.kind == "facewarehouse" and res.warnings == ()
    d = res.details
    assert d["n_testers"] == 3 and d["testers_ok"] == 3 and d["shapes_per_tester"] == [4]
    assert d["unit"] == "mm" and res.stats.n_boundary_loops == 2
    assert "Tester_3" in res.report_path.read_text()


def test_facewarehouse_inconsistent_tester(tmp_path):
    from femtools.datasets.shape_bs import write_shape_bs

    V, Q = write_fw(tmp_path / "FW")
    # Tester_2 with a different vertex count, Tester_3 truncated.
    write_shape_bs(tmp_path / "FW/Tester_2/Blendshape/shape.bs", np.zeros((4, len(V) - 1, 3)), len(Q))
    bs3 = tmp_path / "FW/Tester_3/Blendshape/shape.bs"
    bs3.write_bytes(bs3.read_bytes()[:-40])
    res = qa_stage(tmp_path / "FW", tmp_path / "qa", NO_RENDER)
    ok = {r["tester"]: r["ok"] for r in res.details["testers"]}
    assert ok == {"Tester_1": True, "Tester_2": False, "Tester_3": False}
    text = " | ".join(res.warnings)
    assert f"Tester_2 has {len(V) - 1} vertices" in text and "truncated" in text


def test_bfm_donor(tmp_path):
    from femtools.datasets.bfm import DonorModel
    from femtools.datasets.bfm2009 import write_bfm2009

    V, Q = holey_grid(5, scale=20.0)
    F = np.concatenate([Q[:, [0, 1, 2]], Q[:, [0, 2, 3]]])
    n = len(V)
    basis = np.linalg.qr(np.random.default_rng(1).normal(size=(3 * n, 3)))[0]
    donor = DonorModel(
        shape_mean=V, shape_basis=basis, shape_std=np.array([3.0, 2.0, 1.0]),
        tex_mean=np.full((n, 3), 0.6), tex_basis=basis[:, :2], tex_std=np.array([0.1, 0.05]),
        F=F, segments=(np.arange(n) % 4).astype(np.int8), segment_names=("eyes", "nose", "mouth", "rest"),
    )
    write_bfm2009(tmp_path / "model.mat", donor)
    opts = QAOptions(render=OK, views="front", image_size=(128, 128))
    res = qa_stage(tmp_path / "model.mat", tmp_path / "qa", opts)
    assert res.kind == "bfm" and res.details["n_shape_components"] == 3
    assert res.details["n_texture_components"] == 2
    assert res.details["shape_std_first_mm"] == pytest.approx(3.0, rel=1e-5)
    assert sum(res.details["segment_vertex_counts"].values()) == n
    assert res.stats.n_vertices == n and res.stats.extent_mm[0] == pytest.approx(100.0, rel=1e-5)
    if OK:
        assert res.figures == ("mesh", "albedo")


def test_bad_inputs_and_out_dir(tmp_path):
    with pytest.raises(InputError, match="not found"):
        qa_stage(tmp_path / "missing.obj", tmp_path / "qa", NO_RENDER)
    (tmp_path / "x.stl").write_text("solid")
    with pytest.raises(InputError, match="suffix"):
        qa_stage(tmp_path / "x.stl", tmp_path / "qa", NO_RENDER)
    data = tmp_path / "data"
    data.mkdir()
    (data / "keep.txt").write_text("keep")
    from femtools.mesh import write_obj

    write_obj(tmp_path / "g.obj", *holey_grid(2))
    with pytest.raises(InputError, match=r"not a qa report \(no qa.json\)"):
        qa_stage(tmp_path / "g.obj", data, NO_RENDER)
    assert (data / "keep.txt").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "g.obj", "x.stl"]  # nothing left behind


def test_failure_keeps_earlier_report(tmp_path, monkeypatch):
    from femtools.mesh import write_obj

    write_obj(tmp_path / "g.obj", *holey_grid(2))
    qa_stage(tmp_path / "g.obj", tmp_path / "qa", NO_RENDER)
    before = (tmp_path / "qa/qa.json").read_bytes()

    def boom(*a, **k):
        raise FemtoolsError("options writer failed")

    import femtools.provenance

    monkeypatch.setattr(femtools.provenance, "write_options", boom)  # the last file the stage writes
    with pytest.raises(FemtoolsError):
        qa_stage(tmp_path / "g.obj", tmp_path / "qa", NO_RENDER)
    assert (tmp_path / "qa/qa.json").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.obj", "qa"]


def test_options_contract():
    hints = typing.get_type_hints(QAOptions)
    allowed = (int, float, bool, str)
    for f in dataclasses.fields(QAOptions):
        assert f.metadata.get("help"), f.name
        tp = hints[f.name]
        assert tp in allowed or typing.get_origin(tp) in (typing.Literal, tuple), f.name
    with pytest.raises(TypeError):
        QAOptions("auto")  # keyword-only
    with pytest.raises(dataclasses.FrozenInstanceError):
        NO_RENDER.render = True
    with pytest.raises(OptionsError, match="image_size"):
        QAOptions(image_size=(10,))
    with pytest.raises(OptionsError, match="zero_area"):
        QAOptions(zero_area_mm2=-1.0)
    cli_options = pytest.importorskip("femtools_cli.options")
    cli_options.dataclass_options(QAOptions)(lambda **kw: None)  # every field maps to a CLI option


def test_example_runs(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "mesh_qa.py"
    spec = importlib.util.spec_from_file_location("mesh_qa_example", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    V, Q = mod.face_mask(24)
    from femtools.mesh import write_obj

    write_obj(tmp_path / "mask.obj", V, Q)
    assert mod.main([str(tmp_path / "mask.obj"), str(tmp_path / "qa"), "--no-render"]) == 0
    out = capsys.readouterr().out
    assert "4 boundary loops" in out and "warning" not in out
