"""Optional 68-point landmark detector: dlib's HOG face detector and shape predictor.

Install with ``pip install femtools[detect]`` (``dlib-bin`` and ``face-recognition-models``,
which ships ``shape_predictor_68_face_landmarks.dat``). The predictor was trained on the iBUG
300-W data, whose licence excludes commercial use: **the model may not be used in a
commercial product** (the package itself is MIT-licensed; the trained model is not free for
commercial use). Fitting never needs the detector: it reads landmark files
(:mod:`femtools.rgbd.landmarks2d`) made by any tool.

Output points are iBUG-68 in femtools' pixel convention (centre of pixel (0, 0) at (0, 0)),
which is dlib's: its part coordinates are 0-based pixel indices.
"""

from __future__ import annotations

import importlib.util
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FemtoolsError, InputError

__all__ = ["DetectorNotInstalledError", "LandmarkDetector", "detect_landmarks", "detect_folder", "DetectResult",
           "INSTALL_HINT", "predictor_path"]

INSTALL_HINT = "pip install 'femtools[detect]'   (dlib-bin + face-recognition-models)"
_IMAGE = re.compile(r"\.(png|jpe?g)$", re.IGNORECASE)


class DetectorNotInstalledError(FemtoolsError, ImportError):
    """The optional detector extra is not installed; the message says how to install it."""


def predictor_path() -> Path:
    """Path of ``shape_predictor_68_face_landmarks.dat`` from face-recognition-models.

    Found through the package's location rather than by importing it: its ``__init__`` uses
    ``pkg_resources``, which recent setuptools no longer ship.
    """
    spec = importlib.util.find_spec("face_recognition_models")
    if spec is None or not spec.submodule_search_locations:
        raise DetectorNotInstalledError(f"the landmark predictor (face-recognition-models) is not installed: {INSTALL_HINT}")
    for base in spec.submodule_search_locations:
        p = Path(base) / "models" / "shape_predictor_68_face_landmarks.dat"
        if p.is_file():
            return p
    raise DetectorNotInstalledError(f"face-recognition-models has no shape_predictor_68_face_landmarks.dat; "
                                    f"reinstall: {INSTALL_HINT}")


def _dlib():
    try:
        import dlib
    except ImportError:
        raise DetectorNotInstalledError(f"the landmark detector needs dlib: {INSTALL_HINT}") from None
    return dlib


def _to_uint8(rgb, source) -> np.ndarray:
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(source, f"expected an (h, w, 3) RGB image, got shape {a.shape}")
    if np.issubdtype(a.dtype, np.floating):
        if not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
            raise InputError(source, "float RGB must be finite and in [0, 1]")
        a = np.rint(a * 255.0).astype(np.uint8)
    elif a.dtype != np.uint8:
        raise InputError(source, f"RGB must be float [0, 1] or uint8, got {a.dtype}")
    return np.ascontiguousarray(a)


class LandmarkDetector:
    """dlib's frontal face detector and 68-point predictor, loaded once (slow to load), reused.

    Parameters
    ----------
    upsample : int
        Times the image is upsampled before face detection (finds smaller faces; slower).
    """

    def __init__(self, *, upsample: int = 1):
        dlib = _dlib()
        self._detector = dlib.get_frontal_face_detector()
        self._predictor = dlib.shape_predictor(str(predictor_path()))
        self._rect = dlib.rectangle
        self.upsample = int(upsample)

    def __call__(self, rgb, *, source: str | os.PathLike = "image") -> np.ndarray | None:
        """(68, 2) float64 px for the largest face in ``rgb``, or None when no face is found.

        Parameters
        ----------
        rgb : (h, w, 3) float in [0, 1] or uint8
        source : str or PathLike
            Named in error messages.
        """
        img = _to_uint8(rgb, source)
        faces = self._detector(img, self.upsample)
        if len(faces) == 0:
            return None
        face = max(faces, key=lambda r: r.width() * r.height())
        shape = self._predictor(img, face)
        return np.array([[shape.part(i).x, shape.part(i).y] for i in range(shape.num_parts)], dtype=np.float64)


