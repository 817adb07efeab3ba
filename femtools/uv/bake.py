"""Texture baking: per-vertex values -> dense texture maps by barycentric rasterisation (II-B, Fig. 4).

The layout is rasterised **once** (:func:`rasterize`): every covered pixel centre gets the
triangle it falls in and its barycentric weights, and pixels within the dilation margin get
those of their nearest covered pixel. A :class:`Raster` is then a sparse ``(pixels, vertices)``
matrix with three weights per row, so each map (the mean albedo and every principal
component) costs one sparse product (:func:`bake`): 21 maps cost little more than one.

Image convention: ``(h, w, c)``, row 0 at the top. Pixel ``(row i, column j)`` has its centre
at ``u = (j + 0.5) / w``, ``v = 1 - (i + 0.5) / h`` (v up, as in OBJ/OpenGL texture
coordinates). :func:`sample_texture` reads a map back at UVs with the same convention.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..arrays import readonly_copy
from ..atomic import write_bytes
from ..errors import InputError

__all__ = ["Raster", "rasterize", "bake", "bake_vertex_maps", "dilation_fill", "sample_texture", "pixel_centres",
           "write_png", "to_uint8"]

#: Barycentric tolerance for a pixel centre on a triangle edge (shared edges: the triangle
#: holding the centre more deeply wins, so every centre is owned by exactly one triangle).
_EDGE_EPS = 1e-9
#: Candidate (pixel, triangle) pairs tested per chunk; bounds the rasteriser's temporaries.
_CHUNK = 2_000_000


def _size(size) -> tuple[int, int]:
    w, h = (int(size), int(size)) if np.ndim(size) == 0 else (int(size[0]), int(size[1]))
    if w < 2 or h < 2:
        raise InputError("texture_size", f"texture size must be >= 2 x 2 pixels, got {w} x {h}")
    return w, h


def pixel_centres(width: int, height: int) -> np.ndarray:
    """``(h, w, 2) float64``: the UV of every pixel centre (the module's convention)."""
    u = (np.arange(width) + 0.5) / width
    v = 1.0 - (np.arange(height) + 0.5) / height
    return np.stack(np.meshgrid(u, v), axis=-1)


@dataclass(frozen=True, eq=False)
class Raster:
    """Which triangle and barycentric weights each texture pixel takes its value from.

    Attributes
    ----------
    width, height : int
        Texture size in pixels.
    pixel : (k,) int64
        Flat (row-major) index of each pixel with a value, ascending.
    face : (k,) int64
        Triangle (row of the rasterised faces) each pixel interpolates.
    corners : (k, 3) int64
        That triangle's vertex indices (into the per-vertex values).
    bary : (k, 3) float64
        Weights of the corners at the pixel centre (dilated pixels: at their source pixel).
    covered : (h, w) bool
        Pixel centres inside a triangle (before dilation).
    dilated : (k,) bool
        Pixels filled by the dilation margin rather than covered.
    n_vertices : int
        Number of vertices the corners refer to.
    """

    width: int
    height: int
    pixel: np.ndarray
    face: np.ndarray
    corners: np.ndarray
    bary: np.ndarray
    covered: np.ndarray
    dilated: np.ndarray
    n_vertices: int

    def __post_init__(self):
        for name, dt in (("pixel", np.int64), ("face", np.int64), ("corners", np.int64), ("bary", np.float64),
                         ("covered", bool), ("dilated", bool)):
            object.__setattr__(self, name, readonly_copy(getattr(self, name), dt))

    @property
    def filled(self) -> np.ndarray:
        """``(h, w) bool``: pixels that receive a value (covered or dilated)."""
        m = np.zeros(self.width * self.height, dtype=bool)
        m[self.pixel] = True
        return m.reshape(self.height, self.width)

    def matrix(self):
        """The raster as a sparse ``(k, n_vertices)`` CSR matrix (three weights per row)."""
        import scipy.sparse as sp

        k = len(self.pixel)
        rows = np.repeat(np.arange(k), 3)
        return sp.csr_matrix((self.bary.ravel(), (rows, self.corners.ravel())), shape=(k, self.n_vertices))


def rasterize(uv, F, size=1024, *, dilation_px: int = 8) -> Raster:
    """Rasterise a UV layout: per pixel centre, the triangle and barycentric weights.

    Vectorised over the triangles' pixel bounding boxes (:func:`_box_candidates`): every candidate
    pixel centre in a triangle's box is tested with its barycentric coordinates; a pixel two
    triangles hold (a shared edge, an overlap) goes to the one holding it more deeply.

    Parameters
    ----------
    uv : (k, 2) float64, in [0, 1]^2
    F : (m, 3) int64
        Faces indexing ``uv``.
    size : int or (width, height)
        Texture size in pixels.
    dilation_px : int
        Margin (pixels) filled around the covered area from the nearest covered pixel, so
        bilinear and mip-mapped lookups at chart borders do not bleed in the background.

    Returns
    -------
    Raster
    """
    w, h = _size(size)
    if dilation_px < 0:
        raise InputError("dilation_px", f"must be >= 0, got {dilation_px}")
    uv = np.asarray(uv, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if uv.ndim != 2 or uv.shape[1] != 2 or not np.isfinite(uv).all():
        raise InputError("uv", f"expected finite (k, 2) UVs, got shape {uv.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or (F.size and (F.min() < 0 or F.max() >= len(uv))):
        raise InputError("F", f"expected (m, 3) faces indexing {len(uv)} UVs")
    # pixel space: centres at integer coordinates, y down
    P = np.stack([uv[:, 0] * w - 0.5, (1.0 - uv[:, 1]) * h - 0.5], 1)
    A, B, C = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    d = (B[:, 0] - A[:, 0]) * (C[:, 1] - A[:, 1]) - (B[:, 1] - A[:, 1]) * (C[:, 0] - A[:, 0])
    lo = np.ceil(np.minimum(np.minimum(A, B), C) - 1e-9)
    hi = np.floor(np.maximum(np.maximum(A, B), C) + 1e-9)
    lo = np.clip(lo, 0, [w - 1, h - 1]).astype(np.int64)
    hi = np.clip(hi, -1, [w - 1, h - 1]).astype(np.int64)
    bw = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    bh = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    bw = np.where(np.abs(d) > 1e-18, bw, 0)
    pix, face, bary = _box_candidates(A, B, C, d, lo, bw, bh, w, h)
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum(1, keepdims=True)

    covered = np.zeros(h * w, dtype=bool)
    covered[pix] = True
    covered = covered.reshape(h, w)
    dilated = np.zeros(len(pix), dtype=bool)
    if dilation_px > 0 and pix.size and not covered.all():
        from scipy import ndimage

        dist, (si, sj) = ndimage.distance_transform_edt(~covered, return_indices=True)
        ring = (~covered) & (dist <= dilation_px)
        src = si[ring] * w + sj[ring]
        row = np.searchsorted(pix, src)  # every source is a covered pixel, so present in pix
        new = np.flatnonzero(ring.ravel())
        pix = np.concatenate([pix, new])
        face = np.concatenate([face, face[row]])
        bary = np.concatenate([bary, bary[row]])
        dilated = np.concatenate([dilated, np.ones(len(new), dtype=bool)])
        order = np.argsort(pix, kind="stable")
        pix, face, bary, dilated = pix[order], face[order], bary[order], dilated[order]
    return Raster(width=w, height=h, pixel=pix, face=face, corners=F[face], bary=bary, covered=covered,
                  dilated=dilated, n_vertices=len(uv))


def _box_candidates(A, B, C, d, lo, bw, bh, w: int, h: int):
    """``(pixel, face, bary)``, one row per covered pixel (ascending): the owner of each pixel centre.

    The triangles are grouped by the shape of their pixel box, so each group's candidates are one
    broadcast ``(g, bh, bw)`` block: no per-candidate gather of the triangle's corners, which is what
    made a flat candidate list slow. A pixel more than one triangle holds goes to the triangle whose
    smallest barycentric is largest (the deepest), the lowest triangle index on a tie; found by two
    scatter reductions over the image instead of a sort of every candidate. The arithmetic per
    candidate is the flat list's, so the owners and weights are the same.
    """
    hw = h * w
    key = bw * (h + 1) + bh
    live = np.flatnonzero((bw > 0) & (bh > 0))
    live = live[np.argsort(key[live], kind="stable")]
    _, starts = np.unique(key[live], return_index=True)
    parts = []
    for g in np.split(live, starts[1:]) if live.size else ():
        gw, gh = int(bw[g[0]]), int(bh[g[0]])
        step = max(1, _CHUNK // (gw * gh))
        for s in range(0, len(g), step):
            parts.append(_box_block(g[s:s + step], gw, gh, A, B, C, d, lo, w))
    if not parts:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    pix, tri, bary, score = (np.concatenate(x) for x in zip(*parts))
    best = np.full(hw, -np.inf)
    np.maximum.at(best, pix, score)
    deep = np.flatnonzero(score == best[pix])
    owner = np.full(hw, np.iinfo(np.int64).max)
    np.minimum.at(owner, pix[deep], tri[deep])
    win = deep[owner[pix[deep]] == tri[deep]]  # one per pixel: a triangle holds a pixel at most once
    slot = np.full(hw, -1, dtype=np.int64)
    slot[pix[win]] = win
    pixel = np.flatnonzero(slot >= 0)
    row = slot[pixel]
    return pixel, tri[row], bary[row]


def _box_block(g, gw: int, gh: int, A, B, C, d, lo, w: int):
    """The candidates of triangles ``g`` whose pixel boxes are all ``gw x gh``: ``(pix, tri, bary, score)``
    of the centres inside (within :data:`_EDGE_EPS`)."""
    px = lo[g, 0][:, None, None] + np.arange(gw)[None, None, :]  # (g, 1, gw)
    py = lo[g, 1][:, None, None] + np.arange(gh)[None, :, None]  # (g, gh, 1)
    Ax, Ay = A[g, 0][:, None, None], A[g, 1][:, None, None]
    dd = d[g][:, None, None]
    qx, qy = px - Ax, py - Ay
    lb = (qx * (C[g, 1][:, None, None] - Ay) - qy * (C[g, 0][:, None, None] - Ax)) / dd
    lc = ((B[g, 0][:, None, None] - Ax) * qy - (B[g, 1][:, None, None] - Ay) * qx) / dd
    la = 1.0 - lb - lc
    score = np.minimum(np.minimum(la, lb), lc)
    keep = score >= -_EDGE_EPS
    tri = np.broadcast_to(g[:, None, None], keep.shape)[keep]
    pix = (np.broadcast_to(py, keep.shape) * w + np.broadcast_to(px, keep.shape))[keep]
    return pix, tri, np.stack([la[keep], lb[keep], lc[keep]], 1), score[keep]


def bake(raster: Raster, values, *, fill: float = 0.0, dtype=np.float32, matrix=None) -> np.ndarray:
    """Bake per-vertex values into a texture map through a :class:`Raster`.

    Parameters
    ----------
    raster : Raster
    values : (n, c) or (n,) float
        One row per vertex the raster's corners refer to (RGB albedo, a component).
    fill : float
        Value of pixels outside the covered area and the dilation margin.
    dtype : numpy dtype
        Of the returned map.
    matrix : scipy.sparse matrix, optional
        ``raster.matrix()`` when baking many maps (built once by the caller).

    Returns
    -------
    (h, w, c) or (h, w) array of ``dtype``
    """
    x = np.asarray(values)
    if x.shape[:1] != (raster.n_vertices,):
        raise InputError("values", f"expected {raster.n_vertices} rows (one per vertex), got shape {x.shape}")
    flat = x.reshape(raster.n_vertices, -1).astype(np.float64, copy=False)
    W = raster.matrix() if matrix is None else matrix
    out = np.full((raster.width * raster.height, flat.shape[1]), fill, dtype=dtype)
    out[raster.pixel] = W @ flat
    return out.reshape((raster.height, raster.width) + x.shape[1:])


def bake_vertex_maps(raster: Raster, mean, basis, *, components=None):
    """Yield the baked mean map, then one map per principal component.

    Parameters
    ----------
    raster : Raster
    mean : (n, 3) float
    basis : (3n, M) float
        Columns in the ``r0, g0, b0, r1, ...`` order (BFM's).
    components : int, optional
        Bake the first ``components`` columns (default: all).

    Yields
    ------
    (name, (h, w, 3) float32)
        ``("mean", ...)`` then ``("pc_000", ...)``, ...
    """
    W = raster.matrix()
    yield "mean", bake(raster, mean, matrix=W)
    basis = np.asarray(basis)
    M = basis.shape[1] if components is None else min(int(components), basis.shape[1])
    for k in range(M):
        yield f"pc_{k:03d}", bake(raster, basis[:, k].reshape(-1, 3), matrix=W)


def dilation_fill(image, mask, margin_px: int) -> np.ndarray:
    """Fill pixels within ``margin_px`` of ``mask`` from their nearest masked pixel.

    Parameters
    ----------
    image : (h, w) or (h, w, c) array
    mask : (h, w) bool
        Pixels holding values.
    margin_px : int

    Returns
    -------
    array like ``image`` (a new array; outside the margin unchanged)
    """
    from scipy import ndimage

    img = np.array(image, copy=True)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != img.shape[:2]:
        raise InputError("mask", f"shape {mask.shape} does not match the image {img.shape[:2]}")
    if margin_px <= 0 or not mask.any() or mask.all():
        return img
    dist, (si, sj) = ndimage.distance_transform_edt(~mask, return_indices=True)
    ring = (~mask) & (dist <= margin_px)
    img[ring] = img[si[ring], sj[ring]]
    return img


def sample_texture(texture, uv) -> np.ndarray:
    """Bilinear lookup of a texture map at UVs (the module's pixel-centre convention).

    Parameters
    ----------
    texture : (h, w) or (h, w, c) float
    uv : (k, 2) float in [0, 1]

    Returns
    -------
    (k,) or (k, c) float64
    """
    from scipy import ndimage

    tex = np.asarray(texture, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    if tex.ndim not in (2, 3) or uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError("texture", f"expected (h, w[, c]) texture and (k, 2) uv, got {tex.shape}, {uv.shape}")
    h, w = tex.shape[:2]
    coords = np.stack([(1.0 - uv[:, 1]) * h - 0.5, uv[:, 0] * w - 0.5])
    chans = tex[..., None] if tex.ndim == 2 else tex
    out = np.stack([ndimage.map_coordinates(chans[..., c], coords, order=1, mode="nearest")
                    for c in range(chans.shape[2])], 1)
    return out[:, 0] if tex.ndim == 2 else out


def to_uint8(image) -> np.ndarray:
    """``(h, w, 3)`` float in [0, 1] -> uint8, rounded.

    BFM colours are display-encoded (camera sRGB) values, so no transfer function is applied:
    the PNG holds the albedo as it is stored, tagged as sRGB.
    """
    a = np.array(image, dtype=np.float64)  # a copy, then in place: no temporary per operation
    np.clip(a, 0.0, 1.0, out=a)
    a *= 255.0
    return np.round(a, out=a).astype(np.uint8)


def write_png(path: str | os.PathLike, image, *, compress_level: int = 6) -> Path:
    """Write an ``(h, w, 3)`` float [0, 1] or uint8 image as an 8-bit sRGB PNG, atomically.

    ``compress_level`` is zlib's (0-9, Pillow's default 6); the pixels do not depend on it, only
    the file's size and the time to write it."""
    from PIL import Image

    img = np.asarray(image)
    arr = img if img.dtype == np.uint8 else to_uint8(img)
    buf = io.BytesIO()
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InputError(path, f"expected an (h, w, 3) RGB image, got shape {arr.shape}")
    Image.fromarray(np.ascontiguousarray(arr)).save(buf, format="PNG", pnginfo=_srgb_info(),
                                                    compress_level=int(compress_level))
    return write_bytes(path, buf.getvalue())


def _srgb_info():
    from PIL import PngImagePlugin

    info = PngImagePlugin.PngInfo()
    # the sRGB chunk (rendering intent 0, perceptual) tells viewers the values are sRGB-encoded
    info.add(b"sRGB", b"\x00")
    return info
