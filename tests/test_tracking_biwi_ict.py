"""Tracking a Biwi-format sequence rendered from ICT-FaceKit geometry (issue 10, model mismatch), with the
head pose as Biwi defines it (``benchmarks/bench_track_biwi_ict.py``; its docstring has the definitions).

The head-pose conventions are tested on known rotations (fast, no data). The end-to-end test (ICT build,
a short rendered Biwi sequence, ``track`` through the Biwi reader) needs the ICT Face Model Light
(``../shared/data/ict_facekit``), skips without it, and is slow.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from bench_track_biwi_ict import (  # noqa: E402
    angle_errors,
    biwi_angles,
    biwi_head_pose,
    rotation_error_deg,
)
from ict_fit_case import ICT_NPZ  # noqa: E402

needs_ict = pytest.mark.skipif(not ICT_NPZ.is_file(), reason=f"ICT-FaceKit light model absent: {ICT_NPZ}")


def test_biwi_head_pose_of_known_poses(tmp_path):
    from femtools.geometry.camera import Pose
    from femtools.rgbd.biwi import read_head_pose, write_head_pose
    from femtools.rgbd.synth_frames_sample import head_pose

    same = Pose(np.eye(3), np.zeros(3))
    c = np.array([1.0, 20.0, 60.0])
    # a face looking into the camera has Biwi's identity rotation and zero angles
    p = head_pose(0.0, 0.0, 0.0, np.array([10.0, -5.0, 900.0]), c)
    R, centre = biwi_head_pose(p.R, p.t, c, same)
    assert np.allclose(R, np.eye(3)) and np.allclose(biwi_angles(R), 0.0, atol=1e-9)
    assert np.allclose(centre, [10.0, -5.0, 900.0])
    # one angle at a time lands on its own Biwi axis (femtools' signs: pitch down, yaw to the
    # subject's left, roll raising the left side; the Biwi evaluation code's are the opposite)
    for angles, want in (((10.0, 0.0, 0.0), (-10.0, 0.0, 0.0)), ((0.0, 30.0, 0.0), (0.0, -30.0, 0.0)),
                         ((0.0, 0.0, 8.0), (0.0, 0.0, -8.0))):
        p = head_pose(*angles, np.array([0.0, 0.0, 900.0]), c)
        assert np.allclose(biwi_angles(biwi_head_pose(p.R, p.t, c, same)[0]), want, atol=1e-9), angles
    # the depth camera 25 mm beside the colour one: the centre moves, the rotation turns with the cameras
    turn = Pose.from_matrix(np.block([[_rz(3.0), np.array([[-25.0], [0.0], [0.0]])], [np.zeros((1, 3)), np.ones((1, 1))]]))
    p = head_pose(0.0, 0.0, 0.0, np.array([0.0, 0.0, 900.0]), c)
    R, centre = biwi_head_pose(p.R, p.t, c, turn)
    assert np.allclose(centre, turn.inverse().apply(np.array([[0.0, 0.0, 900.0]]))[0])
    assert abs(rotation_error_deg(R, np.eye(3)) - 3.0) < 1e-9
    # the pose file keeps it (rows of R, a blank line, the centre)
    back = read_head_pose(write_head_pose(tmp_path / "frame_00000_pose.txt", R, centre))
    assert np.allclose(back.rotation, R, atol=1e-9) and np.allclose(back.center, centre, atol=1e-6)


def test_angle_errors_wrap_and_rotation_error():
    assert np.allclose(angle_errors([179.0, -10.0, 0.0], [-179.0, 10.0, 360.0]), [2.0, 20.0, 0.0])
    assert abs(rotation_error_deg(_rz(0.0), _rz(40.0)) - 40.0) < 1e-9


def _rz(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


@needs_ict
@pytest.mark.slow
def test_track_biwi_sequence_of_a_held_out_ict_face(tmp_path):
    from bench_track_biwi_ict import evaluate, make_sequence
    from ict_fit_case import ict_build

    from femtools.datasets.ict import load_ict
    from femtools.fitting.build import load_fit_build
    from femtools.rgbd.biwi import read_biwi
    from femtools.rgbd.open import open_sequence
    from femtools.tracking.options import TrackOptions
    from femtools.tracking.track import track

    build = load_fit_build(ict_build(tmp_path, texture_size=256))
    ict = load_ict(ICT_NPZ)
    n = 10
    truth, _ = make_sequence(build, ict, tmp_path / "case", n, 0, 30.0, 8.0, 5.0)
    seq_dir, lm = tmp_path / "case" / "seq", tmp_path / "case" / "landmarks.csv"
    assert len(list(seq_dir.glob("frame_*_pose.txt"))) == n and lm.is_file()
    seq = open_sequence(seq_dir, landmarks=lm)  # what `femtools track BUILD SEQ OUT --landmarks FILE` reads
    assert len(seq) == n and seq[0].landmark_scheme == "ibug68"
    reader = read_biwi(seq_dir)
    biwi_true = [(reader.head_pose(k).rotation, reader.head_pose(k).center) for k in seq.numbers]
    # the yaw sweep reaches +-30 deg in the Biwi angles of the pose files
    yaw = np.array([biwi_angles(R)[1] for R, _ in biwi_true])
    assert yaw.max() > 25 and yaw.min() < -25
    model = build.full.model
    centre_model = model.synthesize(model.mu_alpha, model.mu_beta).mean(axis=0)
    res = track(build, seq, TrackOptions(level="2000"))
    ev = evaluate(res, model, np.asarray(build.full.face_region), truth["vertices"], truth["faces"], truth["R"],
                  truth["t"], centre_model, seq[0].depth_to_color, biwi_true)
    # measured (10 frames, seed 0): rotation 3.2 deg (pitch 2.9), centre 5.5 mm (3.0 at one model point),
    # surface median 0.58 mm, p95 2.3 mm
    assert ev["lost"] == 0 and ev["fitted"] == n
    assert ev["rotation_deg"] < 5.0 and max(ev["yaw_deg"], ev["pitch_deg"], ev["roll_deg"]) < 4.0
    assert ev["centre_same_point_mm"] < 6.0 and ev["centre_mm"] < 10.0
    assert ev["p2s_median_mm"] < 1.2 and ev["p2s_p95_mm"] < 5.0
