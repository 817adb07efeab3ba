"""The image pyramid of an RGB-D frame: the frame at 1/2, 1/4, ... of its size, for the
coarse levels of a hierarchical fit.

Each level averages ``k x k`` blocks of the colour image (``k`` = 1 / scale, an integer), with
the cameras scaled so that pixel centres stay consistent (``c' = (c + 0.5) / k - 0.5``, ``f' = f / k``,
as :meth:`femtools.geometry.camera.Camera.scaled`) and the landmarks mapped the same way.
Depth is not averaged across a block that straddles a depth edge (the average of a nose tip and
the wall behind it is a point on neither): a block keeps the mean of its measured pixels when at
least half are measured and they span at most ``edge_mm``, else it is missing.

Block averaging is written here rather than taken from scikit-image's ``downscale_local_mean``
or Pillow's ``reduce`` because depth needs the valid-count and edge tests per block, the colour
and the depth must use exactly the same blocks, and the images are float64 (Pillow reduces 8-bit
or single-channel float images only, and rounds 8-bit means to 8 bits). A photo or video frame
that keeps its decoded 8-bit pixels (``rgb8``) is reduced from those, with exact integer sums.
It sums the ``k x k`` strided offsets of the image in turn (:func:`_block_mean`) rather than
reshaping the image into blocks: the reshape copied the whole
image first, which on a 12 MP photo cost more than the fit's coarse levels; the sums are the
same additions in the same order, so the levels are unchanged to the bit.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..errors import InputError
from ..geometry.camera import Camera

__all__ = ["block_factor", "downsample_frame", "scale_camera"]


def block_factor(scale: float) -> int:
    """The integer block size ``k`` of a pyramid scale ``1 / k``; InputError for other scales."""
    s = float(scale)
    if not (0 < s <= 1):
        raise InputError("image scale", f"must be in (0, 1], got {scale}")
    k = int(round(1.0 / s))
    if abs(k * s - 1.0) > 1e-6:
        raise InputError("image scale", f"must be 1 / k for an integer k (1, 0.5, 0.25, ...), got {scale}")
    return k


def scale_camera(camera: Camera, k: int) -> Camera:
    """The camera of ``camera``'s images reduced by ``k x k`` blocks (the remainder cropped)."""
    return Camera(fx=camera.fx / k, fy=camera.fy / k, cx=(camera.cx + 0.5) / k - 0.5, cy=(camera.cy + 0.5) / k - 0.5,
                  width=camera.width // k, height=camera.height // k)


def _offsets(a: np.ndarray, k: int):
    """The ``k * k`` strided views ``a[i::k, j::k]`` (cropped to whole blocks), row-major within
    the block: block element ``i * k + j`` of every block at once."""
    h, w = a.shape[0] // k, a.shape[1] // k
    for i in range(k):
        for j in range(k):
            yield a[i:h * k:k, j:w * k:k]


#: largest block size summed offset by offset, in the order the reshape summed (bit-identical
#: levels of the frames fitted before, 640x480 at 1/2 and 1/4); larger blocks (a photo of several
#: megapixels) sum whole rows first, which reads the image in order but adds in another order
EXACT_BLOCKS_UP_TO = 4


def _block_mean(a: np.ndarray, k: int) -> np.ndarray:
    """Mean of each ``k x k`` block, without copying ``a``.

    Up to :data:`EXACT_BLOCKS_UP_TO`: the block's elements added in row-major order, then divided
    by ``k * k``, the arithmetic of numpy's mean over the block axis (a sequential sum there, as
    that axis is not the innermost). Beyond: the ``k`` rows of each block row added first (``k``
    passes over contiguous rows; ``k * k`` strided views cost twice as much at ``k = 16``), then
    each block's ``k`` columns.
    """
    if k <= EXACT_BLOCKS_UP_TO:
        if a.ndim == 3:  # channel by channel: the same additions, each along a row, not 3 long
            return np.stack([_block_mean(a[:, :, c], k) for c in range(a.shape[2])], axis=2)
        views = _offsets(a, k)
        acc = np.array(next(views), dtype=np.float64)
        for v in views:
            acc += v
        acc /= k * k
        return acc
    h, w = a.shape[0] // k, a.shape[1] // k
    rows = np.zeros((h, w * k) + a.shape[2:], dtype=np.float64)
    for i in range(k):
        rows += a[i:h * k:k, :w * k]
    out = rows.reshape(h, w, k, *a.shape[2:]).sum(axis=2)
    out /= k * k
    return out


def _block_mean_u8(frame, k: int) -> np.ndarray:
    """Mean of each ``k x k`` block of a frame's 8-bit image, in [0, 1]: the block sums are exact
    integers (:meth:`~femtools.rgbd.photos.ColorFrame.block_sums`, made once per frame and ``k``),
    divided once. It reads the 1-byte pixels a photo was decoded to, an eighth of the float
    image's bytes."""
    return frame.block_sums(k) / (k * k * 255.0)


def _depth(depth: np.ndarray, k: int, edge_mm: float) -> np.ndarray:
    h, w = depth.shape[0] // k, depth.shape[1] // k
    if depth.strides == (0, 0) and np.isnan(depth.flat[0]):
        # a colour-only frame's one NaN broadcast (rgbd.photos.ColorFrame): no block has a measurement
        return np.broadcast_to(np.float64(np.nan), (h, w))
    if not np.isfinite(depth).any():
        return np.full((h, w), np.nan)
    total, n = np.zeros((h, w)), np.zeros((h, w), dtype=np.int64)
    hi, lo = np.full((h, w), -np.inf), np.full((h, w), np.inf)
    for v in _offsets(depth, k):
        valid = np.isfinite(v)
        n += valid
        total += np.where(valid, v, 0.0)
        np.maximum(hi, np.where(valid, v, -np.inf), out=hi)
        np.minimum(lo, np.where(valid, v, np.inf), out=lo)
    with np.errstate(invalid="ignore"):
        mean = total / np.maximum(n, 1)
        span = hi - lo
    keep = (n * 2 >= k * k) & (span <= edge_mm)
    return np.where(keep, mean, np.nan)


def downsample_frame(frame, scale: float, *, edge_mm: float = 20.0):
    """``frame`` at ``scale`` (1, 1/2, 1/4 ...) of its size (module docstring).

    Parameters
    ----------
    frame : Frame
    scale : float
        ``1 / k`` for an integer ``k``; 1 returns ``frame`` itself.
    edge_mm : float
        Largest depth span inside a block that is averaged, mm.

    Returns
    -------
    Frame
        Colour, depth, cameras and landmarks of the level.
    """
    k = block_factor(scale)
    if k == 1:
        return frame
    cc, dc = frame.color_camera, frame.depth_camera
    if cc.width // k < 8 or cc.height // k < 8:
        raise InputError(frame.source, f"a {cc.width}x{cc.height} image is too small for image scale {scale}")
    # a photo's or video's decoded pixels (rgbd.photos.ColorFrame)
    u8 = getattr(frame, "rgb8", None) is not None
    rgb = _block_mean_u8(frame, k) if u8 else np.clip(_block_mean(frame.rgb, k), 0.0, 1.0)
    depth = _depth(frame.depth, k, edge_mm)
    L = None if frame.landmarks is None else (np.asarray(frame.landmarks) + 0.5) / k - 0.5
    same = cc == dc
    changes = dict(rgb=rgb, depth=depth, color_camera=scale_camera(cc, k),
                   depth_camera=scale_camera(cc, k) if same else scale_camera(dc, k), landmarks=L)
    if hasattr(frame, "derived"):
        # a colour-only frame (rgbd.photos.ColorFrame): the level's images are made here from its
        # checked ones, not checked again; its rgb is no longer the 8-bit image's (rgb8 dropped)
        return frame.derived(rgb8=None, **changes)
    return replace(frame, **changes)
