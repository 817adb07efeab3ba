"""RGB-D readers (generic folder, Biwi, FaceWarehouse TrainingPose) on tiny files written in the
exact formats by the tests, round trips through the writers, lazy access, and the bad-input list."""

import json
import struct

import numpy as np
import pytest
from PIL import Image

from femtools.errors import InputError
from femtools.geometry.camera import Camera, Pose
from femtools.rgbd import biwi
from femtools.rgbd import facewarehouse_poses as fwp
from femtools.rgbd.folder import read_folder, write_folder
from femtools.rgbd.frame import Frame

CAM = Camera(fx=30.0, fy=30.0, cx=7.5, cy=5.5, width=16, height=12)


def _rgb_u8(rng, h=12, w=16):
    return rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)


def _depth_mm(rng, h=12, w=16, lo=600, hi=1200):
    d = rng.integers(lo, hi, size=(h, w)).astype(np.uint16)
    d[rng.random((h, w)) < 0.2] = 0
    return d


def _frames(rng, numbers, cam=CAM, depth_cam=None, pose=None, landmarks=False):
    out = []
    for n in numbers:
        dc = depth_cam or cam
        d = _depth_mm(rng, dc.height, dc.width).astype(float)
        d[d == 0] = np.nan
        L = rng.uniform(0, 15, size=(68, 2)) if landmarks else None
        out.append(Frame(rgb=_rgb_u8(rng, cam.height, cam.width) / 255.0, depth=d, color_camera=cam,
                         depth_camera=dc, depth_to_color=pose or Pose.identity(), landmarks=L, index=n,
                         timestamp=n / 30.0))
    return out


# ============================================================================= generic folder
def _hand_folder(root, rng, numbers=(0, 1, 5), size=(16, 12), intr=CAM):
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    (root / "intrinsics.json").write_text(json.dumps(
        {"width": intr.width, "height": intr.height,
         "intrinsic_matrix": [intr.fx, 0, 0, 0, intr.fy, 0, intr.cx, intr.cy, 1]}))
    w, h = size
    data = {}
    for n in numbers:
        rgb, dep = _rgb_u8(rng, h, w), _depth_mm(rng, h, w)
        Image.fromarray(rgb).save(root / "color" / f"{n:06d}.png")
        Image.fromarray(dep).save(root / "depth" / f"{n:06d}.png")
        data[n] = (rgb, dep)
    return data


def test_folder_written_by_hand_is_read_exactly(tmp_path):
    rng = np.random.default_rng(0)
    data = _hand_folder(tmp_path / "f", rng)
    seq = read_folder(tmp_path / "f")
    assert seq.numbers == (0, 1, 5) and seq.gaps == ((2, 4),)
    fr = seq.frame(5)
    rgb, dep = data[5]
    np.testing.assert_allclose(fr.rgb, rgb / 255.0)
    np.testing.assert_array_equal(np.isnan(fr.depth), dep == 0)
    np.testing.assert_array_equal(fr.depth[dep > 0], dep[dep > 0])
    assert fr.color_camera == CAM and fr.is_registered and fr.landmarks is None


def test_folder_round_trip_with_separate_depth_camera_landmarks_and_timestamps(tmp_path):
    rng = np.random.default_rng(1)
    depth_cam = Camera(fx=20.0, fy=20.0, cx=5.5, cy=3.5, width=12, height=8)
    pose = Pose(np.eye(3), [25.0, 0.0, -2.0])
    frames = _frames(rng, [2, 3, 8], depth_cam=depth_cam, pose=pose, landmarks=True)
    write_folder(tmp_path / "out", frames, color_format="png", landmarks_format="json")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "color", "depth", "depth_intrinsics.json", "depth_to_color.json", "intrinsics.json", "landmarks.json",
        "timestamps.csv"]
    seq = read_folder(tmp_path / "out")
    for a, b in zip(frames, seq):
        assert b.index == a.index and b.timestamp == pytest.approx(a.timestamp)
        assert b.depth_camera == depth_cam and b.color_camera == CAM
        np.testing.assert_allclose(b.depth_to_color.matrix, pose.matrix)
        np.testing.assert_array_equal(b.depth, a.depth)  # integer mm survive exactly
        assert np.abs(b.rgb - a.rgb).max() < 1e-12  # 8-bit values survive exactly
        np.testing.assert_allclose(b.landmarks, a.landmarks)
    # an existing folder that is not a frame folder is never replaced
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("x")
    with pytest.raises(InputError, match="refusing to replace"):
        write_folder(tmp_path / "mine", frames)


