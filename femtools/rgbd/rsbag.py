"""RealSense ``.bag`` recordings (ROS 1 bags written by librealsense), through Open3D's
``o3d.t.io.RSBagReader``.

The reader plays the bag back with the depth aligned to the colour camera, so every frame is
registered: colour ``(h, w, 3)`` float in [0, 1], depth in mm (the recording's depth scale,
``metadata.depth_scale`` units per metre, converted; 0 = NaN), the colour camera of the bag's
metadata (or the one given), and the playback time of each frame in seconds as the frame's
timestamp. Frames are numbered 0, 1, ... in playback order.

What Open3D's reader does, and so this one: it reads ROS 1 ``.bag`` files only (librealsense
2.56 and later record ROS 2 ``.db3`` files, which it cannot open), and it does not return the
recording's first frameset. Its seeking is approximate, so frames are read in order: the
recording is played once when it is opened (to count its frames), and a frame behind the last
one read plays the bag again from the start. Tracking reads in order and pays one pass.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry.camera import Camera
from .frame import Frame, FrameSequence

__all__ = ["read_bag", "BAG_SUFFIX"]

BAG_SUFFIX = ".bag"


class _Player:
    """One open ``RSBagReader`` and the position of the next frame it returns."""

    def __init__(self, path: Path):
        self.path = path
        self.reader = None
        self.next = 0

    def open(self):
        import open3d as o3d

        self.close()
        reader = o3d.t.io.RSBagReader()
        try:
            ok = reader.open(str(self.path))
        except RuntimeError as exc:
            raise InputError(self.path, f"not a readable RealSense .bag ({exc})") from None
        if not ok or not reader.is_opened():
            raise InputError(self.path, "not a readable RealSense .bag: Open3D's RSBagReader could not open it "
                                        "(a ROS 1 bag of librealsense with depth and colour streams is expected)")
        self.reader, self.next = reader, 0
        return reader

    def read(self):
        """``(color, depth, seconds)`` of the next frame, or None at the end."""
        while not self.reader.is_eof():
            im = self.reader.next_frame()
            if im.is_empty():
                continue
            self.next += 1
            return np.asarray(im.color), np.asarray(im.depth), self.reader.get_timestamp() * 1e-6
        return None

    def close(self):
        if self.reader is not None:
            self.reader.close()
            self.reader = None


def _metadata(path: Path, meta):
    """``(camera, depth_scale units per metre, bgr)`` of the bag's metadata."""
    scale = float(meta.depth_scale)
    if not np.isfinite(scale) or scale <= 0:
        raise InputError(path, f"depth scale {scale} units per metre in the recording's metadata is not positive")
    fmt = str(meta.color_format).upper()
    if "RGB" not in fmt and "BGR" not in fmt:
        raise InputError(path, f"colour stream format {fmt} is not RGB8 or BGR8")
    try:
        cam = Camera.from_open3d(meta.intrinsics)
    except InputError as exc:
        raise InputError(path, f"colour intrinsics in the recording's metadata: {exc.problem}") from None
    return cam, scale, "BGR" in fmt


def read_bag(path: str | os.PathLike, *, camera: Camera | None = None) -> FrameSequence:
    """Open a RealSense ``.bag`` as a :class:`~femtools.rgbd.frame.FrameSequence` (module docstring).

    Parameters
    ----------
    path : path-like
        The ``.bag`` file.
    camera : Camera, optional
        The colour camera, instead of the recording's metadata intrinsics (same image size).

    Returns
    -------
    FrameSequence
        Registered frames numbered from 0, depth in mm (NaN missing), timestamps in seconds of
        playback.

    Raises
    ------
    InputError
        Naming the file: not a bag Open3D can open (corrupt, truncated, a ROS 2 recording), no
        frames, metadata without a usable depth scale or colour format, a camera given of
        another size.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "RealSense recording not found")
    player = _Player(path)
    cam, scale, bgr = _metadata(path, player.open().metadata)
    if camera is not None:
        if (camera.width, camera.height) != (cam.width, cam.height):
            raise InputError(path, f"frames are {cam.width}x{cam.height} but the camera given is "
                                   f"{camera.width}x{camera.height}")
        cam = camera
    stamps = []
    while (got := player.read()) is not None:
        stamps.append(got[2])
    player.close()
    if not stamps:
        raise InputError(path, "holds no frames with colour and depth")

    def load(n: int) -> Frame:
        if player.reader is None or player.next > n:
            player.open()
        got = None
        while player.next <= n:
            got = player.read()
            if got is None:
                raise InputError(path, f"frame {n} could not be read back (the recording ended after "
                                       f"{player.next} frames)")
        color, raw, t = got
        rgb = (color[..., ::-1] if bgr else color)[..., :3].astype(np.float64) / 255.0
        raw = raw.reshape(raw.shape[:2])
        depth = np.where(raw == 0, np.nan, raw.astype(np.float64) * (1000.0 / scale))
        try:
            return Frame(rgb=rgb, depth=depth, color_camera=cam, depth_camera=cam, index=n, timestamp=t,
                         source=f"{path} (frame {n})", max_missing_landmarks=1.0)
        except InputError as exc:
            raise InputError(f"{path} (frame {n})", exc.problem) from None

    return FrameSequence(range(len(stamps)), load, source=path)
