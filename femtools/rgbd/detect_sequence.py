"""Landmarks of a sequence found on the way, searching the whole frame only when needed.

The HOG face search over a whole frame is what detection costs; the 68-point shape predictor in a
box costs about a millisecond. So a sequence is searched once (its first frame, and again after
a frame whose reused box failed), and each later frame's landmarks are placed in a box predicted
from where the face was: the caller gives the previous fit's projected inner landmarks (the
tracker's, :mod:`femtools.tracking.detect_on_the_way`), or else the previous frame's detected
ones.

The predictor was trained on the HOG detector's boxes, so a box is made from landmarks the way
the detector would have framed them: :class:`BoxModel` holds the detector box's centre offset and
size relative to the inner landmarks' bounding box, measured at the last whole-frame search. The
predictor runs in that box, the box of the points it found is made the same way, and the
predictor runs once more there (the face has moved since the box was predicted). The reused box
is kept when the two boxes overlap by at least ``min_overlap`` (intersection over union);
otherwise the frame is searched whole.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np

from .detect import DetectOptions, FaceLandmarks, LandmarkDetector, NoFaceError, detect_face
from .landmarks2d import ibug68_to_inner49_contour17

__all__ = ["BoxModel", "SequenceDetector", "box_iou", "inner_box"]


def inner_box(points) -> np.ndarray:
    """(4,) left, top, right, bottom of the finite points of ``points`` (k, 2) px."""
    P = np.asarray(points, dtype=np.float64)
    P = P[np.isfinite(P).all(axis=1)]
    if len(P) < 3:
        raise ValueError("fewer than 3 finite landmarks")
    return np.array([P[:, 0].min(), P[:, 1].min(), P[:, 0].max(), P[:, 1].max()])


def box_iou(a, b) -> float:
    """Intersection over union of two boxes (left, top, right, bottom)."""
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


@dataclass(frozen=True)
class BoxModel:
    """How the HOG detector frames a face, relative to its inner landmarks' bounding box.

    Attributes
    ----------
    offset : (2,) float
        Detector box centre minus the landmarks' box centre, in units of the landmarks' box size.
    scale : (2,) float
        Detector box size over the landmarks' box size (x, y).
    """

    offset: tuple = (0.0, 0.0)
    scale: tuple = (1.0, 1.0)

    @classmethod
    def measure(cls, box, inner) -> BoxModel:
        """The model of a detector ``box`` and the (49, 2) inner landmarks found in it."""
        b, L = np.asarray(box, float), inner_box(inner)
        size = np.maximum(L[2:] - L[:2], 1.0)
        off = ((b[:2] + b[2:]) - (L[:2] + L[2:])) / 2 / size
        return cls(offset=tuple(off.tolist()), scale=tuple(((b[2:] - b[:2]) / size).tolist()))

    def box(self, inner) -> np.ndarray:
        """The detector-like box of (49, 2) inner landmarks: left, top, right, bottom px."""
        L = inner_box(inner)
        size = np.maximum(L[2:] - L[:2], 1.0)
        c = (L[:2] + L[2:]) / 2 + np.asarray(self.offset) * size
        half = np.asarray(self.scale) * size / 2
        return np.concatenate([c - half, c + half])


def _inner(points68) -> np.ndarray:
    return ibug68_to_inner49_contour17(points68)[:49]


@dataclass
class SequenceDetector:
    """Detect landmarks frame after frame, reusing the face box (module docstring).

    Parameters
    ----------
    options : DetectOptions
    detector : LandmarkDetector, optional
        Loaded on first use.

    Attributes
    ----------
    n_search, n_box : int
        Frames whose landmarks came from a whole-frame search, and from a reused box.
    n_box_failed : int
        Reused boxes refused (each followed by a search).
    n_missed : int
        Frames where no face was found (or one too small).
    problem : str
        The last search's failure (``path: no face found ...``), ``""`` before any.
    seconds : float
        Detection time of all frames.
    """

    options: DetectOptions = field(default_factory=DetectOptions)
    detector: LandmarkDetector | None = None
    n_search: int = 0
    n_box: int = 0
    n_box_failed: int = 0
    n_missed: int = 0
    seconds: float = 0.0
    model: BoxModel | None = None
    problem: str = ""
    _last: np.ndarray | None = field(default=None, repr=False)

    def __call__(self, rgb, *, source: str | os.PathLike = "image", predicted=None,
                 search: bool = False) -> FaceLandmarks | None:
        """The landmarks of one frame, or None when no face is found (the caller marks it lost).

        Parameters
        ----------
        rgb : (h, w, 3) float in [0, 1] or uint8
        source : str or PathLike
        predicted : (49, 2) float px, optional
            Where the inner landmarks are expected (the previous fit's projection, in the inner-49
            order of :func:`~femtools.rgbd.landmarks2d.ibug68_to_inner49_contour17`); None: the
            previous frame's detected landmarks when there were some, else a search.
        search : bool
            Search the whole frame whatever was before (the frame after one the tracker lost).

        Returns
        -------
        FaceLandmarks or None
            None when the search found no face, or one smaller than ``min_face_px``: the reason
            is kept in :attr:`problem`.
        """
        if self.detector is None:
            self.detector = LandmarkDetector(upsample=self.options.upsample)
        t0 = time.perf_counter()
        try:
            found = self._reuse(rgb, source, predicted) if self.options.box_reuse and not search else None
            if found is None:
                found = self._search(rgb, source)
        finally:
            self.seconds += time.perf_counter() - t0
        self._last = None if found is None else _inner(found.points)
        if found is None:
            self.n_missed += 1
        return found

    def _search(self, rgb, source) -> FaceLandmarks | None:
        self.n_search += 1
        try:
            f = detect_face(rgb, self.options, source=source, detector=self.detector)
        except NoFaceError as exc:
            self.problem = str(exc)
            return None
        self.model = BoxModel.measure(f.box, _inner(f.points))
        return f

    def _reuse(self, rgb, source, predicted) -> FaceLandmarks | None:
        expect = predicted if predicted is not None else self._last
        if expect is None or self.model is None:
            return None
        t0 = time.perf_counter()
        h, w = np.asarray(rgb).shape[:2]
        try:
            box0 = self.model.box(expect)
        except ValueError:
            return None
        if box0[2] < 0 or box0[3] < 0 or box0[0] >= w or box0[1] >= h or box0[2] - box0[0] < self.options.min_face_px:
            self.n_box_failed += 1
            return None
        P = self.detector.shape(rgb, box0, source=source)
        box1 = self.model.box(_inner(P))
        if box_iou(box0, box1) < self.options.min_overlap:
            self.n_box_failed += 1
            return None
        P = self.detector.shape(rgb, box1, source=source)
        self.n_box += 1
        return FaceLandmarks(points=P, box=box1, method="box", seconds=time.perf_counter() - t0)

    def summary(self) -> dict:
        """JSON-ready counts and rate: ``detections_per_s`` is frames with landmarks per second of
        detection."""
        n = self.n_search + self.n_box - self.n_missed
        return {"frames": self.n_search + self.n_box, "searched": self.n_search, "box_reused": self.n_box,
                "box_refused": self.n_box_failed, "no_face": self.n_missed, "seconds": round(self.seconds, 4),
                "detections_per_s": round(n / self.seconds, 2) if self.seconds > 0 and n else None}
