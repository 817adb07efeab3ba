"""RealSense .bag recordings through Open3D's RSBagReader, on bags of pyrealsense2's software device."""

from __future__ import annotations

import numpy as np
import pytest
import rs_software_bag as sw

from femtools.errors import InputError
from femtools.rgbd.rsbag import read_bag

FIXTURE = sw.__file__.rsplit("/", 1)[0] + "/data/realsense_software_device.bag"


def _check(seq):
    # Open3D's reader does not return the recording's first frameset: frames 1.. of the recording
    assert 1 <= len(seq) <= sw.N_FRAMES - 1
    for n, fr in zip(seq.numbers, seq):
        k = int(round(fr.rgb[0, 0, 0] * 255 / 20))  # the red channel numbers the recorded frame
        depth, color = sw.frame_arrays(k)
        assert k >= 1 and fr.index == n
        assert fr.color_camera == fr.depth_camera and fr.is_registered
        cam = fr.color_camera
        assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (sw.FX, sw.FY, sw.CX, sw.CY, sw.W, sw.H)
        np.testing.assert_allclose(fr.rgb * 255, color, atol=1e-9)
        # depth units of 0.1 mm converted to mm, the zeros missing
        np.testing.assert_array_equal(np.isnan(fr.depth), np.isnan(depth))
        np.testing.assert_allclose(fr.depth, depth, atol=0.05 + 1e-6, equal_nan=True)
    stamps = [fr.timestamp for fr in seq]
    assert all(b >= a for a, b in zip(stamps, stamps[1:]))
    # random access plays the bag again from the start
    np.testing.assert_array_equal(seq[0].rgb, next(iter(seq)).rgb)


def test_committed_software_device_bag():
    _check(read_bag(FIXTURE))


def test_bag_written_now_by_the_installed_pyrealsense2(tmp_path):
    pytest.importorskip("pyrealsense2")
    path = tmp_path / "now.bag"
    try:
        sw.write_bag(str(path))
    except sw.BagUnsupported as exc:
        pytest.skip(f"{exc} (Open3D's RSBagReader reads ROS 1 .bag only; the committed fixture was written by 2.55.1)")
    _check(read_bag(path))


def test_corrupt_bag_exits_2(tmp_path, small_build):
    from click.testing import CliRunner

    from femtools_cli.main import main

    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    with pytest.raises(InputError, match="broken.bag: not a readable RealSense .bag"):
        read_bag(bad)
    r = CliRunner().invoke(main, ["track", str(small_build), str(bad), str(tmp_path / "t")])
    assert r.exit_code == 2, r.output
    assert "broken.bag: not a readable RealSense .bag" in r.output


def test_camera_given_replaces_the_metadata(tmp_path):
    from femtools.geometry.camera import Camera

    cam = Camera(fx=75.0, fy=75.0, cx=40.0, cy=30.0, width=sw.W, height=sw.H)
    assert read_bag(FIXTURE, camera=cam)[0].color_camera == cam
    with pytest.raises(InputError, match="frames are 80x60 but the camera given is 160x120"):
        read_bag(FIXTURE, camera=cam.scaled(2.0))
