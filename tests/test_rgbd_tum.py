"""The TUM RGB-D layout: association as associate.py, depth at 5000/m, round trip, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.geometry.camera import Camera
from femtools.rgbd.frame import Frame
from femtools.rgbd.tum import associate, read_tum, read_tum_list, write_tum


def _associate_py(first, second, max_difference, offset=0.0):
    """TUM's associate.py, as published (all n*m pairs, tuple sort, greedy), on index lists."""
    a_keys, b_keys = list(range(len(first))), list(range(len(second)))
    potential = [(abs(first[a] - (second[b] + offset)), first[a], second[b], a, b)
                 for a in a_keys for b in b_keys if abs(first[a] - (second[b] + offset)) < max_difference]
    potential.sort()
    out = []
    for _, _, _, a, b in potential:
        if a in a_keys and b in b_keys:
            a_keys.remove(a)
            b_keys.remove(b)
            out.append((a, b))
    return sorted(out, key=lambda ab: first[ab[0]])


def test_association_hand_made_table():
    # binary-exact stamps, so that ties and the tolerance edge are exact in floating point
    rgb = [0.0, 0.25, 0.5, 0.75, 1.0, 3.0]
    depth = [0.015625, 0.1875, 0.3125, 0.625, 1.0625, 1.09375]
    # 0.25 is 0.0625 from both 0.1875 and 0.3125 (a tie): the smaller depth stamp wins, as the
    # tuple sort of associate.py; 0.5 and 0.75 are both 0.125 from 0.625: the earlier colour frame
    # takes it and 0.75 has none left; 0.0-0.1875 and 0.5-0.3125 are exactly max_difference apart
    # and do not pair (strict); 3.0 has no depth in range
    pairs = associate(rgb, depth, max_difference=0.1875)
    assert pairs == [(0, 0), (1, 1), (2, 3), (4, 4)]
    assert pairs == _associate_py(rgb, depth, 0.1875)
    # listed in another order, the same pairs
    assert associate(rgb[::-1], depth[::-1], 0.1875) == [(5 - 0, 5 - 0), (5 - 1, 5 - 1), (5 - 2, 5 - 3), (5 - 4, 5 - 4)]
    # the tolerance is strict: a difference of exactly max_difference does not pair
    assert associate([0.0, 1.0], [0.5, 1.25], max_difference=0.25) == []
    assert associate([0.0, 1.0], [0.5, 1.25], max_difference=0.2500001) == [(1, 1)]
    # offset is added to the second list
    assert associate([1.0], [0.9], max_difference=0.01, offset=0.1) == [(0, 0)]


def test_association_matches_associate_py_on_jittered_streams():
    rng = np.random.default_rng(3)
    rgb = np.cumsum(rng.uniform(0.02, 0.05, 300))
    depth = np.sort(rgb[rng.permutation(300)[:250]] + rng.normal(0, 0.012, 250))
    assert associate(rgb, depth, 0.02) == _associate_py(list(rgb), list(depth), 0.02)
    assert associate(depth, rgb, 0.03, offset=0.004) == _associate_py(list(depth), list(rgb), 0.03, 0.004)


def _frames(n=3, w=64, h=48, t0=1305031102.175304):
    cam = Camera(fx=50.0, fy=52.0, cx=31.5, cy=23.0, width=w, height=h)
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        depth = 800.0 + 10 * k + rng.uniform(0, 100, (h, w))
        depth[:3, :4] = np.nan
        L = np.column_stack([np.linspace(10, 50, 66), np.linspace(5, 40, 66)])
        out.append(Frame(rgb=rng.uniform(0, 1, (h, w, 3)), depth=depth, color_camera=cam, depth_camera=cam,
                         landmarks=L + k, landmark_scheme="inner49_contour17", index=k, timestamp=t0 + k / 30))
    return out


def test_round_trip_and_depth_scale(tmp_path):
    frames = _frames()
    root = write_tum(tmp_path / "tum", frames)
    # depth PNGs hold 5000 per metre: 5 units per mm
    from PIL import Image

    name = read_tum_list(root / "depth.txt")[1][1]
    raw = np.asarray(Image.open(root / name))
    assert raw.dtype == np.uint16 and raw[0, 0] == 0
    np.testing.assert_array_equal(raw[5:, 5:], np.rint(frames[1].depth[5:, 5:] * 5))
    seq = read_tum(root)
    assert seq.numbers == (0, 1, 2)
    for a, b in zip(frames, seq):
        assert b.color_camera == a.color_camera and b.is_registered
        np.testing.assert_allclose(b.rgb, a.rgb, atol=0.5 / 255 + 1e-12)
        np.testing.assert_array_equal(np.isnan(b.depth), np.isnan(a.depth))
        np.testing.assert_allclose(b.depth, a.depth, atol=0.1 + 1e-9, equal_nan=True)  # 0.2 mm steps
        assert b.timestamp == pytest.approx(a.timestamp, abs=1e-6)
    from femtools.rgbd.open import open_sequence

    opened = open_sequence(root)
    np.testing.assert_allclose(opened[2].landmarks, frames[2].landmarks)


