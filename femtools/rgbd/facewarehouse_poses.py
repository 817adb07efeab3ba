"""FaceWarehouse ``TrainingPose`` Kinect captures (Cao et al. 2014): reader and writer.

Layout (the release has 150 testers with 20 poses each: the neutral face and 19 expressions)::

    root/Tester_<k>/TrainingPose/pose_<j>.poses    Kinect frames of pose j
    root/Tester_<k>/TrainingPose/pose_<j>.land     its 74 2-D landmarks

``pose_<j>.poses`` is a sequence of fixed-size records, little-endian, one per frame:

    int32            frame number
    640*480*3 uint8  RGB, row-major (h, w, 3)
    640*480 uint16   depth in mm, row-major (h, w), 0 = no measurement

so a file is ``n * (4 + 921600 + 614400)`` bytes; any other size is a truncated file. The
files carry no intrinsics: the Kinect v1 defaults (:meth:`Camera.kinect_v1`) are used unless
a camera is given, and depth is taken as registered to the colour camera (as the Kinect's
OpenNI registration delivers it).

``pose_<j>.land`` is text: one header line, then 74 lines ``x y`` (pixels; read as 0-based with
the origin at the top-left pixel centre, femtools' convention). The header is free text; when
it is a single integer it must be 74. A file may hold several such blocks, one per frame of
the ``.poses``; with a single block the landmarks annotate the first frame only.
"""

from __future__ import annotations

import os
import re
import struct
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import InputError
from ..geometry.camera import Camera
from .frame import Frame, FrameSequence
from .landmarks2d import MAX_MISSING_FRACTION, validate_landmarks

__all__ = ["WIDTH", "HEIGHT", "N_LANDMARKS", "record_bytes", "PosesFile", "read_poses", "write_poses",
           "read_land", "write_land", "list_training_poses"]

WIDTH, HEIGHT = 640, 480
N_LANDMARKS = 74
_POSE = re.compile(r"^pose_(\d+)\.poses$")


def record_bytes(width: int = WIDTH, height: int = HEIGHT) -> int:
    """Bytes per frame record: frame number + RGB + depth."""
    return 4 + width * height * 3 + width * height * 2


