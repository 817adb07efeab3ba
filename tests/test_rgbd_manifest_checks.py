"""`femtools datasets check` for Biwi and FaceWarehouse TrainingPose on tiny datasets in the real layout."""

import json
from pathlib import Path

import numpy as np

from femtools.geometry.camera import Camera, Pose
from femtools.rgbd import biwi
from femtools.rgbd import facewarehouse_poses as fwp
from femtools.rgbd.frame import Frame
from femtools.rgbd.manifest_checks import CHECKERS, detect

MANIFESTS = Path(__file__).resolve().parents[1] / "data_manifests"


def _checks(strict=False):
    from femtools.datasets.manifest import Checks

    return Checks(strict)


def _row(c, name):
    return next(r for r in c.rows if r[0] == name)


def _manifest(name):
    return json.loads((MANIFESTS / f"{name}.json").read_text())


def _frames(numbers, cam, depth_cam=None, pose=None):
    rng = np.random.default_rng(0)
    dc = depth_cam or cam
    return [Frame(rgb=rng.random((cam.height, cam.width, 3)), depth=rng.integers(600, 900, dc.shape).astype(float),
                  color_camera=cam, depth_camera=dc, depth_to_color=pose or Pose.identity(), index=n) for n in numbers]


def test_manifests_are_valid_and_named():
    for name in CHECKERS:
        man = _manifest(name)
        assert man["name"] == name and man["licence"] and man["obtain"]["url"]
    assert "non-commercial" in _manifest("biwi")["licence"].lower()
    assert _manifest("facewarehouse_trainingpose")["arrays"]["pose_<j>.poses"]["record_bytes"] == fwp.record_bytes()


def test_biwi_check_passes_a_small_copy_and_reports_problems(tmp_path):
    cam = Camera(fx=30.0, fy=30.0, cx=7.5, cy=5.5, width=16, height=12)
    root = tmp_path / "hpdb"
    for s, nums in (("01", [3, 4]), ("02", [0, 1, 2])):
        biwi.write_biwi(root / s, _frames(nums, cam, pose=Pose(np.eye(3), [-25.0, 0.0, 0.0])),
                        head_poses={n: (np.eye(3), np.zeros(3) + [0, 0, 900]) for n in nums})
    assert detect(tmp_path) == "biwi" and detect(root / "01") == "biwi" and detect(tmp_path / "hpdb" / "01" / "x") is None
    c = _checks()
    CHECKERS["biwi"](tmp_path, _manifest("biwi"), c)
    assert all(ok for _, ok, _ in c.rows), c.rows
    assert _row(c, "frames")[2].startswith("5")
    # and through `femtools datasets check` (detected by layout)
    from femtools.datasets_check import check_dataset

    rep = check_dataset(tmp_path)
    assert rep.name == "biwi" and rep.ok, rep.to_dict()
    strict = _checks(strict=True)
    CHECKERS["biwi"](tmp_path, _manifest("biwi"), strict)
    assert not _row(strict, "sequences")[1]  # 2 sequences, the release has 24
    # a truncated .bin and a missing pose file are reported, not raised
    p = root / "02" / "frame_00000_depth.bin"
    p.write_bytes(p.read_bytes()[:-3])
    (root / "01" / "frame_00004_pose.txt").unlink()
    c = _checks()
    CHECKERS["biwi"](tmp_path, _manifest("biwi"), c)
    ok = {name: good for name, good, _ in c.rows}
    assert not ok["sequence files"] and "truncated" in _row(c, "sequence files")[2]
    assert not ok["ground-truth poses"]


def test_trainingpose_check(tmp_path):
    cam = Camera.kinect_v1()
    man = _manifest("facewarehouse_trainingpose")
    rng = np.random.default_rng(1)
    for k in (1, 2):
        for j in range(2):
            fr = _frames([0], cam)[0].with_landmarks(rng.uniform(0, 600, (74, 2)), "facewarehouse74")
            fwp.write_poses(tmp_path / f"Tester_{k}" / "TrainingPose" / f"pose_{j}.poses", [fr])
    c = _checks()
    CHECKERS["facewarehouse_trainingpose"](tmp_path, man, c)
    assert all(ok for _, ok, _ in c.rows), c.rows
    strict = _checks(strict=True)
    CHECKERS["facewarehouse_trainingpose"](tmp_path, man, strict)
    assert not _row(strict, "testers")[1] and not _row(strict, "poses per tester")[1]
    bad = tmp_path / "Tester_2" / "TrainingPose" / "pose_1.poses"
    bad.write_bytes(bad.read_bytes()[:-100])
    (tmp_path / "Tester_1" / "TrainingPose" / "pose_1.land").unlink()
    c = _checks()
    CHECKERS["facewarehouse_trainingpose"](tmp_path, man, c)
    detail = _row(c, "pose files")[2]
    assert not _row(c, "pose files")[1] and "truncated" in detail and "pose_1.land: missing" in detail
