"""One RGB-D frame, lazy sequences of frames, and depth-to-colour registration.

A :class:`Frame` is validated once, at construction (the boundary): shapes against the
cameras, value ranges, the depth unit, and the landmarks against their scheme. Every reader
in :mod:`femtools.rgbd` builds frames through it, so a bad file fails with one
:class:`~femtools.errors.InputError` naming that file.

Depth units. Inside femtools depth is float millimetres with NaN for "no measurement". A
depth image that is evidently in another unit is refused, judged by the median of its valid
pixels: faces at 0.3-3 m (with some background) give medians of roughly 300-5000 mm.

- median < :data:`DEPTH_METRES_BELOW` (10): **metres** (no depth sensor measures faces at
  under 10 mm);
- median > :data:`DEPTH_TENTH_MM_ABOVE` (15000): **1/10 mm** (a median beyond 15 m is out of
  the range of consumer RGB-D sensors, about 4-10 m, while 1/10 mm depth of a face at 1.5 m or
  more reads above 15000).

1/10-mm depth of a face nearer than 1.5 m falls inside the plausible millimetre range and
cannot be told apart from millimetres by its values alone, nor centimetres of a face beyond
1 m: the fit tells them by the landmarks' scale (:func:`femtools.fitting.checks.depth_scale`
compares the depth at the landmarks with where their spread puts the face) and refuses them
with the same kind of message, naming the depth file.
"""

from __future__ import annotations

import collections.abc
import os
from dataclasses import dataclass, field, replace
from typing import Callable, Iterator

import numpy as np

from ..arrays import readonly_copy
from ..errors import InputError
from ..geometry.camera import Camera, Pose
from .landmarks2d import MAX_MISSING_FRACTION, SCHEMES, check_contour_kind, validate_landmarks

__all__ = ["Frame", "FrameSequence", "register_depth_to_color", "reproject_depth", "check_depth_units",
           "DEPTH_METRES_BELOW", "DEPTH_TENTH_MM_ABOVE", "LANDMARK_SCHEMES"]

#: Median valid depth (in the file's unit) below which depth is taken to be in metres.
DEPTH_METRES_BELOW = 10.0
#: Median valid depth above which depth is taken to be in 1/10 mm.
DEPTH_TENTH_MM_ABOVE = 15000.0
LANDMARK_SCHEMES = tuple(SCHEMES)


def check_depth_units(depth: np.ndarray, source: str | os.PathLike = "depth") -> None:
    """Refuse depth that is evidently in metres or 1/10 mm (see the module docstring).

    Parameters
    ----------
    depth : (h, w) float, NaN where missing
    source : str or PathLike
        Named in the message.
    """
    valid = depth[np.isfinite(depth)]
    if valid.size == 0:
        return
    med = float(np.median(valid))
    if med < DEPTH_METRES_BELOW:
        raise InputError(source, f"depth is evidently in metres (median valid depth {med:.3g}); femtools "
                                 "expects millimetres")
    if med > DEPTH_TENTH_MM_ABOVE:
        raise InputError(source, f"depth is evidently in 1/10 mm (median valid depth {med:.0f}, beyond "
                                 f"{DEPTH_TENTH_MM_ABOVE / 1000:.0f} m); femtools expects millimetres")


def _wh(shape) -> str:
    return f"{shape[1]}x{shape[0]}"


