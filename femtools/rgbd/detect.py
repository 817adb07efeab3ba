"""Optional 68-point landmark detector: dlib's HOG face detector and shape predictor.

Install with ``pip install femtools[detect]`` (``dlib-bin`` and ``face-recognition-models``,
which ships ``shape_predictor_68_face_landmarks.dat``). The predictor was trained on the iBUG
300-W data, whose licence excludes commercial use: **the model may not be used in a
commercial product** (the package itself is MIT-licensed; the trained model is not free for
commercial use). Fitting never needs the detector: it reads landmark files
(:mod:`femtools.rgbd.landmarks2d`) made by any tool.

Output points are iBUG-68 in femtools' pixel convention (centre of pixel (0, 0) at (0, 0)),
which is dlib's: its part coordinates are 0-based pixel indices.

Landmarks on the way (``femtools fit`` / ``track`` on an input without landmarks,
:class:`DetectOptions`): :func:`detect_face` searches the face box with the HOG detector on a copy
of the image at most ``search_width`` px wide (the HOG search is what costs on a large photo), then
places the 68 points with the shape predictor on the full-resolution image inside that box scaled
back, so a 12 MP photo is searched as cheaply as a 640-wide one and its landmarks keep the full
resolution. :mod:`.detect_sequence` reuses a box from frame to frame.
"""

from __future__ import annotations

import importlib.util
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FemtoolsError, InputError
from ..options import opt

__all__ = ["DetectorNotInstalledError", "LandmarkDetector", "detect_landmarks", "detect_folder", "DetectResult",
           "INSTALL_HINT", "predictor_path", "DetectOptions", "FaceLandmarks", "detect_face", "detector_info",
           "LICENCE_NOTE", "image_source", "landmark_comments", "NoFaceError", "frame_pixels", "DetectedLandmarks",
           "detect_missing", "write_detected_landmarks"]

#: what the 68-point model's licence allows (written into every landmark file the fit detects)
LICENCE_NOTE = "the 68-point model is trained on iBUG 300-W, whose licence excludes commercial use"


@dataclass(frozen=True, kw_only=True)
class DetectOptions:
    """Landmarks found on the way: when ``femtools fit`` / ``track`` detect them, and how."""

    enabled: bool = opt(True, "detect iBUG-68 landmarks with dlib (femtools[detect]) when the input has none and "
                              "none are given; false: such an input is refused, as without the extra")
    upsample: int = opt(1, "times the HOG face search doubles its image first: each finds faces half as large "
                           "and costs about four times more", min=0, max=3)
    search_width: int = opt(640, "the face box is searched on a copy of the image at most this wide, px; the 68 "
                                 "points are then placed on the full-resolution image", min=80)
    min_face_px: int = opt(40, "smallest face box accepted, px of the original image (dlib's 80 px detector window "
                               "at one upsampling); a smaller face is refused as too few pixels for the landmarks; "
                               "0: any", min=0)
    box_reuse: bool = opt(True, "in a sequence, place each frame's landmarks in the box of the previous fit's "
                                "projection instead of searching the whole frame (false: search every frame)")
    min_overlap: float = opt(0.6, "a reused box is kept when the box of the landmarks found in it overlaps it by "
                                  "at least this (intersection over union); else the whole frame is searched",
                             gt=0, max=1)


@dataclass(frozen=True, eq=False)
class FaceLandmarks:
    """One face's landmarks found by :func:`detect_face` (or a box reused by :mod:`.detect_sequence`).

    Attributes
    ----------
    points : (68, 2) float64, px
        iBUG-68, in the original image's pixels.
    box : (4,) float64, px
        The face box the predictor ran in: left, top, right, bottom (dlib's, scaled back).
    method : str
        ``search`` (HOG face search) or ``box`` (a box reused from the previous frame).
    score : float
        The HOG detector's score (NaN for a reused box).
    seconds : float
    """

    points: np.ndarray
    box: np.ndarray
    method: str = "search"
    score: float = float("nan")
    seconds: float = 0.0

    @property
    def width(self) -> float:
        return float(self.box[2] - self.box[0])

INSTALL_HINT = "pip install 'femtools[detect]'   (dlib-bin + face-recognition-models)"
_IMAGE = re.compile(r"\.(png|jpe?g)$", re.IGNORECASE)


class DetectorNotInstalledError(FemtoolsError, ImportError):
    """The optional detector extra is not installed; the message says how to install it."""


