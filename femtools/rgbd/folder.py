"""The generic RGB-D folder: what most users have from their own sensor. Reader and writer.

Layout (frame numbers ``N`` are non-negative integers; the writer zero-pads them to 6 digits,
the reader accepts any number of digits; gaps are allowed)::

    root/
      intrinsics.json          colour camera: Open3D PinholeCameraIntrinsic JSON
                               {"width", "height", "intrinsic_matrix": 9 floats column-major}
      depth_intrinsics.json    optional: the depth camera, same layout; absent = the depth
                               images are registered to the colour camera (same intrinsics)
      depth_to_color.json      optional: {"R": [[3 rows]], "t": [x, y, z], "units": "mm"},
                               X_color = R X_depth + t; absent = identity
      color/N.png | N.jpg      8-bit colour (PNG or JPEG)
      depth/N.png              16-bit single-channel PNG, depth (Z) in mm, 0 = no measurement
      timestamps.csv           optional: header "frame,seconds", then one row per frame
      landmarks.csv | .json    optional: 2-D landmarks of the colour images, by frame number
                               (:mod:`femtools.rgbd.landmarks2d` CSV or JSON format)

Every colour image must have a depth image of the same frame number and vice versa. Files are
indexed when the folder is opened and read when a frame is accessed.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import InputError
from ..geometry.camera import Camera, Pose
from .frame import Frame, FrameSequence
from .landmarks2d import MAX_MISSING_FRACTION, LandmarkTrack, read_landmarks2d, single_image_problem, write_landmarks2d

__all__ = ["read_folder", "write_folder", "read_pose_json", "pose_json", "FOLDER_MARKER"]

FOLDER_MARKER = "intrinsics.json"
_COLOR = re.compile(r"^(\d+)\.(png|jpe?g)$", re.IGNORECASE)
_DEPTH = re.compile(r"^(\d+)\.png$", re.IGNORECASE)


def pose_json(pose: Pose) -> dict:
    """``depth_to_color.json`` content of ``pose``."""
    return {"R": pose.R.tolist(), "t": pose.t.tolist(), "units": "mm",
            "convention": "X_color = R X_depth + t"}


def read_pose_json(path: str | os.PathLike) -> Pose:
    """Read ``depth_to_color.json``."""
    from ..atomic import read_json

    doc = read_json(path)
    if not isinstance(doc, dict) or "R" not in doc or "t" not in doc:
        raise InputError(path, 'expected {"R": 3x3, "t": [x, y, z], "units": "mm"}')
    if doc.get("units", "mm") != "mm":
        raise InputError(path, f'units must be "mm", got {doc.get("units")!r}')
    try:
        return Pose(np.asarray(doc["R"], dtype=np.float64), np.asarray(doc["t"], dtype=np.float64))
    except (TypeError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise InputError(path, exc.problem) from None
        raise InputError(path, f"R and t must be numbers ({exc})") from None


def _index(directory: Path, pattern: re.Pattern, what: str) -> dict[int, Path]:
    if not directory.is_dir():
        raise InputError(directory, f"missing {what} folder")
    out: dict[int, Path] = {}
    for p in directory.iterdir():
        m = pattern.match(p.name)
        if not m:
            continue
        n = int(m.group(1))
        if n in out:
            raise InputError(directory, f"frame {n} appears twice ({out[n].name}, {p.name})")
        out[n] = p
    return out


def _read_timestamps(path: Path) -> dict[int, float]:
    lines = [ln.strip() for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
    if not lines or lines[0].replace(" ", "") != "frame,seconds":
        raise InputError(path, "timestamps.csv must start with the header 'frame,seconds'")
    out = {}
    for k, ln in enumerate(lines[1:], start=2):
        try:
            f, s = ln.split(",")
            out[int(f)] = float(s)
        except ValueError:
            raise InputError(path, f"line {k}: expected 'frame,seconds', got {ln!r}") from None
    return out


def read_folder(root: str | os.PathLike, *, landmarks: str | os.PathLike | None = None,
                scheme: str | None = None, max_missing: float = MAX_MISSING_FRACTION) -> FrameSequence:
    """Open a generic RGB-D folder as a lazy :class:`~femtools.rgbd.frame.FrameSequence`.

    Parameters
    ----------
    root : path-like
        The folder (layout in the module docstring).
    landmarks : path-like or LandmarkTrack, optional
        A landmark file (or one already read) to use instead of ``root/landmarks.csv|json``. One
        image's landmarks (a ``.pts`` file) are refused for a folder of more than one frame.
    scheme : str, optional
        Landmark scheme; by default from the file or its point count.
    max_missing : float
        Largest fraction of missing landmarks per frame.

    Raises
    ------
    InputError
        Naming the file: missing ``intrinsics.json`` or image folders, colour without depth (or
        the reverse), a first frame whose size disagrees with the intrinsics; on access, any
        bad frame (see :class:`~femtools.rgbd.frame.Frame`).
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "frame folder not found")
    color_camera = Camera.read(root / "intrinsics.json")
    di = root / "depth_intrinsics.json"
    depth_camera = Camera.read(di) if di.is_file() else color_camera
    dc = root / "depth_to_color.json"
    depth_to_color = read_pose_json(dc) if dc.is_file() else Pose.identity()
    colors = _index(root / "color", _COLOR, "color")
    depths = _index(root / "depth", _DEPTH, "depth")
    if not colors:
        raise InputError(root / "color", "no frames (expected files named like 000000.png)")
    for a, b, name_a, name_b in ((colors, depths, "colour", "depth"), (depths, colors, "depth", "colour")):
        extra = sorted(set(a) - set(b))
        if extra:
            raise InputError(root, f"frame {extra[0]} has a {name_a} image but no {name_b} image"
                                   + (f" ({len(extra)} frames so)" if len(extra) > 1 else ""))
    numbers = sorted(colors)
    ts_path = root / "timestamps.csv"
    timestamps = _read_timestamps(ts_path) if ts_path.is_file() else {}
    track = None
    if isinstance(landmarks, LandmarkTrack):
        track = landmarks
    elif landmarks is not None:
        track = read_landmarks2d(landmarks, scheme=scheme, max_missing=max_missing)
    else:
        for name in ("landmarks.csv", "landmarks.json"):
            if (root / name).is_file():
                track = read_landmarks2d(root / name, scheme=scheme, max_missing=max_missing)
                break
    if track is not None and track.single and len(numbers) > 1:
        raise InputError(track.source, single_image_problem(root, len(numbers)))

    from .images import image_size, read_color, read_depth_png

    def check_size(path: Path, cam: Camera, what: str) -> None:
        w, h = image_size(path)
        if (w, h) != (cam.width, cam.height):
            intr = "intrinsics.json" if cam is color_camera else "depth_intrinsics.json"
            raise InputError(path, f"{what} image is {w}x{h} but {intr} says {cam.width}x{cam.height}")

    def check_files(n: int) -> None:
        cpath, dpath = colors[n], depths[n]
        if depth_camera is color_camera:
            (wc, hc), (wd, hd) = image_size(cpath), image_size(dpath)
            if (wc, hc) != (wd, hd):
                raise InputError(dpath, f"RGB and depth of different sizes: {cpath.name} is {wc}x{hc}, depth "
                                        f"{wd}x{hd} (no depth_intrinsics.json, so depth must be registered to colour)")
        check_size(cpath, color_camera, "colour")
        check_size(dpath, depth_camera, "depth")

    def load(n: int) -> Frame:
        cpath, dpath = colors[n], depths[n]
        check_files(n)
        rgb = read_color(cpath)
        depth = read_depth_png(dpath)
        L = track.for_frame(n) if track is not None else None
        try:
            return Frame(rgb=rgb, depth=depth, color_camera=color_camera, depth_camera=depth_camera,
                         depth_to_color=depth_to_color, landmarks=L, landmark_scheme=track.scheme if L is not None
                         else None, landmark_contour=track.contour if L is not None else None, index=n,
                         timestamp=timestamps.get(n), source=str(dpath), max_missing_landmarks=max_missing)
        except InputError as exc:
            # Frame names one source; point at the file the problem is in
            problem = exc.problem.lower()
            if "landmark" in problem and track is not None:
                raise InputError(f"{track.source} (frame {n})", exc.problem) from None
            raise InputError(cpath if problem.startswith("rgb") else dpath, exc.problem) from None

    # the first frame's headers are checked now, so a wrong intrinsics file fails at open
    check_files(numbers[0])
    return FrameSequence(numbers, load, source=root)