def test_folder_is_read_lazily(tmp_path):
    rng = np.random.default_rng(2)
    _hand_folder(tmp_path / "f", rng)
    seq = read_folder(tmp_path / "f")
    # break frame 5 after opening: frames 0 and 1 still read, frame 5 fails only when accessed
    (tmp_path / "f" / "depth" / "000005.png").write_bytes(b"\x89PNG broken")
    assert seq[0].index == 0 and seq[1].index == 1
    with pytest.raises(InputError, match=r"depth/000005\.png"):
        seq.frame(5)


def test_failed_folder_write_leaves_nothing_half_written(tmp_path):
    rng = np.random.default_rng(3)
    good = _frames(rng, [0, 1])
    write_folder(tmp_path / "out", good)
    other = Camera(fx=31.0, fy=30.0, cx=7.5, cy=5.5, width=16, height=12)
    bad = good[:1] + _frames(rng, [2], cam=other)
    with pytest.raises(InputError, match="cameras differ"):
        write_folder(tmp_path / "out", bad)
    # the earlier folder is intact and no temporary directory is left
    assert read_folder(tmp_path / "out").numbers == (0, 1)
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_folder_bad_input(tmp_path):
    rng = np.random.default_rng(4)
    # frame size disagreeing with the intrinsics
    big = Camera(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
    _hand_folder(tmp_path / "a", rng, intr=big)
    with pytest.raises(InputError, match=r"000000\.png: colour image is 16x12 but intrinsics\.json says 640x480"):
        read_folder(tmp_path / "a")
    # RGB and depth of different sizes
    _hand_folder(tmp_path / "b", rng)
    Image.fromarray(_depth_mm(rng, 6, 8)).save(tmp_path / "b" / "depth" / "000000.png")
    with pytest.raises(InputError, match=r"depth/000000\.png: RGB and depth of different sizes"):
        read_folder(tmp_path / "b")
    # depth evidently in 1/10 mm (a face at 2 m stored as 20000)
    _hand_folder(tmp_path / "c", rng)
    Image.fromarray(np.full((12, 16), 20000, np.uint16)).save(tmp_path / "c" / "depth" / "000001.png")
    with pytest.raises(InputError, match=r"depth/000001\.png: depth is evidently in 1/10 mm"):
        read_folder(tmp_path / "c")[1]
    # depth evidently in metres (stored as whole metres: 1 and 2)
    Image.fromarray(rng.integers(1, 3, (12, 16)).astype(np.uint16)).save(tmp_path / "c" / "depth" / "000001.png")
    with pytest.raises(InputError, match="evidently in metres"):
        read_folder(tmp_path / "c")[1]
    # an 8-bit depth PNG
    Image.fromarray(np.full((12, 16), 100, np.uint8)).save(tmp_path / "c" / "depth" / "000001.png")
    with pytest.raises(InputError, match="depth PNG is 8-bit"):
        read_folder(tmp_path / "c")[1]
    # colour without depth, missing intrinsics
    (tmp_path / "c" / "depth" / "000005.png").unlink()
    with pytest.raises(InputError, match="frame 5 has a colour image but no depth image"):
        read_folder(tmp_path / "c")
    (tmp_path / "c" / "intrinsics.json").unlink()
    with pytest.raises(InputError, match=r"intrinsics\.json: intrinsics file not found"):
        read_folder(tmp_path / "c")
    # NaN landmarks beyond those allowed, in the folder's landmark file
    _hand_folder(tmp_path / "d", rng)
    (tmp_path / "d" / "landmarks.csv").write_text(
        "frame," + ",".join(f"x{i},y{i}" for i in range(68)) + "\n0," + ",".join([""] * 60 + ["3"] * 76) + "\n")
    with pytest.raises(InputError, match=r"landmarks\.csv: 30 of 68 landmarks missing"):
        read_folder(tmp_path / "d")


# ============================================================================= Biwi
DEPTH_CAL = "30 0 7.5\n0 30 5.5\n0 0 1\n\n0 0 0 0\n\n1 0 0\n0 1 0\n0 0 1\n\n0 0 0\n"
RGB_CAL = ("28 0 8\n0 28 6\n0 0 1\n\n0 0 0 0\n\n"
           "0.999947 0.00432361 0.00929419\n-0.00446314 0.999877 0.0150443\n-0.009228 -0.015085 0.999843\n\n"
           "-24.0198 5.8896 -13.2308\n")


def _bin_bytes():
    """A 4x3 depth image as the Biwi format stores it, byte by byte (little-endian)."""
    b = struct.pack("<ii", 4, 3)
    b += struct.pack("<ii", 2, 3) + struct.pack("<3h", 800, 801, 802)  # pixels 0-1 empty, 2-4 full
    b += struct.pack("<ii", 4, 2) + struct.pack("<2h", 900, 901)        # 5-8 empty, 9-10 full
    b += struct.pack("<ii", 1, 0)                                       # 11 empty, then done
    truth = np.array([np.nan, np.nan, 800, 801, 802, np.nan, np.nan, np.nan, np.nan, 900, 901, np.nan]).reshape(3, 4)
    return b, truth


def _hand_biwi(seq, rng, numbers=(3, 4, 6)):
    seq.mkdir(parents=True)
    (seq / "depth.cal").write_text(DEPTH_CAL)
    (seq / "rgb.cal").write_text(RGB_CAL)
    data, truth = _bin_bytes()
    for n in numbers:
        Image.fromarray(_rgb_u8(rng, 12, 16)).save(seq / f"frame_{n:05d}_rgb.png")
        # the 4x3 sample tiled to 16x12 so the image matches the calibration
        (seq / f"frame_{n:05d}_depth.bin").write_bytes(biwi.encode_depth_bin(np.tile(truth, (4, 4))))
        (seq / f"frame_{n:05d}_pose.txt").write_text("1 0 0 \n0 1 0 \n0 0 1 \n\n12.5 -3 950.25 \n")
    return data, truth


def test_depth_bin_written_by_hand_decodes_exactly(tmp_path):
    data, truth = _bin_bytes()
    p = tmp_path / "frame_00003_depth.bin"
    p.write_bytes(data)
    got = biwi.read_depth_bin(p)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(truth))
    np.testing.assert_array_equal(got[~np.isnan(got)], truth[~np.isnan(truth)])
    # our encoder writes the same bytes for the same image
    assert biwi.encode_depth_bin(truth) == data