def read_land(path: str | os.PathLike, *, max_missing: float = MAX_MISSING_FRACTION) -> list[np.ndarray]:
    """Read a ``.land`` file: one (74, 2) float64 px array per block (header + 74 lines)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "landmark file not found")
    lines = [ln for ln in path.read_text(encoding="utf-8", errors="replace").splitlines() if ln.strip()]
    block = N_LANDMARKS + 1
    if not lines or len(lines) % block:
        n_pts = max(len(lines) - 1, 0)
        raise InputError(path, f"{n_pts} landmark lines after the header, the facewarehouse74 scheme has {N_LANDMARKS}"
                         if len(lines) < 2 * block else
                         f"{len(lines)} non-blank lines is not a whole number of blocks of 1 header + {N_LANDMARKS}")
    out = []
    for b in range(len(lines) // block):
        head = lines[b * block].strip()
        if re.fullmatch(r"\d+", head) and int(head) != N_LANDMARKS:
            raise InputError(path, f"header says {head} landmarks, the facewarehouse74 scheme has {N_LANDMARKS}")
        pts = []
        for i in range(1, block):
            ln = lines[b * block + i]
            try:
                x, y = (float(v) for v in ln.split())
            except ValueError:
                raise InputError(path, f"line {b * block + i + 1}: expected 'x y', got {ln.strip()[:40]!r}") from None
            pts.append((x, y))
        P, _ = validate_landmarks(np.array(pts), "facewarehouse74", source=path, max_missing=max_missing)
        out.append(P)
    return out


def write_land(path: str | os.PathLike, blocks: Iterable[np.ndarray]) -> Path:
    """Write one or more (74, 2) landmark sets as a ``.land`` file (header line "74"), atomically."""
    from ..atomic import write_text

    parts = []
    for P in blocks:
        P, _ = validate_landmarks(P, "facewarehouse74", source=path, max_missing=1.0)
        parts.append(f"{N_LANDMARKS}\n" + "".join(f"{x:.6f} {y:.6f}\n" for x, y in P))
    if not parts:
        raise InputError(path, "no landmarks to write")
    return write_text(path, "".join(parts))


class PosesFile(FrameSequence):
    """A lazy view of one ``.poses`` file; ``numbers`` are the frame numbers in its records."""

    def __init__(self, path: Path, offsets: dict[int, int], load, numbers):
        super().__init__(numbers, load, source=path)
        self.path = path
        self.offsets = offsets


def read_poses(path: str | os.PathLike, *, camera: Camera | None = None, land: str | os.PathLike | None = "auto",
               max_missing: float = MAX_MISSING_FRACTION) -> PosesFile:
    """Open a ``.poses`` file as a lazy sequence (only the frame numbers are read up front).

    Parameters
    ----------
    path : path-like
    camera : Camera, optional
        Colour (= depth) camera; default Kinect v1, 640x480. Its size sets the record size.
    land : path-like, "auto" or None
        The ``.land`` file; "auto" uses ``pose_<j>.land`` beside the file when present.
    max_missing : float
        Largest fraction of missing landmarks.

    Raises
    ------
    InputError
        Naming the file: a size that is not a whole number of records (truncated), frame
        numbers not increasing, a ``.land`` with more blocks than frames; on access, depth
        evidently not in mm.
    """
    path = Path(path)
    camera = camera or Camera.kinect_v1()
    w, h = camera.width, camera.height
    rec = record_bytes(w, h)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise InputError(path, "poses file not found") from None
    if size == 0 or size % rec:
        whole = size // rec
        raise InputError(path, f"truncated: {size} bytes is not a whole number of {w}x{h} frame records "
                               f"({rec} bytes each; {whole} complete, {size - whole * rec} bytes left over)")
    n = size // rec
    offsets: dict[int, int] = {}
    with open(path, "rb") as fh:
        for i in range(n):
            fh.seek(i * rec)
            (number,) = struct.unpack("<i", fh.read(4))
            if number in offsets:
                raise InputError(path, f"frame number {number} appears twice")
            offsets[number] = i * rec
    numbers = list(offsets)
    if numbers != sorted(numbers):
        raise InputError(path, "frame numbers in the records are not increasing")
    landmarks: dict[int, np.ndarray] = {}
    land_path = path.with_suffix(".land") if land == "auto" else (Path(land) if land is not None else None)
    if land_path is not None and (land != "auto" or land_path.is_file()):
        blocks = read_land(land_path, max_missing=max_missing)
        if len(blocks) not in (1, n):
            raise InputError(land_path, f"{len(blocks)} landmark blocks for {n} frames (expected 1 or {n})")
        landmarks = dict(zip(numbers, blocks))

    def load(number: int) -> Frame:
        with open(path, "rb") as fh:
            fh.seek(offsets[number] + 4)
            body = fh.read(rec - 4)
        if len(body) != rec - 4:
            raise InputError(path, f"truncated while reading frame {number}")
        rgb = np.frombuffer(body, dtype=np.uint8, count=w * h * 3).reshape(h, w, 3) / 255.0
        raw = np.frombuffer(body, dtype="<u2", count=w * h, offset=w * h * 3).reshape(h, w)
        depth = raw.astype(np.float64)
        depth[raw == 0] = np.nan
        L = landmarks.get(number)
        return Frame(rgb=rgb, depth=depth, color_camera=camera, depth_camera=camera, landmarks=L,
                     landmark_scheme="facewarehouse74" if L is not None else None, index=number,
                     source=f"{path} (frame {number})", max_missing_landmarks=max_missing)

    return PosesFile(path, offsets, load, numbers)


def write_poses(path: str | os.PathLike, frames: Iterable[Frame], *, land: bool = True) -> Path:
    """Write frames (registered, one camera) as a ``.poses`` file (+ ``.land``), atomically.

    With ``land=True`` and landmarks on the frames, ``pose_<j>.land`` is written next to it
    with one block per frame (all frames must then carry facewarehouse74 landmarks).
    """
    from ..atomic import atomic_path
    from .images import depth_to_uint16

    path = Path(path)
    blocks, camera, count = [], None, 0
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        for fr in frames:
            count += 1
            if not fr.is_registered:
                raise InputError(fr.source, "a .poses file holds registered depth: register_depth_to_color first")
            if camera is None:
                camera = fr.color_camera
            elif fr.color_camera != camera:
                raise InputError(fr.source, "all frames of a .poses file share one camera")
            u8 = np.clip(np.rint(fr.rgb * 255.0), 0, 255).astype(np.uint8)
            fh.write(struct.pack("<i", fr.index))
            fh.write(u8.tobytes())
            fh.write(depth_to_uint16(fr.depth, path).astype("<u2").tobytes())
            if fr.landmarks is not None:
                if fr.landmark_scheme != "facewarehouse74":
                    raise InputError(fr.source, f"landmarks are {fr.landmark_scheme}, a .land holds facewarehouse74")
                blocks.append(fr.landmarks)
        if camera is None:
            raise InputError(path, "no frames to write")
        if land and blocks and len(blocks) != count:
            raise InputError(path, f"{len(blocks)} of {count} frames carry landmarks; a .land needs all or none")
    if land and blocks:
        write_land(path.with_suffix(".land"), blocks)
    return path


def list_training_poses(root: str | os.PathLike) -> list[tuple[str, list[Path]]]:
    """``[(tester name, [pose_<j>.poses sorted by j])]`` for the testers under ``root`` (numeric order)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "FaceWarehouse folder not found")
    testers = []
    for t in root.iterdir():
        m = re.fullmatch(r"Tester_(\d+)", t.name)
        if m and (t / "TrainingPose").is_dir():
            poses = sorted((p for p in (t / "TrainingPose").iterdir() if _POSE.match(p.name)),
                           key=lambda p: int(_POSE.match(p.name).group(1)))
            testers.append((int(m.group(1)), t.name, poses))
    if not testers:
        raise InputError(root, "no Tester_<k>/TrainingPose folders")
    return [(name, poses) for _, name, poses in sorted(testers)]
