"""Biwi Kinect Head Pose Database (Fanelli et al., IJCV 2013): reader and writer.

Layout of the release (24 sequences of 640x480 Kinect v1 frames, about 15,700 in all)::

    hpdb/
      NN/                          one sequence folder per recording (01 .. 24)
        depth.cal  rgb.cal         calibration of the depth and the colour camera
        frame_NNNNN_rgb.png        colour (JPEG copies named frame_NNNNN_rgb.jpg are accepted)
        frame_NNNNN_depth.bin      run-length compressed depth, below
        frame_NNNNN_pose.txt       ground-truth head pose
      NN.obj                       the subject's head template (not read here)

Frame numbers have 5 digits and gaps (dropped frames); the first is usually not 0.

``frame_NNNNN_depth.bin`` (little-endian): ``int32 width, int32 height``, then pairs
``int32 n_empty, int32 n_full`` each followed by ``n_full`` ``int16`` depths in mm, until
``width * height`` pixels are filled in row-major order. Empty pixels are "no measurement"
(NaN here). The file must end exactly after the last pair.

``depth.cal`` / ``rgb.cal`` (text, one block per line group, blocks separated by a blank
line): lines 1-3 the 3x3 intrinsic matrix, line 5 the distortion coefficients, lines 7-9 a
rotation ``R``, line 11 a translation ``t`` in mm. femtools reads ``(R, t)`` as the camera's
extrinsics, ``X_camera = R X_reference + t``, with the depth camera as reference (its ``.cal``
has ``R = I, t = 0`` in the release), so ``depth_to_color = (R_rgb, t_rgb) o (R_depth,
t_depth)^-1``. Distortion is recorded in :attr:`BiwiSequence.calibration` but not applied
(femtools cameras are distortion-free; the release's coefficients are 0).

``frame_NNNNN_pose.txt``: three lines, the rows of the head rotation matrix; a blank line; the
head centre in mm (depth-camera coordinates). Returned as written by
:meth:`BiwiSequence.head_pose` (ground truth for head-pose evaluation). The rotation takes the
*head frame* to the depth camera, and the head frame is the identity for a face looking into the
camera (Biwi's evaluation reads ``pitch = atan2(M21, M22)`` etc. of ``M = R^T`` and gets 0 there).
femtools' model frame faces +z with y up, so a frontal face's model-to-camera rotation is
:data:`femtools.conventions.MODEL_TO_CAMERA_FACING` and the head rotation of a model pose ``R``
is ``R @ MODEL_FROM_HEAD`` (its inverse).

The release is for non-commercial research and education use only.
"""

from __future__ import annotations

import os
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from ..conventions import MODEL_TO_CAMERA_FACING
from ..errors import InputError
from ..geometry.camera import Camera, Pose, nearest_rotation
from .frame import Frame, FrameSequence

__all__ = ["BiwiCalibration", "BiwiHeadPose", "BiwiSequence", "read_biwi", "list_biwi_sequences", "read_cal",
           "write_cal", "read_depth_bin", "read_depth_bin_header", "encode_depth_bin", "write_depth_bin",
           "read_head_pose", "write_head_pose", "write_biwi", "MODEL_FROM_HEAD"]

#: Biwi's head frame in femtools' model axes (module docstring): head rotation = R_model @ this; the
#: inverse of femtools' frontal model-to-camera rotation, so a face looking into the camera has I.
MODEL_FROM_HEAD = MODEL_TO_CAMERA_FACING.T

_FRAME = re.compile(r"^frame_(\d+)_(rgb\.png|rgb\.jpe?g|depth\.bin|pose\.txt)$", re.IGNORECASE)


@dataclass(frozen=True, eq=False)
class BiwiCalibration:
    """One ``.cal`` file: intrinsic matrix, distortion, extrinsics ``X_cam = R X_ref + t`` (mm)."""

    K: np.ndarray
    distortion: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @property
    def extrinsics(self) -> Pose:
        return Pose(self.R, self.t)


@dataclass(frozen=True, eq=False)
class BiwiHeadPose:
    """Ground-truth head pose of one frame, as written in ``frame_NNNNN_pose.txt``.

    Attributes
    ----------
    rotation : (3, 3) float64
        The three rows of the file.
    center : (3,) float64, mm
        Head centre.
    """

    rotation: np.ndarray
    center: np.ndarray


def _numbers(line: str, path: Path, line_no: int, count: int | None) -> list[float]:
    try:
        vals = [float(x) for x in line.split()]
    except ValueError:
        raise InputError(path, f"line {line_no}: not numbers ({line.strip()[:60]!r})") from None
    if count is not None and len(vals) != count:
        raise InputError(path, f"line {line_no}: expected {count} numbers, got {len(vals)}")
    return vals


