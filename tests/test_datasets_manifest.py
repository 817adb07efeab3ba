import json

import numpy as np
import pytest
from conftest import ICT_NPZ

from femtools.datasets.bfm2009 import write_bfm2009
from femtools.datasets.bfm2017 import write_bfm2017
from femtools.datasets.facewarehouse import write_facewarehouse
from femtools.datasets.manifest import DATASETS, MANIFEST_DIR, check_dataset, detect_dataset, load_manifest
from femtools.errors import DatasetError


@pytest.mark.parametrize("name", DATASETS)
def test_manifests_complete(name):
    m = load_manifest(name)
    for key in ("name", "layout", "counts", "arrays", "units", "checksums", "obtain", "licence"):
        assert key in m, key
    assert m["name"] == name and m["obtain"]["url"].startswith("http")
    assert any(v is None for v in m["checksums"].values()) == ("checksums_note" in m)
    json.loads((MANIFEST_DIR / f"{name}.json").read_text())


def test_unknown_manifest():
    with pytest.raises(DatasetError, match="no manifest"):
        load_manifest("lfw")


def test_check_facewarehouse_written(tmp_path, grid, fw_tensor):
    _, Q, uv, Quv = grid
    root = write_facewarehouse(tmp_path / "FaceWarehouse", fw_tensor, Q, uv, Quv)
    assert detect_dataset(tmp_path) == ("facewarehouse", root)  # a synth out_dir holds FaceWarehouse/
    rep = check_dataset(root)
    assert rep.name == "facewarehouse" and rep.ok, rep.to_dict()
    assert dict((c, d) for c, _, d in rep.checks)["testers"] == "3 (the release has 150)"
    assert not check_dataset(root, strict=True).ok  # counts differ from the release
    d = rep.to_dict()
    assert d["ok"] and {"check", "ok", "detail"} <= set(d["checks"][0])
    bs = root / "Tester_2" / "Blendshape" / "shape.bs"
    bs.write_bytes(bs.read_bytes()[:-8])
    bad = check_dataset(root)
    assert not bad.ok and any("Tester_2" in d and "truncated" in d for _, ok, d in bad.checks if not ok)


def test_check_bfm_written(tmp_path, donor):
    p9 = write_bfm2009(tmp_path / "01_MorphableModel.mat", donor)
    rep = check_dataset(p9)
    assert rep.name == "bfm2009" and rep.ok, rep.to_dict()
    assert detect_dataset(tmp_path) == ("bfm2009", p9)
    p17 = write_bfm2017(tmp_path / "m.h5", donor)
    rep17 = check_dataset(p17)
    assert rep17.name == "bfm2017" and rep17.ok, rep17.to_dict()
    import scipy.io

    raw = scipy.io.loadmat(p9)
    raw = {k: v for k, v in raw.items() if not k.startswith("__") and k != "texPC"}
    scipy.io.savemat(tmp_path / "nopc.mat", raw)
    bad = check_dataset(tmp_path / "nopc.mat")
    assert not bad.ok and ("field texPC", False, "missing") in bad.checks


def test_check_ict():
    if not ICT_NPZ.is_file():
        pytest.skip(f"ICT-FaceKit npz absent: {ICT_NPZ}")
    rep = check_dataset(ICT_NPZ)
    assert rep.name == "ict_facekit" and rep.ok, rep.to_dict()


def test_detect_errors(tmp_path):
    with pytest.raises(DatasetError, match="cannot tell"):
        detect_dataset(tmp_path)
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(DatasetError, match="cannot tell"):
        detect_dataset(tmp_path / "a.txt")
    np.savez(tmp_path / "x.npz", neutral=np.zeros((2, 3)))
    assert not check_dataset(tmp_path / "x.npz").ok
