import json

import numpy as np
import pytest
from conftest import ICT_NPZ

from femtools.datasets.bfm2009 import write_bfm2009
from femtools.datasets.bfm2017 import write_bfm2017
from femtools.datasets.facewarehouse import write_facewarehouse
from femtools.datasets.manifest import DATASETS, MANIFEST_DIR, load_manifest
from femtools.datasets_check import check_dataset, detect_dataset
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


# ------------------------------------------------------------------ Biwi: every frame (issue 17, item 14)


def _biwi_sequence(folder, n_frames=6, seed=0):
    """A Biwi sequence written by the library: 32x24 frames with holes, so the .bin files hold many runs."""
    from femtools.geometry.camera import Camera, Pose
    from femtools.rgbd.biwi import write_biwi
    from femtools.rgbd.frame import Frame

    cam = Camera(fx=60.0, fy=60.0, cx=15.5, cy=11.5, width=32, height=24)
    rng = np.random.default_rng(seed)
    frames = []
    for n in range(n_frames):
        depth = rng.integers(600, 900, cam.shape).astype(float)
        depth[rng.random(cam.shape) < 0.3] = np.nan
        frames.append(Frame(rgb=rng.random((24, 32, 3)), depth=depth, color_camera=cam, depth_camera=cam,
                            depth_to_color=Pose(np.eye(3), [-25.0, 0.0, 0.0]), index=n))
    return write_biwi(folder, frames, head_poses={n: (np.eye(3), np.array([0.0, 0.0, 800.0]))
                                                   for n in range(n_frames)})


def test_biwi_check_walks_every_frame_and_finds_a_bin_truncated_in_frame_3(tmp_path):
    seq = _biwi_sequence(tmp_path / "hpdb" / "01")
    calls = []
    rep = check_dataset(tmp_path / "hpdb", progress=lambda done, total, label=None: calls.append((done, total)))
    assert rep.name == "biwi" and rep.ok, rep.to_dict()
    rows = {c: (ok, d) for c, ok, d in rep.checks}
    assert rows["every frame"] == (True, "6 frames: depth runs whole, colour sizes as the first frame's")
    assert calls[-1] == (6, 6)
    # before issue 17 only frame 0 was decoded: this copy passed with "all checks passed"
    bad = seq / "frame_00003_depth.bin"
    bad.write_bytes(bad.read_bytes()[:-7])
    rep = check_dataset(tmp_path / "hpdb")
    ok, detail = {c: (ok, d) for c, ok, d in rep.checks}["every frame"]
    assert not rep.ok and not ok
    assert detail.startswith(f"{bad}: truncated depth file") and "frame_00000" not in detail


def test_biwi_frame_size_and_corrupt_runs_are_named(tmp_path):
    import struct

    from femtools.rgbd.biwi import write_depth_bin

    seq = _biwi_sequence(tmp_path / "01", n_frames=5)
    write_depth_bin(seq / "frame_00002_depth.bin", np.full((12, 16), 700.0))  # another size
    p = seq / "frame_00004_depth.bin"
    data = bytearray(p.read_bytes())
    data[8:16] = struct.pack("<ii", 10, 10 ** 6)  # a run longer than the image
    p.write_bytes(bytes(data))
    rep = check_dataset(tmp_path / "01", "biwi")
    detail = {c: d for c, _, d in rep.checks}["every frame"]
    assert "frame_00002_depth.bin: depth is 16x12, the sequence's first frame is 32x24" in detail
    assert "frame_00004_depth.bin: corrupt run at byte 8" in detail


def test_scan_depth_bin_agrees_with_the_decoder_on_every_cut(tmp_path):
    from femtools.errors import InputError
    from femtools.rgbd.biwi import encode_depth_bin, read_depth_bin
    from femtools.rgbd.manifest_checks import scan_depth_bin

    rng = np.random.default_rng(3)
    depth = rng.integers(500, 1500, (6, 8)).astype(float)
    depth[rng.random(depth.shape) < 0.4] = np.nan
    data = encode_depth_bin(depth)
    p = tmp_path / "d.bin"
    for cut in list(range(len(data))) + [len(data), len(data) + 2]:
        p.write_bytes(data[:cut] if cut <= len(data) else data + b"\0\0")
        try:
            read_depth_bin(p)
            decoded = True
        except InputError:
            decoded = False
        problem = scan_depth_bin(p, (8, 6))
        assert (problem is None) == decoded, (cut, problem)
        assert problem is None or problem.startswith(str(p))


def test_datasets_check_cli_fails_on_the_truncated_frame(tmp_path):
    from click.testing import CliRunner

    from femtools_cli.main import main

    seq = _biwi_sequence(tmp_path / "hpdb" / "01")
    bad = seq / "frame_00003_depth.bin"
    bad.write_bytes(bad.read_bytes()[:-7])
    r = CliRunner().invoke(main, ["datasets", "check", str(tmp_path / "hpdb")])
    assert r.exit_code == 1, r.output
    assert f"[FAIL] every frame: {bad}: truncated depth file" in r.output
    assert r.output.strip().endswith("datasets check: FAILED")