@pytest.mark.parametrize("image", [np.full((3, 4), 700.0), np.full((3, 4), np.nan),
                                   np.array([[np.nan, 1, 2, np.nan], [3, np.nan, np.nan, 4], [5, 6, 7, 8]]) + 500])
def test_depth_bin_round_trip_edge_runs(tmp_path, image):
    p = biwi.write_depth_bin(tmp_path / "d.bin", image)
    got = biwi.read_depth_bin(p)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(image))
    np.testing.assert_array_equal(got[~np.isnan(got)], image[~np.isnan(image)])


def test_biwi_sequence_written_by_hand(tmp_path):
    rng = np.random.default_rng(5)
    _, truth = _hand_biwi(tmp_path / "hpdb" / "01", rng)
    assert biwi.list_biwi_sequences(tmp_path) == [tmp_path / "hpdb" / "01"]
    seq = biwi.read_biwi(tmp_path / "hpdb" / "01")
    assert seq.numbers == (3, 4, 6) and seq.gaps == ((5, 5),)
    fr = seq.frame(4)
    assert fr.depth_camera == Camera(fx=30, fy=30, cx=7.5, cy=5.5, width=16, height=12)
    assert fr.color_camera == Camera(fx=28, fy=28, cx=8, cy=6, width=16, height=12)
    np.testing.assert_array_equal(np.isnan(fr.depth), np.isnan(np.tile(truth, (4, 4))))
    # rgb.cal's (R, t) is the colour camera's pose relative to the depth camera
    np.testing.assert_allclose(fr.depth_to_color.t, [-24.0198, 5.8896, -13.2308])
    np.testing.assert_allclose(fr.depth_to_color.R[0], [0.999947, 0.00432361, 0.00929419], atol=1e-5)
    hp = seq.head_pose(6)
    np.testing.assert_array_equal(hp.rotation, np.eye(3))
    np.testing.assert_array_equal(hp.center, [12.5, -3.0, 950.25])
    assert seq.calibration["rgb"].distortion.tolist() == [0, 0, 0, 0]


def test_biwi_round_trip_through_the_writer(tmp_path):
    rng = np.random.default_rng(6)
    depth_cam = Camera(fx=32.0, fy=32.0, cx=8.0, cy=6.0, width=16, height=12)
    pose = Pose(biwi.nearest_rotation(np.eye(3) + 0.01 * rng.normal(size=(3, 3))), [-25.0, 0.5, 3.0])
    frames = _frames(rng, [10, 11, 15], depth_cam=depth_cam, pose=pose)
    poses = {10: (np.eye(3), np.array([1.0, 2.0, 900.0]))}
    biwi.write_biwi(tmp_path / "07", frames, head_poses=poses)
    seq = biwi.read_biwi(tmp_path / "07")
    assert seq.numbers == (10, 11, 15)
    for a, b in zip(frames, seq):
        np.testing.assert_array_equal(b.depth, a.depth)
        assert np.abs(b.rgb - a.rgb).max() < 1e-12
        assert b.color_camera == a.color_camera and b.depth_camera == a.depth_camera
        np.testing.assert_allclose(b.depth_to_color.matrix, pose.matrix, atol=1e-9)
    np.testing.assert_allclose(seq.head_pose(10).center, [1.0, 2.0, 900.0])
    assert seq.head_pose(11) is None


