"""Image operations of the fit's texture (:mod:`.texture`), in numpy: bilinear lookup, a bounded exact
distance transform (and the distance to a render's silhouette and depth edges), a zero-padded Gaussian
blur on blocks of texels, the Laplacian (and an image's sharpness by it).

Why not ``scipy.ndimage`` (which has them all): a one-frame ``femtools fit`` imports nothing else of it,
and its import costs the command more than these operations do at the sizes the texture uses (a
640x480 image, the seen region of a 1024^2 atlas, the atlas at a quarter of its resolution). Each
function says which ``scipy.ndimage`` call it matches, and to what.
"""

from __future__ import annotations

import numpy as np

__all__ = ["bilinear", "bounded_distance", "edge_distance", "gaussian_blur", "smooth_texels", "laplacian", "sharpness"]


def bilinear(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """``(k, c)``: bilinear samples of an ``(h, w, c)`` image at pixel positions ``xy (k, 2)`` (x, y),
    clamped at the border (``ndimage.map_coordinates(..., order=1, mode="nearest")``, to rounding)."""
    img = np.asarray(image, np.float64)
    h, w, c = img.shape
    x, y = np.asarray(xy[:, 0], np.float64), np.asarray(xy[:, 1], np.float64)
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    c0, c1 = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)
    r0, r1 = np.clip(y0, 0, h - 1) * w, np.clip(y0 + 1, 0, h - 1) * w
    flat = img.reshape(h * w, c)

    def at(i):  # np.take of whole rows: several times faster than fancy indexing them
        return np.take(flat, i, axis=0)

    a, b = at(r0 + c0), at(r1 + c0)
    top = a + fx * (at(r0 + c1) - a)
    bottom = b + fx * (at(r1 + c1) - b)
    return top + fy * (bottom - top)


def bounded_distance(features: np.ndarray, radius: float) -> np.ndarray:
    """``(h, w) float64``: the Euclidean distance (pixels) of each pixel to the nearest ``True`` of
    ``features (h, w) bool``, exact up to ``radius``; beyond it some value above ``radius`` (inf far off).

    ``ndimage.distance_transform_edt(~features)`` clipped at ``radius``: the exact row distance ``g`` of
    each pixel (nearest feature left and right, by running maxima), then ``d^2 = min_dy dy^2 +
    g(y + dy)^2`` over ``|dy| <= radius`` (the transform's separable form, cut where it cannot matter).
    """
    F = np.asarray(features, bool)
    h, w = F.shape
    r = int(np.ceil(radius)) + 1
    x = np.arange(w, dtype=np.float64)
    left = np.maximum.accumulate(np.where(F, x, -np.inf), axis=1)
    right = np.minimum.accumulate(np.where(F, x, np.inf)[:, ::-1], axis=1)[:, ::-1]
    g = np.minimum(x - left, right - x)
    g2 = np.full((h + 2 * r, w), np.inf)
    g2[r:r + h] = np.minimum(g, r) ** 2  # beyond r the value only has to stay beyond r
    d2 = g2[r:r + h].copy()
    for dy in range(1, r + 1):
        np.minimum(d2, g2[r - dy:r - dy + h] + dy * dy, out=d2)
        np.minimum(d2, g2[r + dy:r + dy + h] + dy * dy, out=d2)
    out = np.sqrt(d2)
    out[out >= r] = np.inf
    return out


def gaussian_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """``(h, w, c)``: an image blurred by a Gaussian of ``sigma`` pixels over its first two axes, zero
    outside (``ndimage.gaussian_filter(image, (sigma, sigma, 0), mode="constant")``: the same kernel,
    truncated at 4 sigma)."""
    img = np.asarray(image, np.float64)
    R = int(4.0 * sigma + 0.5)
    t = np.arange(-R, R + 1)
    k = np.exp(-0.5 * (t / sigma) ** 2)
    k /= k.sum()
    h, w = img.shape[:2]
    p = np.pad(img, [(R, R)] + [(0, 0)] * (img.ndim - 1))
    rows = sum(kj * p[j:j + h] for j, kj in enumerate(k))
    p = np.pad(rows, [(0, 0), (R, R)] + [(0, 0)] * (img.ndim - 2))
    return sum(kj * p[:, j:j + w] for j, kj in enumerate(k))