@dataclass(frozen=True, eq=False, kw_only=True)
class Frame:
    """One RGB-D frame (arrays read-only).

    Attributes
    ----------
    rgb : (h, w, 3) float64 in [0, 1]
        Colour image of ``color_camera``.
    depth : (h_d, w_d) float64, mm
        Depth (the Z coordinate) of ``depth_camera``; NaN where there is no measurement.
    color_camera, depth_camera : Camera
        The intrinsics of each image; the same camera when depth is registered to colour.
    depth_to_color : Pose
        Rigid transform from depth-camera to colour-camera coordinates (mm).
    landmarks : (k, 2) float64 px or None
        2-D landmarks in the colour image, NaN rows missing.
    landmark_scheme : str or None
        One of :data:`LANDMARK_SCHEMES` when ``landmarks`` is given.
    landmark_contour : {"silhouette", "fixed"} or None
        The kind of the jaw-contour landmarks as their file declares it
        (:attr:`~femtools.rgbd.landmarks2d.LandmarkTrack.contour`); None: not declared.
    index : int
        Frame number as in the source (sequences may have gaps).
    timestamp : float or None
        Seconds, when the source records it.
    source : str
        Where the frame came from (file or folder), named in error messages.
    """

    rgb: np.ndarray
    depth: np.ndarray
    color_camera: Camera
    depth_camera: Camera
    depth_to_color: Pose = field(default_factory=Pose.identity)
    landmarks: np.ndarray | None = None
    landmark_scheme: str | None = None
    landmark_contour: str | None = None
    index: int = 0
    timestamp: float | None = None
    source: str = "frame"
    max_missing_landmarks: float = field(default=MAX_MISSING_FRACTION, repr=False)

    def __post_init__(self) -> None:
        src = str(self.source)
        object.__setattr__(self, "source", src)
        if not isinstance(self.color_camera, Camera) or not isinstance(self.depth_camera, Camera):
            raise InputError(src, "color_camera and depth_camera must be femtools Camera objects")
        if not isinstance(self.depth_to_color, Pose):
            raise InputError(src, "depth_to_color must be a femtools Pose")
        rgb = np.asarray(self.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise InputError(src, f"rgb must be (h, w, 3), got shape {rgb.shape}")
        if not np.issubdtype(rgb.dtype, np.floating):
            raise InputError(src, f"rgb must be float in [0, 1], got {rgb.dtype} (divide 8-bit images by 255)")
        depth = np.asarray(self.depth)
        if depth.ndim != 2:
            raise InputError(src, f"depth must be (h, w), got shape {depth.shape}")
        registered = self.color_camera == self.depth_camera
        if registered and rgb.shape[:2] != depth.shape:
            raise InputError(src, f"RGB is {_wh(rgb.shape)} but depth is {_wh(depth.shape)}: different sizes "
                                  "for one (registered) camera")
        if rgb.shape[:2] != self.color_camera.shape:
            raise InputError(src, f"RGB is {_wh(rgb.shape)} but the colour intrinsics are "
                                  f"{self.color_camera.width}x{self.color_camera.height}")
        if depth.shape != self.depth_camera.shape:
            raise InputError(src, f"depth is {_wh(depth.shape)} but the depth intrinsics are "
                                  f"{self.depth_camera.width}x{self.depth_camera.height}")
        rgb = readonly_copy(rgb, dtype=np.float64)
        if not np.isfinite(rgb).all():
            raise InputError(src, "rgb contains NaN or infinite values")
        lo, hi = float(rgb.min(initial=0.0)), float(rgb.max(initial=0.0))
        if lo < 0.0 or hi > 1.0:
            raise InputError(src, f"rgb values span [{lo:.3g}, {hi:.3g}], outside [0, 1]")
        depth = readonly_copy(depth, dtype=np.float64)
        if np.isinf(depth).any():
            raise InputError(src, "depth contains infinite values")
        with np.errstate(invalid="ignore"):
            if (depth <= 0).any():
                raise InputError(src, "depth has zero or negative values; inside femtools a missing "
                                      "measurement is NaN (readers convert the 0 of files and sensors)")
        check_depth_units(depth, src)
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth", depth)
        if self.landmarks is None:
            if self.landmark_scheme is not None:
                raise InputError(src, "landmark_scheme given without landmarks")
        else:
            L, scheme = validate_landmarks(self.landmarks, self.landmark_scheme, source=src,
                                           max_missing=self.max_missing_landmarks)
            object.__setattr__(self, "landmarks", L)
            object.__setattr__(self, "landmark_scheme", scheme)
        check_contour_kind(self.landmark_contour, source=src)
        if int(self.index) != self.index:
            raise InputError(src, f"frame index must be an integer, got {self.index!r}")
        object.__setattr__(self, "index", int(self.index))
        if self.timestamp is not None:
            object.__setattr__(self, "timestamp", float(self.timestamp))

    @property
    def is_registered(self) -> bool:
        """True when depth is in the colour camera (same intrinsics, identity transform)."""
        return (self.color_camera == self.depth_camera
                and np.allclose(self.depth_to_color.matrix, np.eye(4), atol=1e-12))

    @property
    def valid_depth(self) -> np.ndarray:
        """(h_d, w_d) bool: where depth was measured."""
        return ~np.isnan(self.depth)

    def with_landmarks(self, landmarks, scheme: str | None = None, contour: str | None = None) -> "Frame":
        """A copy carrying ``landmarks`` (validated) and their contour kind (None: not declared)."""
        return replace(self, landmarks=landmarks, landmark_scheme=scheme, landmark_contour=contour)


# ----------------------------------------------------------------------------- registration
def reproject_depth(depth: np.ndarray, depth_camera: Camera, depth_to_color: Pose, color_camera: Camera,
                    *, return_source: bool = False):
    """Reproject a depth image into another camera with a z-buffer (nearest depth wins).

    Every valid depth pixel is lifted to 3-D, moved by ``depth_to_color`` and splatted to the
    colour pixel nearest to its projection (pixel ``j`` covers ``u in [j - 0.5, j + 0.5)``).
    Where several land on one pixel the nearest wins, as a surface occludes what is behind it.
    Colour pixels that no depth pixel reaches (disocclusions, a finer colour grid) stay NaN:
    nothing is interpolated.

    Open3D's ``t.geometry.PointCloud.project_to_depth_image`` does the same splat (the tests
    check that both agree); it is not used here because it works in float32 with 0 for missing
    and a ``depth_max`` cut-off, and cannot say which depth pixel each colour pixel came from
    (``return_source``), which fitting uses to carry per-pixel data; NumPy's
    ``minimum.at`` is the z-buffer in one call.

    Parameters
    ----------
    depth : (h_d, w_d) float64, mm, NaN missing
    depth_camera, color_camera : Camera
    depth_to_color : Pose
    return_source : bool
        Also return, per colour pixel, the flat index of the depth pixel it came from (-1 none).

    Returns
    -------
    depth_color : (h_c, w_c) float64, mm, NaN missing
        Depth (Z in the colour camera).
    source : (h_c, w_c) int64, only with ``return_source``
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.shape != depth_camera.shape:
        raise InputError("depth", f"depth image is {_wh(depth.shape)} but the depth camera is "
                                  f"{depth_camera.width}x{depth_camera.height}")
    # lift only the valid pixels (typically 30-70 % of a Kinect frame)
    src = np.flatnonzero(np.isfinite(depth.reshape(-1)))
    z = depth.reshape(-1)[src]
    v, u = np.divmod(src, depth_camera.width)
    P = depth_camera.backproject(np.column_stack([u, v]).astype(np.float64), z)
    Q = depth_to_color.apply(P)
    uv = color_camera.project(Q)
    ok = color_camera.inside(uv)
    src, Q, uv = src[ok], Q[ok], uv[ok]
    # floor(u + 0.5) is the pixel whose half-open cell [j - 0.5, j + 0.5) holds u
    col = np.floor(uv[:, 0] + 0.5).astype(np.int64)
    row = np.floor(uv[:, 1] + 0.5).astype(np.int64)
    flat = row * color_camera.width + col
    zbuf = np.full(color_camera.height * color_camera.width, np.inf)
    np.minimum.at(zbuf, flat, Q[:, 2])
    out = np.where(np.isinf(zbuf), np.nan, zbuf).reshape(color_camera.shape)
    if not return_source:
        return out
    winner = np.full(zbuf.shape, -1, dtype=np.int64)
    hit = Q[:, 2] == zbuf[flat]
    winner[flat[hit]] = src[hit]
    return out, winner.reshape(color_camera.shape)


def register_depth_to_color(frame: Frame) -> Frame:
    """The frame with its depth reprojected into the colour camera (see :func:`reproject_depth`).

    The result has ``depth_camera == color_camera`` and an identity ``depth_to_color``, so
    fitting works in one camera. A frame that is already registered is returned as is.
    """
    if frame.is_registered:
        return frame
    depth = reproject_depth(frame.depth, frame.depth_camera, frame.depth_to_color, frame.color_camera)
    return replace(frame, depth=depth, depth_camera=frame.color_camera, depth_to_color=Pose.identity())


# ----------------------------------------------------------------------------- sequences
class FrameSequence(collections.abc.Sequence):
    """A lazy sequence of frames: files are indexed up front, each frame is read on access.

    Positions ``0 .. len - 1`` index the frames in order; :attr:`numbers` are the frame
    numbers of the source, which may have gaps (dropped frames), listed by :attr:`gaps`.
    Nothing is cached: ``seq[i]`` reads frame ``i`` again, so a long sequence costs memory for
    one frame at a time.

    Parameters
    ----------
    numbers : sequence of int
        Frame numbers, strictly increasing.
    load : callable
        ``load(number) -> Frame``.
    source : str
        The folder or file, for messages and ``repr``.
    """

    def __init__(self, numbers, load: Callable[[int], Frame], *, source: str | os.PathLike):
        nums = tuple(int(n) for n in numbers)
        if any(b <= a for a, b in zip(nums, nums[1:])):
            raise InputError(source, "frame numbers must be strictly increasing")
        self._numbers = nums
        self._pos = {n: i for i, n in enumerate(nums)}
        self._load = load
        self.source = str(source)

    @property
    def numbers(self) -> tuple[int, ...]:
        """Frame numbers in order."""
        return self._numbers

    @property
    def gaps(self) -> tuple[tuple[int, int], ...]:
        """``(first_missing, last_missing)`` frame-number ranges between listed frames."""
        n = self._numbers
        return tuple((a + 1, b - 1) for a, b in zip(n, n[1:]) if b - a > 1)

    def __len__(self) -> int:
        return len(self._numbers)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return FrameSequence(self._numbers[i], self._load, source=self.source)
        try:
            number = self._numbers[i]
        except (IndexError, TypeError):
            raise IndexError(f"{self.source}: frame position {i!r} out of range for {len(self)} frames") from None
        return self._load(number)

    def __iter__(self) -> Iterator[Frame]:
        for n in self._numbers:
            yield self._load(n)

    def frame(self, number: int) -> Frame:
        """The frame with source frame number ``number``."""
        if int(number) not in self._pos:
            raise KeyError(f"{self.source}: no frame number {number}")
        return self._load(int(number))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.source!r}, {len(self)} frames, {len(self.gaps)} gaps)"