def write_folder(root: str | os.PathLike, frames: Iterable[Frame], *, color_format: str = "png",
                 landmarks_format: str = "csv") -> Path:
    """Write frames in the generic folder layout, atomically (all or nothing).

    Parameters
    ----------
    root : path-like
        Output folder; an existing one is replaced only if it is a frame folder (has
        ``intrinsics.json``) or empty.
    frames : iterable of Frame
        All with the same cameras and depth-to-colour transform; distinct frame numbers.
    color_format : {"png", "jpg"}
    landmarks_format : {"csv", "json"}

    Returns
    -------
    Path
        ``root``.
    """
    from ..atomic import atomic_directory, check_replaceable, write_json, write_text
    from .images import write_color, write_depth_png

    if color_format not in ("png", "jpg"):
        raise InputError(root, f"color_format must be png or jpg, got {color_format!r}")
    if landmarks_format not in ("csv", "json"):
        raise InputError(root, f"landmarks_format must be csv or json, got {landmarks_format!r}")
    root = check_replaceable(root, FOLDER_MARKER, "frame folder", kind="frame-folder", record=FOLDER_MARKER)
    first = None
    seen: set[int] = set()
    lm_frames, lm_points, stamps = [], [], []
    scheme = contour = None
    with atomic_directory(root, kind="frame-folder", what="frame folder", record=FOLDER_MARKER) as tmp:
        (tmp / "color").mkdir()
        (tmp / "depth").mkdir()
        for fr in frames:
            if first is None:
                first = fr
                write_json(tmp / "intrinsics.json", fr.color_camera.to_json())
                if fr.depth_camera != fr.color_camera:
                    write_json(tmp / "depth_intrinsics.json", fr.depth_camera.to_json())
                if not fr.is_registered:
                    write_json(tmp / "depth_to_color.json", pose_json(fr.depth_to_color))
            elif (fr.color_camera != first.color_camera or fr.depth_camera != first.depth_camera
                  or not np.allclose(fr.depth_to_color.matrix, first.depth_to_color.matrix)):
                raise InputError(fr.source, f"frame {fr.index}: cameras differ from frame {first.index}'s; "
                                            "one folder holds one camera set-up")
            if fr.index in seen:
                raise InputError(fr.source, f"frame number {fr.index} given twice")
            seen.add(fr.index)
            write_color(tmp / "color" / f"{fr.index:06d}.{color_format}", fr.rgb)
            write_depth_png(tmp / "depth" / f"{fr.index:06d}.png", fr.depth)
            if fr.landmarks is not None:
                if scheme is not None and fr.landmark_scheme != scheme:
                    raise InputError(fr.source, f"frame {fr.index}: landmark scheme {fr.landmark_scheme} "
                                                f"differs from {scheme}")
                scheme = fr.landmark_scheme
                contour = contour or fr.landmark_contour
                lm_frames.append(fr.index)
                lm_points.append(fr.landmarks)
            if fr.timestamp is not None:
                stamps.append((fr.index, fr.timestamp))
        if first is None:
            raise InputError(root, "no frames to write")
        if lm_frames:
            track = LandmarkTrack(frames=np.array(lm_frames), points=np.stack(lm_points), scheme=scheme,
                                  source=str(root), contour=contour)
            write_landmarks2d(tmp / f"landmarks.{landmarks_format}", track)
        if stamps:
            write_text(tmp / "timestamps.csv",
                       "frame,seconds\n" + "".join(f"{f},{s!r}\n" for f, s in sorted(stamps)))
    return root
