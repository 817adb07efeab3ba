"""How ``femtools synth-frames`` writes each sequence's frames (``--format``).

- ``folder``: the generic RGB-D folder (:func:`femtools.rgbd.folder.write_folder`), PNG colour,
  depth in the depth camera: ``OUT/seq_000/``;
- ``jpeg``: the same folder with JPEG colour (quality 95);
- ``tum``: the TUM RGB-D layout (:func:`femtools.rgbd.tum.write_tum`): depth registered to the
  colour camera at 5000 per metre, ``camera.json`` and ``landmarks.csv`` beside ``rgb.txt``:
  ``OUT/seq_000/``;
- ``mp4``: the colour frames as an H.264 MP4 at the sequence's frame rate (PyAV; no depth),
  with its landmarks and colour camera beside it: ``OUT/seq_000.mp4``,
  ``OUT/seq_000.landmarks.csv``, ``OUT/seq_000.intrinsics.json`` (Open3D JSON).

:func:`frames_path` names what a sequence is written as; the truth does not change with the
format.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import InputError
from .frame import Frame

__all__ = ["FORMATS", "frames_path", "write_sequence", "write_mp4", "mp4_sidecars"]

#: the ``--format`` values
FORMATS = ("folder", "jpeg", "mp4", "tum")


def frames_path(name: str, fmt: str) -> str:
    """What sequence ``name`` (``seq_000``) is written as, relative to OUT."""
    return f"{name}.mp4" if fmt == "mp4" else name


def mp4_sidecars(video: str | os.PathLike) -> dict[str, Path]:
    """``{"landmarks": ..., "intrinsics": ...}`` files beside an MP4 written by :func:`write_mp4`."""
    v = Path(video)
    stem = v.with_suffix("")
    return {"landmarks": Path(f"{stem}.landmarks.csv"), "intrinsics": Path(f"{stem}.intrinsics.json")}


def _u8(rgb: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def write_mp4(path: str | os.PathLike, frames: Iterable[Frame], *, fps: float, crf: int = 10) -> Path:
    """Write the colour images of ``frames`` as an H.264 MP4, and its sidecars, atomically.

    Parameters
    ----------
    path : path-like
        The ``.mp4``; :func:`mp4_sidecars` names the landmarks (by frame position 0..n-1, the
        frame numbers of a video) and the colour camera written beside it.
    frames : iterable of Frame
        One colour camera; the depth is dropped.
    fps : float
        Frame rate (frame ``i`` is shown at ``i / fps`` s).
    crf : int
        x264's constant rate factor (0 lossless, 23 its default): low, so that the colour
        the fit sees is close to the frames'.

    Returns
    -------
    Path
        ``path``.
    """
    import av

    from ..atomic import atomic_path, write_json
    from .landmarks2d import LandmarkTrack, write_landmarks2d

    path = Path(path)
    lm_frames, lm_points, scheme, contour, first = [], [], None, None, None
    with atomic_path(path) as tmp:
        with av.open(str(tmp), mode="w", format="mp4") as box:
            stream = None
            for i, fr in enumerate(frames):
                if first is None:
                    first = fr
                    stream = box.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
                    stream.width, stream.height = fr.color_camera.width, fr.color_camera.height
                    even = stream.width % 2 == 0 and stream.height % 2 == 0
                    # 4:2:0 needs even sizes; 4:4:4 (any size) is decoded by FFmpeg, not by every player
                    stream.pix_fmt = "yuv420p" if even else "yuv444p"
                    stream.options = {"crf": str(int(crf))}
                elif fr.color_camera != first.color_camera:
                    raise InputError(fr.source, f"frame {fr.index}: camera differs from frame {first.index}'s")
                vf = av.VideoFrame.from_ndarray(_u8(fr.rgb), format="rgb24")
                vf.pts = i
                for packet in stream.encode(vf):
                    box.mux(packet)
                if fr.landmarks is not None:
                    scheme, contour = fr.landmark_scheme, fr.landmark_contour
                    lm_frames.append(i)
                    lm_points.append(fr.landmarks)
            if first is None:
                raise InputError(path, "no frames to write")
            for packet in stream.encode():
                box.mux(packet)
    side = mp4_sidecars(path)
    write_json(side["intrinsics"], first.color_camera.to_json())
    if lm_frames:
        write_landmarks2d(side["landmarks"], LandmarkTrack(frames=np.array(lm_frames), points=np.stack(lm_points),
                                                           scheme=scheme, source=str(path), contour=contour))
    return path


def write_sequence(root: Path, name: str, frames: Iterable[Frame], fmt: str, *, fps: float) -> Path:
    """Write one sequence's ``frames`` into ``root`` (the stage's temporary folder) as ``fmt``."""
    if fmt in ("folder", "jpeg"):
        from .folder import write_folder

        return write_folder(root / name, frames, color_format="jpg" if fmt == "jpeg" else "png")
    if fmt == "tum":
        from .tum import write_tum

        return write_tum(root / name, frames, fps=fps)
    if fmt == "mp4":
        return write_mp4(root / frames_path(name, fmt), frames, fps=fps)
    raise InputError(root, f"unknown frame format {fmt!r}; one of {', '.join(FORMATS)}")