class NoFaceError(InputError):
    """The detector found no face in an image, or only one too small for the landmarks."""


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

    def search(self, rgb, *, source: str | os.PathLike = "image", width: int = 640,
               upsample: int | None = None) -> tuple[np.ndarray, float] | None:
        """The most confident face box of ``rgb``, searched on a copy at most ``width`` px wide.

        Parameters
        ----------
        rgb : (h, w, 3) float in [0, 1] or uint8, or Frame
            A frame is read through :func:`frame_pixels` (a photo's 8-bit pixels and their block
            sums, made once and shared with the fit's image pyramid).
        width : int
            The search copy's largest width, px: the image is reduced by the smallest integer
            factor that brings it there (:func:`_reduced`), and the box scaled back.
        upsample : int, optional
            Overrides :attr:`upsample`.

        Returns
        -------
        (box, score) or None
            ``box`` (4,) float64 left, top, right, bottom in ``rgb``'s px; None: no face.
        """
        small, k = _reduced(rgb, width, source)
        rects, scores, _ = self._detector.run(small, self.upsample if upsample is None else int(upsample), 0.0)
        if len(rects) == 0:
            return None
        # the most confident box, not the largest: on the astronaut the badge on her suit is a
        # face of the same size with a tenth of the score
        j = int(np.argmax(scores))
        r = rects[j]
        box = (np.array([r.left(), r.top(), r.right(), r.bottom()], dtype=np.float64) + 0.5) * k - 0.5
        return box, float(scores[j])

    def shape(self, rgb, box, *, source: str | os.PathLike = "image") -> np.ndarray:
        """(68, 2) float64 px: the shape predictor in ``box`` (left, top, right, bottom px) of ``rgb``
        (an array or a Frame, as :meth:`search`).

        8-bit pixels are read where they are (dlib reads a view); float ones are converted for
        dlib only in a crop around the box (padded by its size): the predictor reads pixels near
        the box alone, and converting a 12 MP float image whole would cost more than the prediction.
        """
        a = np.asarray(_pixels(rgb)[0])
        h, w = a.shape[:2]
        b = np.asarray(box, dtype=np.float64)
        pad = max(b[2] - b[0], b[3] - b[1])
        x0, y0 = int(max(0, np.floor(b[0] - pad))), int(max(0, np.floor(b[1] - pad)))
        x1, y1 = int(min(w, np.ceil(b[2] + pad) + 1)), int(min(h, np.ceil(b[3] + pad) + 1))
        if x1 <= x0 or y1 <= y0:
            raise InputError(source, f"face box {b.round(1).tolist()} lies outside the {w}x{h} image")
        if a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3:
            x0 = y0 = 0  # the whole image: no copy, and no pixel the predictor reads is cut off
        else:
            a = _to_uint8(a[y0:y1, x0:x1], source)
        r = self._rect(*(int(round(v)) for v in (b[0] - x0, b[1] - y0, b[2] - x0, b[3] - y0)))
        s = self._predictor(a, r)
        P = np.array([[s.part(i).x, s.part(i).y] for i in range(s.num_parts)], dtype=np.float64)
        return P + [x0, y0]


def _pixels(image):
    """``(pixels, sums)``: an array and None, or a frame's :func:`frame_pixels` and its block sums
    (:meth:`~femtools.rgbd.photos.ColorFrame.block_sums`, None without them)."""
    if hasattr(image, "rgb") and hasattr(image, "color_camera"):
        return frame_pixels(image), getattr(image, "block_sums", None)
    return image, None