_DEFAULT: LandmarkDetector | None = None


def detect_landmarks(rgb, *, source: str | os.PathLike = "image") -> np.ndarray:
    """(68, 2) iBUG-68 landmarks (px) of the largest face in ``rgb``.

    Raises
    ------
    DetectorNotInstalledError
        The ``detect`` extra is missing (the message gives the pip command).
    InputError
        No face found, or ``rgb`` is not an RGB image.
    """
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = LandmarkDetector()
    pts = _DEFAULT(rgb, source=source)
    if pts is None:
        raise InputError(source, "no face found")
    return pts


@dataclass(frozen=True)
class DetectResult:
    """What :func:`detect_folder` did: frames seen, frames with a face, and the output file."""

    path: str
    n_frames: int
    n_detected: int
    missing: tuple


def _frame_images(frames_dir: Path) -> list[tuple[int, Path]]:
    from .biwi import _FRAME

    if (frames_dir / "color").is_dir():  # generic folder (femtools.rgbd.folder)
        frames_dir = frames_dir / "color"
    out: dict[int, Path] = {}
    for p in sorted(frames_dir.iterdir()):
        if not _IMAGE.search(p.name):
            continue
        m = _FRAME.match(p.name)
        if m and "rgb" not in m.group(2).lower():
            continue
        digits = re.findall(r"\d+", p.stem)
        if not digits:
            raise InputError(p, "cannot tell the frame number (no digits in the file name)")
        n = int(digits[-1] if not m else m.group(1))
        if n in out:
            raise InputError(frames_dir, f"frame {n} has two images ({out[n].name}, {p.name})")
        out[n] = p
    if not out:
        raise InputError(frames_dir, "no PNG/JPEG frames")
    return sorted(out.items())


def detect_folder(frames_dir: str | os.PathLike, out_path: str | os.PathLike, *, upsample: int = 1,
                  progress=None) -> DetectResult:
    """Detect iBUG-68 landmarks in every colour frame of a folder and write one landmark file.

    The library function behind ``femtools landmarks detect FRAMES OUT``.

    Parameters
    ----------
    frames_dir : path-like
        A generic frame folder (its ``color/``), a Biwi sequence (``frame_NNNNN_rgb.png``), or a
        folder of PNG/JPEG images whose names end in their frame number.
    out_path : path-like
        ``.csv`` or ``.json`` (:mod:`femtools.rgbd.landmarks2d`), written atomically once all
        frames are done. Frames without a face get no row and are listed in the result.
    upsample : int
        See :class:`LandmarkDetector`.
    progress : callable, optional
        ``progress(done, total, label)``.

    Returns
    -------
    DetectResult
    """
    from .images import read_color
    from .landmarks2d import LandmarkTrack, write_landmarks2d

    frames_dir, out_path = Path(frames_dir), Path(out_path)
    if not frames_dir.is_dir():
        raise InputError(frames_dir, "frames folder not found")
    if out_path.suffix.lower() not in (".csv", ".json"):
        raise InputError(out_path, "output must be a .csv or .json landmark file")
    images = _frame_images(frames_dir)
    detector = LandmarkDetector(upsample=upsample)
    numbers, points, missing = [], [], []
    for k, (n, p) in enumerate(images, start=1):
        pts = detector(read_color(p), source=p)
        if pts is None:
            missing.append(n)
        else:
            numbers.append(n)
            points.append(pts)
        if progress is not None:
            progress(k, len(images), p.name)
    if not points:
        raise InputError(frames_dir, f"no face found in any of the {len(images)} frames")
    write_landmarks2d(out_path, LandmarkTrack(frames=np.array(numbers), points=np.stack(points), scheme="ibug68",
                                              source=str(out_path)))
    return DetectResult(path=str(out_path), n_frames=len(images), n_detected=len(numbers), missing=tuple(missing))
