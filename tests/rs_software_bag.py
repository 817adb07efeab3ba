"""Write a RealSense .bag without a camera: pyrealsense2's software device, recorded.

``python tests/rs_software_bag.py tests/data/realsense_software_device.bag`` wrote the committed
fixture, with pyrealsense2 2.55.1 (``pip install pyrealsense2==2.55.1.6486`` in a scratch venv):
librealsense 2.56 and later record ROS 2 ``.db3`` files only ("Output file must have .db3
extension"), which Open3D's RSBagReader cannot open. :func:`write_bag` raises
:class:`BagUnsupported` with that reason when the installed pyrealsense2 is such a version.

The frames (:func:`frame_arrays`): depth a tilted plane with a bump, 650-760 mm, stored at
``DEPTH_UNITS`` m per unit (0.1 mm: raw 7000 = 700 mm), a hole of zeros; colour a ramp whose red
channel is ``20 * k`` in frame ``k``.
"""

from __future__ import annotations

import sys
import time

import numpy as np

W, H, FPS, N_FRAMES = 80, 60, 30, 6
FX, FY, CX, CY = 70.0, 72.0, 39.5, 29.0
DEPTH_UNITS = 0.0001  # metres per unit


class BagUnsupported(RuntimeError):
    """The installed pyrealsense2 cannot write a ROS 1 .bag."""


def frame_arrays(k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(depth mm float (H, W) with NaN, colour uint8 (H, W, 3))`` of frame ``k``."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    depth = 700.0 + 0.5 * (u - W / 2) - 40.0 * np.exp(-((u - 40) ** 2 + (v - 30) ** 2) / 200.0) + k
    depth[:5, :5] = np.nan
    color = np.zeros((H, W, 3), np.uint8)
    color[..., 0] = 20 * k
    color[..., 1] = (u * 3).astype(np.uint8)
    color[..., 2] = (v * 4).astype(np.uint8)
    return depth, color


def _intrinsics(rs):
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = W, H, FX, FY, CX, CY
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


def _stream(rs, kind, uid, bpp, fmt):
    s = rs.video_stream()
    s.type, s.index, s.uid, s.width, s.height, s.fps, s.bpp, s.fmt = kind, 0, uid, W, H, FPS, bpp, fmt
    s.intrinsics = _intrinsics(rs)
    return s


def write_bag(path: str) -> None:
    """Record ``N_FRAMES`` frames of :func:`frame_arrays` to ``path`` through a software device."""
    import pyrealsense2 as rs

    dev = rs.software_device()
    # Open3D's reader asks for the device's name and serial number
    for info, val in ((rs.camera_info.name, "Intel RealSense D435"), (rs.camera_info.serial_number, "000000000000"),
                      (rs.camera_info.firmware_version, "5.12.7.100"), (rs.camera_info.product_id, "0B07")):
        dev.register_info(info, val)
    depth_s, color_s = dev.add_sensor("Depth"), dev.add_sensor("Color")
    dp = depth_s.add_video_stream(_stream(rs, rs.stream.depth, 0, 2, rs.format.z16))
    cp = color_s.add_video_stream(_stream(rs, rs.stream.color, 1, 3, rs.format.rgb8))
    depth_s.add_read_only_option(rs.option.depth_units, DEPTH_UNITS)
    dp.register_extrinsics_to(cp, rs.extrinsics())
    dev.create_matcher(rs.matchers.default)
    try:
        rec = rs.recorder(str(path), dev)
    except RuntimeError as exc:
        raise BagUnsupported(f"pyrealsense2 {rs.__version__} cannot record a ROS 1 .bag: {exc}") from None
    depth_s.open(dp)
    color_s.open(cp)
    depth_s.start(lambda f: None)
    color_s.start(lambda f: None)
    time.sleep(0.1)
    for k in range(N_FRAMES):
        depth, color = frame_arrays(k)
        raw = np.where(np.isnan(depth), 0, np.rint(depth / (DEPTH_UNITS * 1000.0))).astype(np.uint16)
        for sensor, prof, arr, bpp in ((depth_s, dp, raw, 2), (color_s, cp, color, 3)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = np.ascontiguousarray(arr), bpp, W * bpp
            f.timestamp, f.frame_number = k * 1000.0 / FPS, k
            f.domain = rs.timestamp_domain.hardware_clock
            f.profile = prof.as_video_stream_profile()
            sensor.on_video_frame(f)
        time.sleep(0.05)
    for s in (depth_s, color_s):
        s.stop()
        s.close()
    del rec


if __name__ == "__main__":
    write_bag(sys.argv[1])