def read_cal(path: str | os.PathLike) -> BiwiCalibration:
    """Parse a Biwi ``.cal`` file (layout in the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "calibration file missing (every Biwi sequence has depth.cal and rgb.cal)")
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    if len(lines) < 11:
        raise InputError(path, f"truncated calibration: {len(lines)} lines, expected 11")
    for k in (3, 5, 9):
        if lines[k].strip():
            raise InputError(path, f"line {k + 1} must be blank (blocks are separated by blank lines)")
    K = np.array([_numbers(lines[i], path, i + 1, 3) for i in range(3)])
    dist = np.array(_numbers(lines[4], path, 5, None))
    R = np.array([_numbers(lines[i], path, i + 1, 3) for i in range(6, 9)])
    t = np.array(_numbers(lines[10], path, 11, 3))
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > 1e-3 or np.linalg.det(R) <= 0:
        raise InputError(path, f"lines 7-9 are not a rotation (|R^T R - I| = {err:.2g})")
    # text rotations carry ~6 digits; restore exact orthonormality
    return BiwiCalibration(K=K, distortion=dist, R=nearest_rotation(R), t=t)


def write_cal(path: str | os.PathLike, K: np.ndarray, R: np.ndarray | None = None, t: np.ndarray | None = None,
              distortion: np.ndarray | None = None) -> Path:
    """Write a ``.cal`` file, atomically."""
    from ..atomic import write_text

    R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    t = np.zeros(3) if t is None else np.asarray(t, dtype=np.float64)
    dist = np.zeros(4) if distortion is None else np.asarray(distortion, dtype=np.float64)

    def row(v) -> str:
        return " ".join(f"{float(x):.10g}" for x in v)

    blocks = ["\n".join(row(r) for r in np.asarray(K, dtype=np.float64)), row(dist), "\n".join(row(r) for r in R), row(t)]
    return write_text(path, "\n\n".join(blocks) + "\n")


def read_depth_bin_header(path: str | os.PathLike) -> tuple[int, int]:
    """``(width, height)`` from the first 8 bytes of a ``.bin``."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except FileNotFoundError:
        raise InputError(path, "depth file not found") from None
    if len(head) < 8:
        raise InputError(path, f"truncated depth file: {len(head)} bytes, the header alone is 8")
    w, h = struct.unpack("<ii", head)
    if w <= 0 or h <= 0 or w * h > 1 << 26:
        raise InputError(path, f"implausible depth image size {w}x{h} in the header")
    return w, h


def read_depth_bin(path: str | os.PathLike) -> np.ndarray:
    """Decode ``frame_NNNNN_depth.bin``: (h, w) float64 mm, NaN where empty.

    Raises
    ------
    InputError
        Truncated file, a run past the image end, negative counts or depths, trailing bytes.
    """
    path = Path(path)
    w, h = read_depth_bin_header(path)
    data = path.read_bytes()
    n, p, off, size = w * h, 0, 8, len(data)
    out = np.zeros(n, dtype=np.int16)
    # sequential by nature: each pair's length says where the next starts (a few thousand runs)
    while p < n:
        if off + 8 > size:
            raise InputError(path, f"truncated depth file: {p} of {n} pixels ({w}x{h}) decoded when the data ended")
        empty, full = struct.unpack_from("<ii", data, off)
        off += 8
        if empty < 0 or full < 0 or p + empty + full > n:
            raise InputError(path, f"corrupt run at byte {off - 8}: {empty} empty + {full} full pixels "
                                   f"overrun the {n}-pixel image")
        p += empty
        if off + 2 * full > size:
            raise InputError(path, f"truncated depth file: a run of {full} depths needs {2 * full} bytes, "
                                   f"{size - off} left")
        out[p : p + full] = np.frombuffer(data, dtype="<i2", count=full, offset=off)
        off += 2 * full
        p += full
    if off != size:
        raise InputError(path, f"{size - off} trailing bytes after the {w}x{h} depth image")
    if (out < 0).any():
        raise InputError(path, "negative depth values")
    depth = out.astype(np.float64).reshape(h, w)
    depth[depth == 0] = np.nan
    return depth


def encode_depth_bin(depth: np.ndarray, path: str | os.PathLike = "depth") -> bytes:
    """Encode (h, w) float mm (NaN missing) in the ``.bin`` run-length format."""
    from .images import depth_to_uint16

    vals = depth_to_uint16(depth, path, limit=32767).astype("<i2")
    h, w = vals.shape
    flat = vals.reshape(-1)
    full = flat > 0
    edges = np.flatnonzero(np.diff(full.astype(np.int8))) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [flat.size]])
    parts = [struct.pack("<ii", w, h)]
    empty = 0
    for a, b in zip(starts, stops):
        if not full[a]:
            empty = b - a
            continue
        parts += [struct.pack("<ii", empty, b - a), flat[a:b].tobytes()]
        empty = 0
    if empty or not full.any():
        parts.append(struct.pack("<ii", empty, 0))
    return b"".join(parts)