def test_ros_default_camera_with_a_warning(tmp_path):
    root = write_tum(tmp_path / "tum", _frames(w=160, h=120))
    (root / "camera.json").unlink()
    with pytest.warns(UserWarning, match="ROS default camera"):
        seq = read_tum(root)
    assert seq[0].color_camera == Camera.kinect_v1().scaled(0.25)
    cam = Camera(fx=100.0, fy=100.0, cx=80.0, cy=60.0, width=160, height=120)
    assert read_tum(root, camera=cam)[0].color_camera == cam


def _tum(tmp_path, rgb_lines, depth_lines):
    import shutil

    root = write_tum(tmp_path / "tum", _frames(n=1))
    rgb_name, depth_name = read_tum_list(root / "rgb.txt")[0][1], read_tum_list(root / "depth.txt")[0][1]
    for t, *_ in rgb_lines:
        shutil.copy(root / rgb_name, root / f"rgb/{t}.png")
    for t, *_ in depth_lines:
        shutil.copy(root / depth_name, root / f"depth/{t}.png")
    (root / "rgb.txt").write_text("# colour\n" + "".join(f"{t} rgb/{t}.png\n" for t, *_ in rgb_lines))
    (root / "depth.txt").write_text("".join(f"{t} depth/{t}.png\n" for t, *_ in depth_lines))
    (root / "landmarks.csv").unlink()
    return root


def test_gaps_and_colour_timestamps(tmp_path):
    root = _tum(tmp_path, [(10.0,), (10.1,), (10.2,)], [(10.005,), (10.21,)])
    with pytest.warns(UserWarning, match="1 of 3 colour images have no depth"):
        seq = read_tum(root)
    assert seq.numbers == (0, 2) and seq.gaps == ((1, 1),)
    assert seq[1].timestamp == pytest.approx(10.2)


def test_unpaired_timestamps_are_refused(tmp_path):
    root = _tum(tmp_path, [(10.0,), (10.1,)], [(20.0,), (20.1,)])
    with pytest.raises(InputError, match=r"rgb.txt: no colour timestamp pairs .* depth.txt within 0.02 s: colour "
                                         r"10.000000..10.100000 s, depth 20.000000..20.100000 s"):
        read_tum(root)


def test_unpaired_timestamps_exit_2_through_fit(tmp_path, small_build):
    from click.testing import CliRunner

    from femtools_cli.main import main

    root = _tum(tmp_path, [(10.0,)], [(20.0,)])
    r = CliRunner().invoke(main, ["fit", str(small_build), str(root), str(tmp_path / "fit")])
    assert r.exit_code == 2, r.output
    assert "rgb.txt: no colour timestamp pairs" in r.output and "depth 20.000000..20.000000 s" in r.output


def test_bad_lists_and_missing_files(tmp_path):
    root = _tum(tmp_path, [(10.0,)], [(10.0,)])
    (root / "depth.txt").write_text("# d\n10.0\n")
    with pytest.raises(InputError, match=r"depth.txt: line 2: expected 'timestamp filename', got '10.0'"):
        read_tum(root)
    (root / "depth.txt").write_text("ten depth/10.0.png\n")
    with pytest.raises(InputError, match="depth.txt: line 1: expected"):
        read_tum(root)
    (root / "depth.txt").write_text("10.0 depth/10.0.png\n10.0 depth/10.0.png\n")
    with pytest.raises(InputError, match="timestamp 10.0 is listed twice"):
        read_tum(root)
    (root / "depth.txt").write_text("# nothing\n")
    with pytest.raises(InputError, match="depth.txt: lists no images"):
        read_tum(root)
    (root / "depth.txt").write_text("10.0 depth/gone.png\n")
    with pytest.raises(InputError, match=r"depth/gone.png: listed in depth.txt but missing"):
        read_tum(root)


def test_writer_refuses_what_tum_cannot_hold(tmp_path):
    a, b = _frames(n=2)
    from dataclasses import replace

    with pytest.raises(InputError, match="does not follow the previous"):
        write_tum(tmp_path / "t1", [b, a])
    far = replace(a, depth=np.full(a.depth.shape, 14000.0))
    with pytest.raises(InputError, match="holds at most 13107 mm"):
        write_tum(tmp_path / "t2", [far])
    assert not (tmp_path / "t1").exists() and not (tmp_path / "t2").exists()