def test_biwi_is_read_lazily(tmp_path):
    rng = np.random.default_rng(7)
    _hand_biwi(tmp_path / "01", rng)
    seq = biwi.read_biwi(tmp_path / "01")
    p = tmp_path / "01" / "frame_00006_depth.bin"
    p.write_bytes(p.read_bytes()[:-2])
    assert seq[0].index == 3
    with pytest.raises(InputError, match=r"frame_00006_depth\.bin: truncated depth file"):
        seq[2]


def test_biwi_bad_input(tmp_path):
    rng = np.random.default_rng(8)
    data, _ = _bin_bytes()
    # truncated .bin: inside a run of depths, inside a pair, inside the header
    for cut, match in ((len(data) - 12, "a run of 2 depths needs 4 bytes"), (len(data) - 4, "truncated depth file"),
                       (5, "the header alone is 8")):
        p = tmp_path / "t.bin"
        p.write_bytes(data[:cut])
        with pytest.raises(InputError, match=match) as err:
            biwi.read_depth_bin(p)
        assert str(err.value).startswith(str(p))
    p.write_bytes(data + b"\x00\x00")
    with pytest.raises(InputError, match="2 trailing bytes"):
        biwi.read_depth_bin(p)
    p.write_bytes(struct.pack("<ii", 4, 3) + struct.pack("<ii", 10, 5))
    with pytest.raises(InputError, match="overrun the 12-pixel image"):
        biwi.read_depth_bin(p)
    # missing .cal
    _hand_biwi(tmp_path / "02", rng)
    (tmp_path / "02" / "rgb.cal").unlink()
    with pytest.raises(InputError, match=r"rgb\.cal: calibration file missing"):
        biwi.read_biwi(tmp_path / "02")
    # truncated / malformed .cal
    (tmp_path / "02" / "rgb.cal").write_text(RGB_CAL.rsplit("\n\n", 1)[0])
    with pytest.raises(InputError, match=r"rgb\.cal: truncated calibration"):
        biwi.read_biwi(tmp_path / "02")
    # frame size disagreeing with the intrinsics: a 320x240 depth with the 640x480 calibration
    _hand_biwi(tmp_path / "03", rng, numbers=(1,))
    (tmp_path / "03" / "depth.cal").write_text(DEPTH_CAL.replace("7.5", "320").replace("5.5", "240"))
    with pytest.raises(InputError, match=r"frame_00001_depth\.bin: frame size 16x12 disagrees with the intrinsics "
                                         r"in depth\.cal"):
        biwi.read_biwi(tmp_path / "03")
    # depth in 1/10 mm
    _hand_biwi(tmp_path / "04", rng, numbers=(1,))
    biwi.write_depth_bin(tmp_path / "04" / "frame_00001_depth.bin", np.full((12, 16), 25000.0))
    with pytest.raises(InputError, match=r"frame_00001_depth\.bin: depth is evidently in 1/10 mm"):
        biwi.read_biwi(tmp_path / "04")[0]
    # colour frame without depth
    _hand_biwi(tmp_path / "05", rng)
    (tmp_path / "05" / "frame_00004_depth.bin").unlink()
    with pytest.raises(InputError, match="frame 00004 has a colour image but no depth.bin"):
        biwi.read_biwi(tmp_path / "05")


# ============================================================================= FaceWarehouse TrainingPose
SMALL = Camera(fx=5.0, fy=5.0, cx=1.5, cy=1.0, width=4, height=3)


def _record(number, rgb, depth):
    return struct.pack("<i", number) + rgb.astype(np.uint8).tobytes() + depth.astype("<u2").tobytes()


def test_default_record_is_640x480_rgb_then_uint16_depth(tmp_path):
    assert fwp.record_bytes() == 4 + 640 * 480 * 3 + 640 * 480 * 2 == 1536004
    rng = np.random.default_rng(9)
    rgb = rng.integers(0, 256, (480, 640, 3))
    depth = rng.integers(700, 1000, (480, 640))
    depth[:10] = 0
    p = tmp_path / "pose_0.poses"
    p.write_bytes(_record(41, rgb, depth))
    seq = fwp.read_poses(p)
    assert seq.numbers == (41,)
    fr = seq[0]
    assert fr.color_camera == Camera.kinect_v1() and fr.is_registered
    np.testing.assert_allclose(fr.rgb[5, 7], rgb[5, 7] / 255.0)
    assert np.isnan(fr.depth[:10]).all()
    np.testing.assert_array_equal(fr.depth[10:], depth[10:])