def smooth_texels(pixel: np.ndarray, width: int, height: int, values: np.ndarray, sigma: float,
                  at: np.ndarray) -> np.ndarray:
    """``(len(at), c)``: texel values ``(k, c)`` at flat pixels ``pixel (k,)`` of a ``width x height`` atlas,
    blurred by a Gaussian of ``sigma`` texels (zero where no texel is), read back at the texels ``at``.

    The blur is smooth at the scale of ``sigma``, so it is computed on the atlas averaged over blocks of
    ``f x f`` texels (``f ~ sigma / 3``, the Gaussian narrowed by the block's own variance) and read back
    bilinearly: ``f^2`` times fewer pixels to filter, within a few thousandths of the full-resolution
    blur of the feathering weights (a normalised convolution: the ratio of two such blurs).
    """
    v = np.asarray(values, np.float64)
    f = max(1, int(sigma // 3))
    lh, lw = -(-height // f), -(-width // f)
    rows, cols = np.divmod(np.asarray(pixel, np.int64), width)
    cell = (rows // f) * lw + cols // f
    low = np.stack([np.bincount(cell, v[:, j], minlength=lh * lw) for j in range(v.shape[1])], 1) / (f * f)
    s = np.sqrt(max(sigma ** 2 - (f * f - 1) / 12.0, 0.25)) / f
    low = gaussian_blur(low.reshape(lh, lw, -1), s)
    xy = np.stack([(cols[at] + 0.5) / f - 0.5, (rows[at] + 0.5) / f - 0.5], 1)
    return bilinear(low, xy)


def laplacian(image: np.ndarray) -> np.ndarray:
    """``(h, w)``: the 5-point Laplacian of a 2-D image, mirrored at the border (``ndimage.laplace``)."""
    p = np.pad(np.asarray(image, np.float64), 1, mode="symmetric")
    return p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:] - 4.0 * p[1:-1, 1:-1]


def edge_distance(mask: np.ndarray, depth: np.ndarray, edge_mm: float, radius: float) -> np.ndarray:
    """``(h, w)`` distance in pixels from each pixel to the nearest pixel outside ``mask`` (a render's
    silhouette) or at a jump of ``depth`` over ``edge_mm`` between neighbours (exact up to ``radius``,
    above it beyond)."""
    z = np.where(mask, depth, np.inf)
    edge = ~mask
    with np.errstate(invalid="ignore"):
        jump_x = np.abs(np.diff(z, axis=1)) > edge_mm
        jump_y = np.abs(np.diff(z, axis=0)) > edge_mm
    # the pixel on the far side of a jump is the one that mixes colours; marking both sides is simpler
    # and costs one pixel of the near side, which silhouette_px covers anyway
    edge[:, 1:] |= jump_x
    edge[:, :-1] |= jump_x
    edge[1:] |= jump_y
    edge[:-1] |= jump_y
    if not edge.any():
        return np.full(edge.shape, np.inf)
    return bounded_distance(edge, radius)


def sharpness(rgb: np.ndarray, mask: np.ndarray) -> float:
    """The variance of the grey image's :func:`laplacian` over the bounding box of ``mask`` (0 for fewer
    than 9 pixels)."""
    rows, cols = np.nonzero(mask)
    if rows.size < 9:
        return 0.0
    grey = np.asarray(rgb[rows.min():rows.max() + 1, cols.min():cols.max() + 1], np.float64).mean(axis=2)
    return float(np.var(laplacian(grey)))
