"""The build-model stage: dataset on disk -> bundle + QA report, atomically."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import quad_grid

from femtools.errors import BundleError, DatasetError, InputError, OptionsError
from femtools.model.artifacts import read_model
from femtools.model.bundle import load_bundle
from femtools.model.stage import STEPS, BuildModelOptions, build_model_stage


def face_tensor(I=6, E=4, seed=0):
    """Tensor on the 20-vertex quad grid: identity and expression offsets plus an interaction (mm)."""
    V = quad_grid()[0]
    rng = np.random.default_rng(seed)
    n = len(V)
    T = (V + rng.normal(scale=4.0, size=(I, 1, n, 3)) + rng.normal(scale=2.0, size=(1, E, n, 3))
         + rng.normal(size=(I, E, 1, 1)) * rng.normal(size=(1, 1, n, 3)))
    return T.astype(np.float32)


@pytest.fixture
def dataset(tmp_path):
    from femtools.datasets.facewarehouse import write_facewarehouse

    V, Q, uv, Quv = quad_grid()
    T = face_tensor()
    write_facewarehouse(tmp_path / "fw", T, Q, uv, Quv, objs="neutral")
    return tmp_path / "fw", T


def test_stage_writes_bundle_and_report(dataset, tmp_path):
    root, T = dataset
    out = tmp_path / "model"
    seen = []
    opts = BuildModelOptions(id_dims=50, exp_dims=3, qa_id_dims=(1, 2, 4), qa_exp_dims=(1, 2))
    r = build_model_stage(root, out, opts, progress=lambda d, n, label=None: seen.append(label))
    assert (r.id_dims, r.exp_dims, r.id_dims_requested) == (6, 3, 50)
    assert r.report_html == out / "qa" / "index.html" and r.report_html.is_file()
    assert r.tensor_bytes == T.nbytes and r.peak_rss_bytes > 0 and r.seconds["total"] > 0
    assert "mode Gram matrices" in seen and "reading testers" in seen
    m = load_bundle(out, verify=True)
    assert m.n_vertices == 20 and m.template_faces.shape == (12, 4) and m.faces.shape == (24, 3)
    assert m.tester_names[0] == "Tester_1" and m.build_info["clipped"]
    # full identity rank: the error left is the expression truncation only; recompute it
    from test_model_hosvd import brute_force

    d = np.linalg.norm(brute_force(T, m.U_id, m.U_exp) - T, axis=3)
    assert r.recon_mean_mm == pytest.approx(d.mean(), rel=1e-6)
    assert r.recon_max_mm == pytest.approx(d.max(), rel=1e-6)
    qa = json.loads((out / "qa" / "recon_qa.json").read_text())
    assert qa["grid"]["id_grid"] == [1, 2, 4, 6] and qa["grid"]["exp_grid"] == [1, 2, 3, 4]
    assert qa["grid"]["vertex_set"] == "all"
    cell = [c for c in qa["grid"]["cells"] if c["id_dims"] == 6 and c["exp_dims"] == 3][0]
    assert cell["mean_mm"] == pytest.approx(r.recon_mean_mm, rel=1e-6)  # grid in float32
    full = [c for c in qa["grid"]["cells"] if c["id_dims"] == 6 and c["exp_dims"] == 4][0]
    assert full["max_mm"] < 1e-3
    assert (out / "qa" / "figures" / "error_grid.png").is_file()
    assert np.load(out / "qa" / "per_vertex_error_mm.npy").shape == (20, 2)
    opts_json = json.loads((out / "options.json").read_text())
    assert opts_json["stage"] == "build-model" and opts_json["options"]["qa_id_dims"] == [1, 2, 4]
    assert "listing_sha256" in opts_json["inputs"]["dataset"]
    # the figures the pipeline records (pipeline.json) and the CLI prints
    assert r.summary() == {"identities": 6, "expressions": 4, "vertices": 20, "id_dims": 6, "exp_dims": 3,
                           "recon_mean_mm": r.recon_mean_mm, "recon_max_mm": r.recon_max_mm}
    assert r.out_dir == out and r.bilinear_json == out / "bilinear.json"
    assert [w for w in r.warnings if "asked for 50 x 3" in w and "clipped to the data's 6 x 3" in w]
    assert set(STEPS) <= set(r.seconds) and "total" in r.seconds


def test_read_model(dataset, tmp_path):
    root, T = dataset
    out = tmp_path / "model"
    build_model_stage(root, out, BuildModelOptions(qa=False, id_dims=6, exp_dims=4))
    m = read_model(out)
    assert isinstance(m.core.base, np.memmap) and m.n_vertices == 20  # memory-mapped by default
    # full rank: the bundle reproduces a training mesh
    np.testing.assert_allclose(m.synthesize_training(2, 3), T[2, 3], atol=1e-3)
    assert not isinstance(read_model(out, mmap=False, verify=True).core.base, np.memmap)
    with pytest.raises(InputError, match="nowhere: model bundle directory does not exist"):
        read_model(tmp_path / "nowhere")
    with pytest.raises(InputError, match=r"fw: not a model bundle \(no bilinear.json\)"):
        read_model(root)
    (out / "core.npy").write_bytes(b"junk")
    with pytest.raises(BundleError, match="core.npy"):
        read_model(out)


def test_sampled_grid_and_no_qa(dataset, tmp_path):
    root, _ = dataset
    build_model_stage(root, tmp_path / "m1", BuildModelOptions(qa_vertices=7, qa_seed=1))
    qa = json.loads((tmp_path / "m1" / "qa" / "recon_qa.json").read_text())
    assert qa["grid"]["n_vertices_used"] == 7 and "seed 1" in qa["grid"]["vertex_set"]
    r2 = build_model_stage(root, tmp_path / "m2", BuildModelOptions(qa=False, n_identities=3, n_expressions=2))
    assert r2.report_html is None and r2.recon_mean_mm is None and not (tmp_path / "m2" / "qa").exists()
    assert r2.summary()["recon_mean_mm"] is None and set(r2.paths) == {"meta", "options"}
    assert (r2.id_dims, r2.exp_dims) == (3, 2) and load_bundle(tmp_path / "m2").core.shape == (3, 2, 60)


def test_bad_input_leaves_no_partial_output_and_old_bundle_intact(dataset, tmp_path):
    root, _ = dataset
    out = tmp_path / "model"
    build_model_stage(root, out, BuildModelOptions(qa=False))
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    # corrupt one tester's shape.bs: truncated
    bs = root / "Tester_3" / "Blendshape" / "shape.bs"
    bs.write_bytes(bs.read_bytes()[:100])
    with pytest.raises(DatasetError, match="shape.bs"):
        build_model_stage(root, out, BuildModelOptions())
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    with pytest.raises(DatasetError):
        build_model_stage(root, tmp_path / "fresh", BuildModelOptions())
    assert not (tmp_path / "fresh").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fw", "model"]


def test_failure_after_reading_leaves_nothing(dataset, tmp_path, monkeypatch):
    root, _ = dataset
    import femtools.model.qa_report as R

    def boom(*a, **k):
        raise RuntimeError("figure failed")

    monkeypatch.setattr(R, "build_model_report", boom)
    with pytest.raises(RuntimeError):
        build_model_stage(root, tmp_path / "model", BuildModelOptions())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fw"]


def test_refuses_to_replace_unrelated_directory(dataset, tmp_path):
    root, _ = dataset
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="not a model bundle"):
        build_model_stage(root, other, BuildModelOptions())
    assert (other / "keep.txt").read_text() == "mine"


def test_options_validate_and_have_help():
    import dataclasses

    for f in dataclasses.fields(BuildModelOptions):
        assert f.metadata.get("help"), f.name
    with pytest.raises(OptionsError, match="id_dims"):
        BuildModelOptions(id_dims=0)
    with pytest.raises(OptionsError, match="qa_exp_dims"):
        BuildModelOptions(qa_exp_dims=(0, 5))
    with pytest.raises(TypeError):
        BuildModelOptions(50)  # keyword-only