def test_poses_and_land_written_by_hand(tmp_path):
    rng = np.random.default_rng(10)
    recs = [(n, rng.integers(0, 256, (3, 4, 3)), rng.integers(500, 900, (3, 4))) for n in (0, 1, 2, 5)]
    p = tmp_path / "pose_3.poses"
    p.write_bytes(b"".join(_record(*r) for r in recs))
    pts = rng.uniform(0, 3, (74, 2))
    (tmp_path / "pose_3.land").write_text("74\n" + "".join(f"{x} {y}\n" for x, y in pts))
    seq = fwp.read_poses(p, camera=SMALL)
    assert seq.numbers == (0, 1, 2, 5) and seq.gaps == ((3, 4),)
    fr = seq.frame(5)
    np.testing.assert_allclose(fr.rgb, recs[3][1] / 255.0)
    np.testing.assert_array_equal(fr.depth, recs[3][2])
    # one landmark block annotates the first frame only
    np.testing.assert_allclose(seq[0].landmarks, pts)
    assert seq[0].landmark_scheme == "facewarehouse74" and fr.landmarks is None


def test_poses_round_trip_and_lazy(tmp_path):
    rng = np.random.default_rng(11)
    frames = []
    for n in (2, 3, 4):
        d = rng.integers(500, 900, (3, 4)).astype(float)
        d[0, 0] = np.nan
        frames.append(Frame(rgb=rng.integers(0, 256, (3, 4, 3)) / 255.0, depth=d, color_camera=SMALL,
                            depth_camera=SMALL, landmarks=rng.uniform(0, 3, (74, 2)), index=n))
    p = fwp.write_poses(tmp_path / "Tester_1" / "TrainingPose" / "pose_0.poses", frames)
    assert p.stat().st_size == 3 * fwp.record_bytes(4, 3)
    seq = fwp.read_poses(p, camera=SMALL)
    for a, b in zip(frames, seq):
        np.testing.assert_array_equal(b.depth, a.depth)
        assert np.abs(b.rgb - a.rgb).max() < 1e-12
        np.testing.assert_allclose(b.landmarks, a.landmarks, atol=1e-6)
    # lazy: corrupt the last record's depth after opening; earlier frames still read
    raw = bytearray(p.read_bytes())
    rec = fwp.record_bytes(4, 3)
    raw[2 * rec + 4 + 36:] = np.full(12, 30000, "<u2").tobytes()
    p.write_bytes(bytes(raw))
    assert seq[0].index == 2
    with pytest.raises(InputError, match=r"pose_0\.poses \(frame 4\): depth is evidently in 1/10 mm"):
        seq[2]


def test_poses_bad_input(tmp_path):
    rng = np.random.default_rng(12)
    p = tmp_path / "pose_0.poses"
    good = _record(0, rng.integers(0, 256, (3, 4, 3)), rng.integers(500, 900, (3, 4)))
    p.write_bytes(good + good[:-10])
    with pytest.raises(InputError, match=r"pose_0\.poses: truncated: .*; 1 complete, 54 bytes left over\)"):
        fwp.read_poses(p, camera=SMALL)
    # a full-size file cut short
    with pytest.raises(InputError, match="truncated"):
        fwp.read_poses(p)
    p.write_bytes(good)
    land = tmp_path / "pose_0.land"
    land.write_text("73\n" + "1 2\n" * 73)
    with pytest.raises(InputError, match=r"pose_0\.land: 73 landmark lines after the header, the facewarehouse74 "
                                         r"scheme has 74"):
        fwp.read_poses(p, camera=SMALL)
    land.write_text("73\n" + "1 2\n" * 74)
    with pytest.raises(InputError, match="header says 73 landmarks"):
        fwp.read_poses(p, camera=SMALL)
    land.write_text("header\n" + "nan nan\n" * 30 + "1 2\n" * 44)
    with pytest.raises(InputError, match=r"pose_0\.land: 30 of 74 landmarks missing"):
        fwp.read_poses(p, camera=SMALL)
    land.write_text("header\n" + "1 2\n" * 74 + "header\n" + "1 2\n" * 74)
    with pytest.raises(InputError, match="2 landmark blocks for 1 frames"):
        fwp.read_poses(p, camera=SMALL)