def _reduced(rgb, width: int, source) -> tuple[np.ndarray, int]:
    """``rgb`` (an array or a Frame) as uint8, reduced by the smallest integer factor ``k`` that
    makes it at most ``width`` px wide (``k x k`` block means, the remainder cropped), and ``k``.

    8-bit pixels: their exact integer block sums (:func:`~femtools.rgbd.photos.block_sums_u8`, a
    frame's own shared ones), rounded to 8 bits once. Float pixels: a strided area average (the
    ``k`` rows of each block row added, then each block's columns). Not Pillow's ``reduce``: it
    takes no float RGB, and repacking an RGB array for it costs more than the sums.
    """
    from .photos import block_sums_u8

    a, sums = _pixels(rgb)
    a = np.asarray(a)
    w = a.shape[1] if a.ndim == 3 else 0
    k = max(1, -(-w // int(width)))
    if k == 1:
        return _to_uint8(a, source), 1
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(source, f"expected an (h, w, 3) RGB image, got shape {a.shape}")
    if a.dtype == np.uint8:
        total = sums(k) if sums is not None else block_sums_u8(a, k)
        return np.rint(total / (k * k)).astype(np.uint8), k
    h2, w2 = a.shape[0] // k, w // k
    rows = np.zeros((h2, w2 * k, 3), dtype=np.float64)
    for i in range(k):
        rows += a[i:h2 * k:k, :w2 * k]
    blocks = rows.reshape(h2, w2, k, 3)
    acc = blocks[:, :, 0].copy()
    for j in range(1, k):  # k adds of whole arrays: a reduction over the strided axis is slower
        acc += blocks[:, :, j]
    acc /= k * k
    return _to_uint8(np.clip(acc, 0.0, 1.0), source), k


def frame_pixels(frame) -> np.ndarray:
    """What the detector reads of ``frame``: its decoded 8-bit pixels when it keeps them (a photo's
    or video's :class:`~femtools.rgbd.photos.ColorFrame`: no float image of 12 MP converted back to
    8 bits), else its float rgb."""
    u8 = getattr(frame, "rgb8", None)
    return frame.rgb if u8 is None else u8


def detector_info() -> dict:
    """The detector's name and versions, as landmark files and records state them."""
    from importlib.metadata import PackageNotFoundError, version

    dlib = _dlib()

    def ver(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    return {"detector": "dlib get_frontal_face_detector (HOG) + shape_predictor", "dlib": str(dlib.__version__),
            "predictor": predictor_path().name, "face_recognition_models": ver("face-recognition-models"),
            "licence": LICENCE_NOTE}


def image_source(frame) -> str:
    """The file to name for a frame's colour image: a generic folder's frame names its depth file
    (``depth/000012.png``), so its ``color/`` image of the same stem is named instead."""
    src = Path(str(frame.source))
    if src.parent.name == "depth":
        hits = sorted((src.parent.parent / "color").glob(src.stem + ".*"))
        if hits:
            return str(hits[0])
    return str(frame.source)


def landmark_comments(info: dict) -> dict:
    """The comment lines of a detected ``landmarks.csv`` (:func:`~.landmarks2d.write_landmarks_csv`): a
    2-D detector's jaw points lie on the visible outline (``contour: silhouette``)."""
    return {"contour": "silhouette", "detector": f"{info['detector']}, dlib {info['dlib']}, {info['predictor']} (face-recognition-models "
                        f"{info['face_recognition_models']})", "licence": info["licence"]}


def _box_text(box) -> str:
    return f"{box[2] - box[0]:.0f} px wide at ({box[0]:.0f}, {box[1]:.0f})"


def detect_face(rgb, options: DetectOptions | None = None, *, source: str | os.PathLike = "image",
                detector: LandmarkDetector | None = None) -> FaceLandmarks:
    """The 68 landmarks of the most confident face of ``rgb``: the box searched on a reduced copy
    (``options.search_width``), the points placed at full resolution (module docstring).

    When the search finds no face, it is repeated once on a copy twice as wide, upsampled once
    more: a face found then but smaller than ``options.min_face_px`` is named as too small.

    Parameters
    ----------
    rgb : (h, w, 3) float in [0, 1] or uint8, or Frame
        A frame is read through :func:`frame_pixels` (:meth:`LandmarkDetector.search`).
    options : DetectOptions, optional
    source : str or PathLike
        The image file, named in error messages.
    detector : LandmarkDetector, optional
        One already loaded (loading the predictor takes a while); default: a shared one.

    Raises
    ------
    DetectorNotInstalledError
        Without the ``detect`` extra.
    NoFaceError
        No face found; a face smaller than ``min_face_px`` (its size and the size needed).
    InputError
        ``rgb`` is not an RGB image.
    """
    o = options if options is not None else DetectOptions()
    d = detector if detector is not None else _shared()
    t0 = time.perf_counter()
    h, w = np.asarray(_pixels(rgb)[0]).shape[:2]
    found = d.search(rgb, source=source, width=o.search_width, upsample=o.upsample)
    if found is None:
        found = d.search(rgb, source=source, width=2 * o.search_width, upsample=o.upsample + 1)
        if found is None:
            k = max(1, -(-w // (2 * o.search_width)))
            raise NoFaceError(source, f"no face found: dlib's HOG face detector found none in the {w}x{h} image "
                                     f"(searched down to faces of about {80 * k / 2 ** (o.upsample + 1):.0f} px)")
    box, score = found
    if box[2] - box[0] < o.min_face_px:
        raise NoFaceError(source, f"the face is too small for the landmark detector: its box is {_box_text(box)}, "
                                 f"at least {o.min_face_px} px needed (detect_min_face_px); give landmarks or a "
                                 "larger image of the face")
    P = d.shape(rgb, box, source=source)
    return FaceLandmarks(points=P, box=box, method="search", score=score, seconds=time.perf_counter() - t0)


def _shared() -> LandmarkDetector:
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = LandmarkDetector()
    return _DEFAULT


_DEFAULT: LandmarkDetector | None = None


@dataclass(frozen=True, eq=False)
class DetectedLandmarks:
    """What :func:`detect_missing` did to a stage's frames.

    Attributes
    ----------
    frames : tuple of Frame
        Every frame given, in order; those that had no landmarks carry the detected ones
        (``ibug68``, contour ``silhouette``: a 2-D detector's jaw points lie on the outline).
    found : dict of int -> FaceLandmarks
        By frame index, what the detector found in each frame it ran on.
    info : dict
        :func:`detector_info`: the detector's name, versions and licence.
    seconds : float
        Wall time of the detection, the predictor's load included when it was not loaded yet.
    """

    frames: tuple
    found: dict
    info: dict
    seconds: float

    def record(self, file: str) -> dict:
        """The stage record's ``"landmarks"``: ``detected``, the detector's :attr:`info`, the
        landmark ``file`` written, the ``scheme``, the face ``boxes`` by frame index (px:
        left, top, right, bottom) and the ``seconds``."""
        return {"detected": True, **self.info, "file": file, "scheme": "ibug68",
                "boxes": {i: [round(float(v), 2) for v in f.box] for i, f in self.found.items()},
                "seconds": round(self.seconds, 4)}


def detect_missing(frames, options: DetectOptions | None = None, *, given=None) -> DetectedLandmarks | None:
    """Landmarks on the way: every frame without landmarks gets the detector's (:func:`detect_face`,
    the box searched on a reduced copy and the points placed at full resolution).

    The one place ``femtools fit`` on a frame and on a folder of photos decide to detect: nothing
    is detected (None) when a landmark file is ``given``, ``options.enabled`` is off, every frame
    has landmarks, or the ``detect`` extra is not installed; a frame without landmarks is then
    refused by the fit as before, naming the landmark options and the extra.

    Parameters
    ----------
    frames : sequence of Frame
    options : DetectOptions, optional
    given : path-like, optional
        The landmark file the caller was given (its landmarks replace the frames' own).

    Returns
    -------
    DetectedLandmarks or None

    Raises
    ------
    NoFaceError
        A frame with no face, or one smaller than ``options.min_face_px`` (naming its image file).
    """
    o = options if options is not None else DetectOptions()
    frames = tuple(frames)
    if given is not None or not o.enabled or all(f.landmarks is not None for f in frames):
        return None
    t0 = time.perf_counter()
    try:
        info = detector_info()
    except DetectorNotInstalledError:
        return None
    out, found = [], {}
    for f in frames:
        if f.landmarks is None:
            found[f.index] = detect_face(f, o, source=image_source(f))
            f = f.with_landmarks(found[f.index].points, "ibug68", "silhouette")
        out.append(f)
    return DetectedLandmarks(frames=tuple(out), found=found, info=info, seconds=time.perf_counter() - t0)


def write_detected_landmarks(path: str | os.PathLike, frames, record: dict) -> None:
    """``landmarks.csv`` (:func:`~.landmarks2d.write_landmarks_csv`, atomic) of the frames whose
    index is in ``record["boxes"]`` (:meth:`DetectedLandmarks.record`), by frame number, with the
    detector's name, versions and licence in its comment lines (:func:`landmark_comments`)."""
    from .landmarks2d import LandmarkTrack, write_landmarks_csv

    detected = [f for f in frames if f.index in record["boxes"]]
    track = LandmarkTrack(frames=np.array([f.index for f in detected]), scheme="ibug68", source=Path(path).name,
                          points=np.stack([np.asarray(f.landmarks) for f in detected]))
    write_landmarks_csv(path, track, comments=landmark_comments(record))


def detect_landmarks(rgb, *, source: str | os.PathLike = "image") -> np.ndarray:
    """(68, 2) iBUG-68 landmarks (px) of the largest face in ``rgb``.

    Raises
    ------
    DetectorNotInstalledError
        The ``detect`` extra is missing (the message gives the pip command).
    InputError
        No face found, or ``rgb`` is not an RGB image.
    """
    pts = _shared()(rgb, source=source)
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
                                              source=str(out_path), contour="silhouette"))
    return DetectResult(path=str(out_path), n_frames=len(images), n_detected=len(numbers), missing=tuple(missing))
