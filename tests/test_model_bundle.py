"""Model bundle round trip and bad bundles (each error names the file)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import quad_grid
from test_model_hosvd import small_tensor

from femtools.errors import BundleError
from femtools.model.bilinear import BuildOptions, build_bilinear
from femtools.model.bundle import FORMAT_VERSION, load_bundle, save_bundle


@pytest.fixture(scope="module")
def model():
    V, Q, uv, Quv = quad_grid()
    T = small_tensor(I=5, E=4, n=len(V))
    from femtools.mesh import triangulate

    F, _ = triangulate(Q)
    return build_bilinear(T, BuildOptions(id_dims=4, exp_dims=3), faces=F, template_faces=Q, uv=uv,
                          faces_uv=Quv, tester_names=[f"Tester_{i + 1}" for i in range(5)])


@pytest.fixture
def bundle(tmp_path, model):
    return save_bundle(tmp_path / "model", model, inputs={"tensor": __file__})


def _same(a, b):
    for name in ("core", "U_id", "U_exp", "sv_id", "sv_exp", "mu_alpha", "sigma_alpha", "mu_beta",
                 "sigma_beta", "faces", "template_faces", "uv", "faces_uv"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.tester_names == b.tester_names
    assert a.build_info == b.build_info


@pytest.mark.parametrize("mmap", [False, True])
def test_round_trip(bundle, model, mmap):
    m = load_bundle(bundle, mmap=mmap, verify=True)
    _same(m, model)
    if mmap:
        assert isinstance(m.core, np.memmap) or isinstance(m.core.base, np.memmap)
    np.testing.assert_allclose(m.synthesize_training(1, 2), model.synthesize_training(1, 2))
    meta = json.loads((bundle / "bilinear.json").read_text())
    assert meta["format_version"] == FORMAT_VERSION and meta["units"] == "mm"
    assert meta["arrays"]["core"]["dtype"] == "float32" and len(meta["arrays"]["core"]["sha256"]) == 64
    opts = json.loads((bundle / "options.json").read_text())
    assert opts["options"]["id_dims"] == 4 and "tensor" in opts["inputs"]


def test_save_replaces_atomically_and_keeps_old_on_failure(tmp_path, model, monkeypatch):
    path = save_bundle(tmp_path / "model", model)
    before = (path / "bilinear.json").read_bytes()
    import femtools.model.bundle as B

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(B, "write_options", boom)
    with pytest.raises(RuntimeError):
        save_bundle(path, model)
    assert (path / "bilinear.json").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]  # no temporary left behind


def test_missing_file(bundle):
    (bundle / "U_exp.npy").unlink()
    with pytest.raises(BundleError, match="U_exp.npy: missing"):
        load_bundle(bundle)


def test_missing_metadata(bundle):
    (bundle / "bilinear.json").unlink()
    with pytest.raises(BundleError, match="bilinear.json: missing"):
        load_bundle(bundle)


def test_wrong_version(bundle):
    p = bundle / "bilinear.json"
    meta = json.loads(p.read_text())
    meta["format_version"] = 99
    p.write_text(json.dumps(meta))
    with pytest.raises(BundleError, match="bilinear.json: format version 99"):
        load_bundle(bundle)


def test_wrong_shape(bundle, model):
    np.save(bundle / "mu_beta.npy", np.zeros(model.exp_dims + 1))
    with pytest.raises(BundleError, match=r"mu_beta.npy: shape \(4,\) does not match"):
        load_bundle(bundle)


def test_wrong_dtype(bundle, model):
    np.save(bundle / "core.npy", np.asarray(model.core, dtype=np.float64))
    with pytest.raises(BundleError, match="core.npy: dtype float64"):
        load_bundle(bundle)


def test_truncated_and_checksum(bundle):
    p = bundle / "U_id.npy"
    data = p.read_bytes()
    p.write_bytes(data[:-16])
    with pytest.raises(BundleError, match="U_id.npy: corrupt"):
        load_bundle(bundle)
    flipped = bytearray(data)
    flipped[-1] ^= 1
    p.write_bytes(bytes(flipped))
    load_bundle(bundle)  # shape and dtype still fine without verification
    with pytest.raises(BundleError, match="U_id.npy: sha256"):
        load_bundle(bundle, verify=True)


def test_not_a_bundle(tmp_path):
    with pytest.raises(BundleError, match="does not exist"):
        load_bundle(tmp_path / "nope")
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "bilinear.json").write_text("{not json")
    with pytest.raises(BundleError, match="cannot be parsed"):
        load_bundle(tmp_path / "x")
