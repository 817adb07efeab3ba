"""Samples of the photometric term (stage 5): the colour image prepared for sampling
(:class:`ColorImage`) and which pixels or surface points the term compares (:func:`color_samples`),
chosen per round from the ray-cast renderer and fixed during LM, by the rules of the appearance
fits' pixels (the face region, the occlusion test, an even subset: :mod:`.appearance_pixels`).
Split from :mod:`.photometric`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry.camera import Pose
from .appearance_pixels import drop_covered, even_subset, face_hits

__all__ = ["ColorImage", "ColorSamples", "SAMPLE_KINDS", "color_samples"]


# ---------------------------------------------------------------------------------------- image
class ColorImage:
    """A colour image ``rgb (h, w, 3)`` prepared once for sampling: blurred by ``smooth_px`` (Gaussian
    standard deviation, px; 0: none), then bilinear with its exact derivative."""

    def __init__(self, rgb: np.ndarray, smooth_px: float = 0.0):
        img = np.asarray(rgb, dtype=np.float64)
        if img.ndim != 3 or img.shape[2] != 3 or min(img.shape[:2]) < 2 or not np.isfinite(img).all():
            raise InputError("rgb", f"expected a finite (h, w, 3) image of at least 2x2, got {img.shape}")
        if smooth_px > 0:
            from scipy.ndimage import gaussian_filter

            img = gaussian_filter(img, sigma=(smooth_px, smooth_px, 0.0), mode="nearest")
        self.image = img
        self.shape = img.shape[:2]

    def sample(self, uv: np.ndarray, gradient: bool = True):
        """Bilinear colours at ``uv (k, 2)`` px (pixel centres at integers) and ``d colour / d uv``.

        Returns
        -------
        values : (k, 3) float64
        grad : (k, 3, 2) float64 or None
            The derivative of the interpolant itself (piecewise linear across a pixel cell); zero
            along a coordinate clamped at the image border, where the value is constant.
        """
        h, w = self.shape
        u = np.clip(uv[:, 0], 0.0, w - 1.0)
        v = np.clip(uv[:, 1], 0.0, h - 1.0)
        c0 = np.minimum(np.floor(u).astype(np.int64), w - 2)
        r0 = np.minimum(np.floor(v).astype(np.int64), h - 2)
        fu, fv = (u - c0)[:, None], (v - r0)[:, None]
        I = self.image
        i00, i01, i10, i11 = I[r0, c0], I[r0, c0 + 1], I[r0 + 1, c0], I[r0 + 1, c0 + 1]
        top, bottom = i00 + fu * (i01 - i00), i10 + fu * (i11 - i10)
        values = top + fv * (bottom - top)
        if not gradient:
            return values, None
        du = (i01 - i00) + fv * (i11 - i10 - i01 + i00)
        dv = bottom - top
        du *= (u == uv[:, 0])[:, None]
        dv *= (v == uv[:, 1])[:, None]
        return values, np.stack([du, dv], axis=2)


#: what a sample of the colour term is (:class:`PhotometricOptions.samples`)
SAMPLE_KINDS = ("pixel", "point", "vertex")


@dataclass(frozen=True, eq=False)
class ColorSamples:
    """The samples of the colour term, fixed during LM (:func:`color_samples`).

    Attributes
    ----------
    kind : str
        ``pixel``, ``point`` or ``vertex`` (module docstring).
    corners : (k, c) int64
        Vertices of each sample: the corners of the triangle a pixel sees (``c = 3``), or the
        vertex itself (``c = 1``).
    bary : (k, c) float64
        Their weights where the pixel's ray met the triangle (ones for vertices).
    pixels : (k,) int64
        Flat (row-major) image index of the pixel of each sample; -1 for vertices.
    weight : float
        Factor on the term's weight (``all / kept`` for a subsample).
    """

    kind: str
    corners: np.ndarray
    bary: np.ndarray
    pixels: np.ndarray
    weight: float = 1.0

    def __len__(self) -> int:
        return int(self.corners.shape[0])


def color_samples(renderer, V: np.ndarray, pose: Pose, region: np.ndarray, *, kind: str = "pixel",
                  min_view_cos: float = 0.3, max_samples: int = 0, margin_px: float = 1.0,
                  occluded=None) -> ColorSamples:
    """The samples of the colour term at the current shape and pose (visibility by ray cast).

    Parameters
    ----------
    renderer : Renderer
        Of the colour camera and the model's faces.
    V : (n, 3) float64, mm
        Model-frame vertices.
    pose : Pose
        Model to colour camera.
    region : (n,) bool
        Vertices that may be sampled (a pixel's triangle needs all three corners in it).
    kind : {"pixel", "point", "vertex"}
        ``pixel`` and ``point``: each hit pixel and the point its ray meets
        (:meth:`Renderer.cast`); ``vertex``: each visible, front-facing vertex
        (:meth:`Renderer.visible_vertices`).
    min_view_cos : float
        Keep samples whose normal makes ``cos >= min_view_cos`` with the ray to the camera.
    max_samples : int
        Keep at most this many, evenly spread in pixel (or vertex) order, the weight scaled by
        all / kept; 0: all.
    margin_px : float
        Keep samples projecting at least this far inside the image.
    occluded : callable ``(X (k, 3) mm) -> (k,) bool`` or None
        Drops the samples whose surface point it marks as covered (e.g.
        ``lambda X: depth_map.in_front(X, 10.0)``: the measured depth is in front of the model).

    Returns
    -------
    ColorSamples
    """
    if kind not in SAMPLE_KINDS:
        raise InputError("kind", f"{kind!r} is not one of {SAMPLE_KINDS}")
    region = np.asarray(region, bool)
    X = pose.apply(V)
    cam = renderer.camera
    h, w = cam.shape
    if kind == "vertex":
        from ..geometry.surface import vertex_normals

        keep = renderer.visible_vertices(V, pose, front_facing=True) & region
        N = pose.rotate(vertex_normals(V, renderer.F))
        corners, bary, P, pixels = np.arange(len(V))[:, None], np.ones((len(V), 1)), X, np.full(len(V), -1)
    else:
        hits = renderer.cast(V, pose)
        corners, bary = renderer.F[hits.hit_face], np.asarray(hits.hit_bary, np.float64)
        P, N, pixels = hits.hit_points, hits.hit_normal, np.asarray(hits.pixels, np.int64)
        keep = face_hits(hits, renderer.F, region)
    cos = -np.einsum("ij,ij->i", N, P) / np.linalg.norm(P, axis=1)
    uv = cam.project(P)
    keep &= (cos >= min_view_cos) & (uv[:, 0] >= margin_px) & (uv[:, 0] <= w - 1 - margin_px) & \
        (uv[:, 1] >= margin_px) & (uv[:, 1] <= h - 1 - margin_px)
    keep = drop_covered(keep, P, occluded)
    idx = np.flatnonzero(keep)
    weight = 1.0
    if 0 < max_samples < idx.size:
        sub = idx[even_subset(idx.size, max_samples)]
        idx, weight = sub, idx.size / sub.size
    return ColorSamples(kind=kind, corners=np.ascontiguousarray(corners[idx]), bary=np.ascontiguousarray(bary[idx]),
                        pixels=pixels[idx], weight=weight)