def write_depth_bin(path: str | os.PathLike, depth: np.ndarray) -> Path:
    """Write a ``.bin`` depth file, atomically."""
    from ..atomic import write_bytes

    return write_bytes(path, encode_depth_bin(depth, path))


def read_head_pose(path: str | os.PathLike) -> BiwiHeadPose:
    """Parse ``frame_NNNNN_pose.txt``: 3 rotation rows, a blank line, the head centre (mm)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "pose file not found")
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    if len(lines) < 5:
        raise InputError(path, f"truncated pose file: {len(lines)} lines, expected 5")
    if lines[3].strip():
        raise InputError(path, "line 4 must be blank")
    R = np.array([_numbers(lines[i], path, i + 1, 3) for i in range(3)])
    c = np.array(_numbers(lines[4], path, 5, 3))
    return BiwiHeadPose(rotation=R, center=c)


def write_head_pose(path: str | os.PathLike, rotation: np.ndarray, center: np.ndarray) -> Path:
    """Write ``frame_NNNNN_pose.txt``, atomically."""
    from ..atomic import write_text

    R = np.asarray(rotation, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)
    rows = [" ".join(f"{x:.10g}" for x in r) for r in R]
    return write_text(path, "\n".join(rows) + "\n\n" + " ".join(f"{x:.10g}" for x in c) + "\n")


def _check_principal_point(cam_K: np.ndarray, w: int, h: int, cal: Path, image: Path) -> None:
    cx, cy = cam_K[0, 2], cam_K[1, 2]
    # a principal point far from the image centre means the image is not the size the
    # calibration was made for (e.g. a 320x240 image with 640x480 intrinsics)
    if abs(cx - (w - 1) / 2) > w / 4 or abs(cy - (h - 1) / 2) > h / 4:
        raise InputError(image, f"frame size {w}x{h} disagrees with the intrinsics in {cal.name} "
                                f"(principal point {cx:g}, {cy:g})")


class BiwiSequence(FrameSequence):
    """A lazy Biwi sequence; frames carry the colour and the (unregistered) depth camera.

    Attributes
    ----------
    calibration : dict
        ``{"depth": BiwiCalibration, "rgb": BiwiCalibration}``.
    """

    def __init__(self, numbers, load, *, source, poses: Mapping[int, Path], calibration: dict):
        super().__init__(numbers, load, source=source)
        self._poses = dict(poses)
        self.calibration = calibration

    def head_pose_path(self, number: int) -> Path | None:
        """The ``frame_NNNNN_pose.txt`` of frame ``number``, or None."""
        return self._poses.get(int(number))

    def head_pose(self, number: int) -> BiwiHeadPose | None:
        """Ground-truth head pose of frame ``number`` (None when the frame has no pose file)."""
        p = self._poses.get(int(number))
        return read_head_pose(p) if p is not None else None


def list_biwi_sequences(root: str | os.PathLike) -> list[Path]:
    """Sequence folders under ``root`` (an ``hpdb`` folder, its parent, or one sequence)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "Biwi folder not found")
    if (root / "hpdb").is_dir():
        root = root / "hpdb"
    if any(_FRAME.match(p.name) for p in root.iterdir()):
        return [root]
    seqs = sorted(p for p in root.iterdir() if p.is_dir() and any(_FRAME.match(q.name) for q in p.iterdir()))
    if not seqs:
        raise InputError(root, "no Biwi sequence (no frame_NNNNN_* files here or in a subfolder)")
    return seqs


def read_biwi(sequence: str | os.PathLike) -> BiwiSequence:
    """Open one Biwi sequence folder (``hpdb/NN``) as a lazy :class:`BiwiSequence`.

    Raises
    ------
    InputError
        Naming the file: a missing or malformed ``.cal``, colour without depth or the reverse,
        a frame whose size disagrees with the intrinsics; on access, a truncated or corrupt
        ``.bin``, RGB and depth of different sizes, depth evidently not in mm.
    """
    seq = Path(sequence)
    if not seq.is_dir():
        raise InputError(seq, "Biwi sequence folder not found")
    cal_d, cal_c = read_cal(seq / "depth.cal"), read_cal(seq / "rgb.cal")
    files: dict[str, dict[int, Path]] = {"rgb": {}, "depth": {}, "pose": {}}
    for p in seq.iterdir():
        m = _FRAME.match(p.name)
        if m:
            kind = m.group(2).split(".")[0].split("_")[0].lower()
            n = int(m.group(1))
            if n in files[kind]:
                raise InputError(seq, f"frame {n} has two {kind} files")
            files[kind][n] = p
    rgb, dep = files["rgb"], files["depth"]
    if not rgb and not dep:
        raise InputError(seq, "no frame_NNNNN_rgb.png / frame_NNNNN_depth.bin files")
    for a, b, na, nb in ((rgb, dep, "colour image", "depth.bin"), (dep, rgb, "depth.bin", "colour image")):
        extra = sorted(set(a) - set(b))
        if extra:
            raise InputError(seq, f"frame {extra[0]:05d} has a {na} but no {nb}")
    numbers = sorted(rgb)

    from .images import image_size, read_color

    first = numbers[0]
    wd, hd = read_depth_bin_header(dep[first])
    wc, hc = image_size(rgb[first])
    _check_principal_point(cal_d.K, wd, hd, seq / "depth.cal", dep[first])
    _check_principal_point(cal_c.K, wc, hc, seq / "rgb.cal", rgb[first])
    depth_camera = Camera.from_K(cal_d.K, wd, hd, source=str(seq / "depth.cal"))
    color_camera = Camera.from_K(cal_c.K, wc, hc, source=str(seq / "rgb.cal"))
    depth_to_color = cal_c.extrinsics.compose(cal_d.extrinsics.inverse())

    def load(n: int) -> Frame:
        if read_depth_bin_header(dep[n]) != (wd, hd):
            w, h = read_depth_bin_header(dep[n])
            raise InputError(dep[n], f"depth is {w}x{h}, the sequence's first frame is {wd}x{hd}")
        if image_size(rgb[n]) != (wc, hc):
            w, h = image_size(rgb[n])
            raise InputError(rgb[n], f"RGB is {w}x{h} but the depth is {wd}x{hd} and the sequence's first "
                                     f"colour frame {wc}x{hc}")
        depth = read_depth_bin(dep[n])
        image = read_color(rgb[n])
        try:
            return Frame(rgb=image, depth=depth, color_camera=color_camera, depth_camera=depth_camera,
                         depth_to_color=depth_to_color, index=n, source=str(dep[n]))
        except InputError as exc:
            raise InputError(rgb[n] if exc.problem.lower().startswith("rgb") else dep[n], exc.problem) from None

    return BiwiSequence(numbers, load, source=seq, poses=files["pose"],
                        calibration={"depth": cal_d, "rgb": cal_c})


def write_biwi(sequence: str | os.PathLike, frames: Iterable[Frame], *,
               head_poses: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None) -> Path:
    """Write frames as one Biwi sequence folder, atomically (all or nothing).

    Parameters
    ----------
    sequence : path-like
        The sequence folder (``.../hpdb/NN``); an existing one is replaced only if it holds a
        ``depth.cal`` (an earlier Biwi output) or is empty.
    frames : iterable of Frame
        Same cameras for all; depth below 32768 mm (int16).
    head_poses : mapping, optional
        Frame number -> ``(rotation (3, 3), center (3,) mm)`` written to ``frame_NNNNN_pose.txt``.

    Notes
    -----
    ``depth.cal`` gets the depth intrinsics with ``R = I, t = 0``; ``rgb.cal`` the colour
    intrinsics with ``(R, t) = depth_to_color``; distortion is written as four zeros.
    """
    from ..atomic import HIDDEN_RECORD, atomic_directory, check_replaceable
    from .images import write_color

    seq = check_replaceable(sequence, "depth.cal", "Biwi sequence", kind="biwi", record=HIDDEN_RECORD)
    first = None
    seen: set[int] = set()
    with atomic_directory(seq, kind="biwi", what="Biwi sequence", record=HIDDEN_RECORD) as tmp:
        for fr in frames:
            if first is None:
                first = fr
                write_cal(tmp / "depth.cal", fr.depth_camera.K)
                write_cal(tmp / "rgb.cal", fr.color_camera.K, fr.depth_to_color.R, fr.depth_to_color.t)
            elif (fr.color_camera != first.color_camera or fr.depth_camera != first.depth_camera
                  or not np.allclose(fr.depth_to_color.matrix, first.depth_to_color.matrix)):
                raise InputError(fr.source, f"frame {fr.index}: cameras differ from frame {first.index}'s")
            if fr.index in seen or not 0 <= fr.index <= 99999:
                raise InputError(fr.source, f"frame number {fr.index} repeated or not 5 digits")
            seen.add(fr.index)
            stem = f"frame_{fr.index:05d}"
            write_color(tmp / f"{stem}_rgb.png", fr.rgb)
            write_depth_bin(tmp / f"{stem}_depth.bin", fr.depth)
            if head_poses is not None and fr.index in head_poses:
                R, c = head_poses[fr.index]
                write_head_pose(tmp / f"{stem}_pose.txt", R, c)
        if first is None:
            raise InputError(seq, "no frames to write")
    return seq
