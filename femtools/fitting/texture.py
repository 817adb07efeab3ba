"""The face's own texture from a fitted frame, in the model's UV atlas (issue 21), as eos's isomap
and beyond: lit, de-lit by the fitted SH lighting, and completed by the fitted PCA albedo.

For one mesh the atlas is rasterised once (:func:`texture_atlas`: texel -> triangle and
barycentric weights, through :func:`femtools.uv.bake.rasterize`); per frame every texel's 3-D point
is projected into the colour camera (:func:`frame_texture`) and kept when the fitted surface is
seen there:

- **visible**: the ray-cast renderer's depth at the texel's pixel is within
  ``depth_tolerance_mm`` of the texel's own depth (:class:`~femtools.geometry.raycast.Renderer`:
  the depth test leaves out what the fitted mesh hides, as the far cheek behind the nose), and the
  measured depth does not lie more than ``occlusion_mm`` in front of it (a hand, hair);
- **not grazing**: the cosine between the texel's normal and the viewing ray is at least
  ``min_view_cos``;
- **not at the silhouette**: at least ``silhouette_px`` image pixels from the rendered silhouette
  or a depth edge of the render (a jump over ``edge_mm`` between neighbouring pixels), where a pixel
  mixes face and background;
- **not saturated**, and lit (the fitted irradiance above :data:`MIN_IRRADIANCE`).

The per-texel **confidence** (``texture_confidence.png``) is the product of a view term (0 at
``min_view_cos``, 1 facing the camera), a silhouette term (0 at ``silhouette_px``, 1 from
``silhouette_px + feather_px``) and a resolution term (image pixels per mm at the texel, ``f / z``,
relative to ``full_px_per_mm``, at most 1).

**De-lit**: the image colour divided by the fitted SH irradiance at the texel (interpolated from
the vertices' irradiance, as the renderer and the fit's ``vertex`` shading form the image; at the
texel's own normal with ``pixel`` shading). The fitted SH irradiance is >= 0 towards the camera and
the albedo in [0, 1] (:mod:`.appearance_bounds`), so the division is safe where it is positive.

**The albedo / light scale ambiguity**: ``image = albedo x irradiance`` holds for ``g albedo`` and
``irradiance / g`` alike, per colour channel. The de-lit colours are put in the albedo model's
colour scale by one gain per channel, the weighted least-squares match of the de-lit texels to the
fitted PCA albedo over the visible face-region texels (:func:`channel_gain`); a fit whose lighting
and albedo agree gives gains near 1.

**Completed** (``texture.png``): ``T = P + C`` with ``P`` the fitted PCA albedo baked in the atlas
(the uv stage's maps) and ``C`` the correction towards the de-lit texture ``D`` (after the gain):
``C = c (D - P) + (1 - c) G`` on seen texels of blend weight ``c`` (view x silhouette, fading in
over ``blend_texels / 4`` texels from the nearest texel not seen, where an occluder or the depth test
cuts the seen region with no fall of the confidence), where ``G`` is the confidence-
weighted local mean of ``D - P`` (a normalised Gaussian convolution of width ``blend_texels / 2``, on
the atlas averaged over blocks of texels: the weights are smooth at that scale),
and outside the seen region ``G`` fading linearly to 0 over ``blend_texels`` texels. So a texel
seen head-on holds its de-lit colour, a texel no one saw and far from the seen ones holds the PCA
albedo exactly, and between them the difference changes smoothly: no edge where the seen region
ends (:func:`seam_step` measures the colour step across it). Texels of the atlas the model's
triangles do not cover keep the PCA maps' values.

Texture images are in the uv stage's convention (row 0 at ``v = 1``, :mod:`femtools.uv.bake`) and
the PCA maps' size.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from ..errors import InputError, OptionsError
from ..options import opt
from .texture_images import bilinear, bounded_distance, edge_distance, sharpness, smooth_texels

__all__ = ["TextureOptions", "TextureAtlas", "FrameTexture", "TEXTURE_FILES", "texture_atlas", "frame_texture",
           "channel_gain", "complete_texture", "seam_step", "pca_texture", "level_atlas", "level_atlas_check",
           "MIN_IRRADIANCE"]

#: the fit's texture files (``femtools fit`` writes them beside ``fit.obj``)
TEXTURE_FILES = {"texture": "texture.png", "lit": "texture_lit.png", "confidence": "texture_confidence.png",
                 "albedo_pca": "albedo_pca.png", "record": "texture.json"}
#: irradiance (per channel, in the albedo's scale) below which a texel is not de-lit: the colour
#: there is mostly noise over a near-zero divisor
MIN_IRRADIANCE = 0.03
#: a channel at or above this in the image is saturated: its de-lit value would be too dark
_SATURATED = 254.5 / 255


@dataclass(frozen=True, kw_only=True)
class TextureOptions:
    """The face's own texture (module docstring): which texels count as seen, their weights, the blend."""

    enabled: bool = opt(True, "write the face's own texture (texture.png de-lit and completed, texture_lit.png, "
                              "texture_confidence.png; needs the build's uv stage); false: the PCA albedo only")
    min_view_cos: float = opt(0.3, "texels whose normal makes a cosine below this with the viewing ray are "
                                   "left out (grazing); the view weight rises from 0 there to 1 facing the "
                                   "camera", min=0, lt=1)
    silhouette_px: float = opt(2.0, "texels nearer than this to the rendered silhouette or a depth edge of "
                                    "the fit are left out, px of the image", min=0)
    feather_px: float = opt(6.0, "the silhouette weight rises from 0 to 1 over this many image pixels beyond "
                                 "silhouette_px", gt=0)
    edge_mm: float = opt(15.0, "a jump in the rendered depth larger than this between neighbouring pixels counts "
                               "as a silhouette (the nose over the cheek), mm", gt=0)
    depth_tolerance_mm: float = opt(2.0, "a texel is visible when the ray-cast depth at its pixel is within "
                                         "this of its own depth (the renderer's depth test), mm", gt=0)
    occlusion_mm: float = opt(10.0, "a texel whose measured depth lies more than this in front of it is "
                                    "occluded (a hand, hair), mm; 0: no test", min=0)
    full_px_per_mm: float = opt(0.5, "image pixels per mm of the surface at which the resolution weight "
                                     "reaches 1 (nearer or larger images weigh no more)", gt=0)
    blend_texels: float = opt(24.0, "width of the blend between the de-lit texture and the PCA albedo outside "
                                    "the seen region, texels of the atlas", gt=0)
    min_coverage: float = opt(0.3, "a frame seeing less than this share of the face region's texels still "
                                   "writes its texture, with a warning", min=0, max=1)
    relight: bool = opt(True, "de-light with the SH lighting solved again on the seen face texels against the "
                              "PCA albedo plus a smooth residual (femtools.fitting.texture_light); false: the "
                              "fit's own light")
    max_frames: int = opt(24, "most frames of a sequence fused into its texture (spread evenly over the "
                              "sequence); 0: every fitted frame", min=0)

    def __post_init__(self):
        if not 0 <= self.min_view_cos < 1:
            raise OptionsError("texture min_view_cos must be in [0, 1)")
        if not (self.feather_px > 0 and self.edge_mm > 0 and self.depth_tolerance_mm > 0
                and self.full_px_per_mm > 0 and self.blend_texels > 0):
            raise OptionsError("texture feather_px, edge_mm, depth_tolerance_mm, full_px_per_mm and blend_texels "
                               "must be > 0")


# ------------------------------------------------------------------------------------------ atlas
@dataclass(frozen=True, eq=False)
class TextureAtlas:
    """The model's UV atlas rasterised for one mesh: per covered texel its triangle and weights.

    Attributes
    ----------
    width, height : int
        Texture size in pixels (the uv stage's maps').
    faces : (m, 3) int64
        The mesh's triangles (model vertices).
    pixel : (k,) int64
        Flat (row-major) index of each covered texel.
    corners : (k, 3) int64
        Vertices of its triangle.
    bary : (k, 3) float64
        Their weights at the texel centre.
    region : (k,) bool
        Texels of the face region (the weights' majority of region vertices).
    face : (k,) int64, optional
        Each texel's triangle (a row of ``faces``); None: not known (every texel taken as facing the
        camera by :func:`frame_texture`'s restriction).
    """

    width: int
    height: int
    faces: np.ndarray
    pixel: np.ndarray
    corners: np.ndarray
    bary: np.ndarray
    region: np.ndarray
    face: np.ndarray | None = None

    @property
    def n_texels(self) -> int:
        return len(self.pixel)

    @cached_property
    def _weights(self):
        """The texels' weights as a sparse ``(k, n)`` CSR matrix, three per row: one product per
        :meth:`points` instead of a gather of every texel's three corners."""
        import scipy.sparse as sp

        k = self.n_texels
        n = int(self.faces.max()) + 1 if self.faces.size else 0
        return sp.csr_matrix((self.bary.ravel(), self.corners.ravel(), np.arange(0, 3 * k + 1, 3)), shape=(k, n))

    def points(self, V: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """``(k, c)``: per-vertex values ``V (n, c)`` (positions, normals, colours) at the texels; ``rows``
        (texel indices): at those texels only, ``(len(rows), c)``."""
        W = self._weights if rows is None else self._weights[rows]
        # its columns end at the last vertex a face uses: later rows of V weigh nothing
        return W @ np.asarray(V, np.float64)[:W.shape[1]]

    def image(self, values: np.ndarray, fill=0.0, base: np.ndarray | None = None) -> np.ndarray:
        """``(h, w[, c]) float64``: texel values ``(k[, c])`` placed in the atlas over ``base`` (or ``fill``)."""
        v = np.asarray(values, np.float64)
        shape = (self.height * self.width,) + v.shape[1:]
        img = np.full(shape, fill, np.float64) if base is None else np.array(base, np.float64).reshape(shape)
        img[self.pixel] = v
        return img.reshape((self.height, self.width) + v.shape[1:])

    def texels(self, image: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """``(k[, c]) float64``: an atlas image's values at the covered texels (``rows``: at those only)."""
        img = np.asarray(image)
        flat = img.reshape((self.height * self.width,) + img.shape[2:])
        pixel = self.pixel if rows is None else self.pixel[rows]
        return np.asarray(np.take(flat, pixel, axis=0), np.float64)  # take: faster than indexing rows


def texture_atlas(uv: np.ndarray, faces: np.ndarray, size: tuple[int, int], region: np.ndarray | None = None,
                  faces_uv: np.ndarray | None = None) -> TextureAtlas:
    """Rasterise the atlas of a mesh once (:func:`femtools.uv.bake.rasterize`, no dilation).

    Parameters
    ----------
    uv : (n, 2) or (t, 2) float64
        Texture coordinates in [0, 1]^2: per vertex (``faces_uv`` None), or the rows ``faces_uv`` index
        (a :class:`~femtools.uv.atlas.ModelAtlas`'s ``uv``: per corner, split at the charts' seams).
    faces : (m, 3) int64
        The mesh's triangles (model vertices).
    size : (width, height)
        Texture size in pixels (the uv stage's maps).
    region : (n,) bool, optional
        The face region's vertices (all when None).
    faces_uv : (m, 3) int64, optional
        Rows of ``uv`` at each face's corners (the atlas's); None: ``faces``.

    Returns
    -------
    TextureAtlas
        Its ``corners`` are model vertices, whatever row of ``uv`` each texel's triangle was laid out with.
    """
    from ..uv.bake import rasterize

    uv = np.asarray(uv, np.float64)
    F = np.asarray(faces, np.int64)
    Fuv = F if faces_uv is None else np.asarray(faces_uv, np.int64)
    if Fuv.shape != F.shape:
        raise InputError("faces_uv", f"expected {F.shape} rows of the UVs, one per face corner, got {Fuv.shape}")
    n = len(uv) if faces_uv is None else len(region) if region is not None else int(F.max(initial=-1)) + 1
    reg = np.ones(n, bool) if region is None else np.asarray(region, bool)
    if reg.shape != (n,) or F.size and F.max() >= n:
        raise InputError("region", f"expected ({n},) bool, one per vertex of the faces, got shape {reg.shape}")
    r = rasterize(uv, Fuv, size, dilation_px=0)
    pixel, face, bary = r.pixel, r.face, r.bary
    face_tris = reg[F].all(axis=1)
    if face_tris.any() and not face_tris.all() and _lost_texels(uv, Fuv, face_tris, r):
        # where triangles overlap in UV (a layout folded beyond the donor), the face region's own
        # triangles own the texel: the face is what the texture is for; a one-to-one atlas has no overlap
        # and this changes nothing
        rf = rasterize(uv, Fuv[face_tris], size, dilation_px=0)
        keep = ~np.isin(pixel, rf.pixel)
        order = np.argsort(np.concatenate([pixel[keep], rf.pixel]), kind="stable")
        pixel = np.concatenate([pixel[keep], rf.pixel])[order]
        face = np.concatenate([face[keep], np.flatnonzero(face_tris)[rf.face]])[order]
        bary = np.concatenate([bary[keep], rf.bary])[order]
    corners = F[face]
    in_region = np.einsum("kj,kj->k", bary, reg[corners].astype(np.float64)) >= 0.5
    return TextureAtlas(width=r.width, height=r.height, faces=F, pixel=pixel, corners=corners, bary=bary,
                        region=in_region, face=face)


def _lost_texels(uv, F, face_tris, raster) -> bool:
    """Whether the face region's triangles own fewer texels than their UV area holds (by more than their
    edges' share): other triangles overlap them in UV. Saves the second rasterisation of a one-to-one atlas."""
    P = uv * [raster.width, raster.height]
    a, b, c = (P[F[face_tris, j]] for j in range(3))
    area = 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    owned = np.isin(raster.face, np.flatnonzero(face_tris)).sum()
    return owned < 0.99 * area.sum()


def level_atlas_check(build, level) -> None:
    """Raise the InputError of a build without a uv stage (or a level without UVs), naming what to run."""
    if build.texture_dir is None or level.uv is None:
        raise InputError(Path(build.directory) / "uv", "missing: the build has no uv stage, so no UV atlas to "
                         "write a texture in (run `femtools uv DONOR BUILD/transfer BUILD/uv`, then `femtools "
                         "decimate`, or `femtools build` with a donor; or --set texture_enabled=false)")


def level_atlas(build, level) -> TextureAtlas:
    """The atlas of a build's level (its faces, its UVs, its face region), at the uv maps' size: the
    level's :class:`~femtools.uv.atlas.ModelAtlas` (per corner, so no triangle beside a seam samples
    across charts) where the build has one, its per-vertex UVs otherwise.

    Raises
    ------
    InputError
        The build has no uv stage (or the level no UVs): naming what to run (:func:`level_atlas_check`).
    """
    level_atlas_check(build, level)
    h, w = _map_shape(build.texture_dir)
    a = getattr(level, "atlas", None)
    if a is None:
        return texture_atlas(level.uv, level.faces, (w, h), level.face_region)
    return texture_atlas(a.uv, level.faces, (w, h), level.face_region, faces_uv=a.faces_uv)


def _map_shape(texture_dir) -> tuple[int, int]:
    from ..uv.artifacts import read_uv

    return tuple(read_uv(texture_dir).texture_mean(mmap=True).shape[:2])


def pca_texture(build, albedo_coeffs) -> np.ndarray:
    """``(h, w, 3) float32``: the PCA albedo of ``albedo_coeffs`` baked in the atlas (the uv maps)."""
    from ..transfer.sample import albedo_textures
    from ..uv.artifacts import read_uv

    return albedo_textures(read_uv(build.texture_dir), np.asarray(albedo_coeffs, np.float64)[None])[0]


# ------------------------------------------------------------------------------------ one frame
@dataclass(frozen=True, eq=False)
class FrameTexture:
    """What one frame shows of the atlas (:func:`frame_texture`); texel arrays follow the atlas.

    Attributes
    ----------
    lit : (k, 3) float64
        Image colour at the seen texels, NaN elsewhere.
    irradiance : (k, 3) float64
        Fitted SH irradiance at the texels (NaN where not in front of the camera).
    delit : (k, 3) float64
        ``lit / irradiance`` at the seen texels (before any gain), NaN elsewhere.
    confidence : (k,) float64 in [0, 1]
        0 where not seen: view x silhouette x resolution (the weight of a fusion).
    blend : (k,) float64 in [0, 1]
        view x silhouette: the share of the de-lit colour in the completed texture (the resolution
        weighs frames against each other, it does not make one frame's texels less its own).
    sharpness : float
        Variance of the image's Laplacian over the face's bounding box (grey levels in [0, 1]): the
        frame weight of a fusion (a blurred frame weighs less).
    coverage : float
        Share of the face region's texels seen.
    """

    lit: np.ndarray
    irradiance: np.ndarray
    delit: np.ndarray
    confidence: np.ndarray
    blend: np.ndarray
    sharpness: float
    coverage: float

    @property
    def seen(self) -> np.ndarray:
        """``(k,) bool``: texels with confidence > 0."""
        return self.confidence > 0


def frame_texture(atlas: TextureAtlas, V: np.ndarray, R: np.ndarray, t: np.ndarray, camera, rgb: np.ndarray,
                  sh: np.ndarray, options: TextureOptions | None = None, *, shading: str = "vertex",
                  depth_map=None) -> FrameTexture:
    """The atlas as one frame shows it (module docstring): colours, irradiance, de-lit colours, weights.

    Parameters
    ----------
    atlas : TextureAtlas
        Of the mesh whose vertices ``V`` are.
    V : (n, 3) float64, mm
        The fitted mesh in the model frame.
    R, t : (3, 3), (3,) float64
        Model-to-colour-camera pose, mm.
    camera : Camera
        The colour camera of ``rgb``.
    rgb : (h, w, 3) float in [0, 1]
    sh : (nb, 3) float64
        The frame's fitted SH lighting, camera axes.
    options : TextureOptions, optional
    shading : {"vertex", "pixel"}
        How the fit formed the image (:class:`~femtools.fitting.appearance.AppearanceOptions`).
    depth_map : DepthMap, optional
        The frame's measured depth (:class:`~femtools.fitting.association.DepthMap`), for the
        occluder test.

    Returns
    -------
    FrameTexture
    """
    from ..geometry.camera import Pose
    from ..geometry.raycast import Renderer

    o = options or TextureOptions()
    rgb = np.asarray(rgb, np.float64)
    if rgb.shape[:2] != camera.shape:
        raise InputError("rgb", f"image {rgb.shape[:2]} does not match the camera {camera.shape}")
    render = Renderer(camera, atlas.faces, nthreads=1).cast(np.asarray(V, np.float64), Pose(R, t))
    Vc = np.asarray(V, np.float64) @ np.asarray(R).T + np.asarray(t)
    k = atlas.n_texels
    front = atlas.points(Vc[:, 2:])[:, 0] > 1e-6  # every texel's: the irradiance is given wherever in front
    rows = _facing_texels(atlas, Vc, render.vertex_normals)
    rows = rows[front[rows]]  # the texels that can be seen: the per-texel work is on those only
    P = atlas.points(Vc, rows)
    N = atlas.points(render.vertex_normals, rows)
    N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
    dist = np.linalg.norm(P, axis=1)
    cos = -np.einsum("kj,kj->k", N, P) / np.maximum(dist, 1e-9)
    uv = camera.project(P)
    ok = camera.inside(uv) & (cos >= o.min_view_cos)
    h, w = camera.shape
    r = np.clip(np.floor(uv[:, 1] + 0.5), 0, h - 1).astype(np.int64)
    c = np.clip(np.floor(uv[:, 0] + 0.5), 0, w - 1).astype(np.int64)
    # the depth test on the ray-cast depth interpolated at the texel's position: exact on a plane, where the
    # nearest pixel's depth is off by the slope times half a pixel (mm on a coarse image); a pixel without a
    # hit (NaN) fails it (the image's colours are looked up with the depth: one lookup)
    looked = np.full((len(rows), 4), np.nan)
    looked[ok] = bilinear(np.dstack([np.asarray(render.depth, np.float64), rgb]), uv[ok])
    with np.errstate(invalid="ignore"):
        ok &= np.abs(looked[:, 0] - P[:, 2]) <= o.depth_tolerance_mm
    d_edge = edge_distance(render.mask, render.depth, o.edge_mm, o.silhouette_px + o.feather_px)[r, c]
    ok &= d_edge >= o.silhouette_px
    if depth_map is not None and o.occlusion_mm > 0 and ok.any():
        idx = np.flatnonzero(ok)
        ok[idx[depth_map.in_front(P[idx], o.occlusion_mm)]] = False
    E = _irradiance(atlas, render, front, rows, N, sh, shading)
    lit, delit, ok = _delit(E[rows], ok, looked[:, 1:])
    view = np.clip((cos - o.min_view_cos) / (1.0 - o.min_view_cos), 0.0, 1.0)
    sil = np.clip((d_edge - o.silhouette_px) / o.feather_px, 0.0, 1.0)
    res = np.clip(camera.fx / np.maximum(P[:, 2], 1e-9) / o.full_px_per_mm, 0.0, 1.0)
    conf, blend = np.zeros(k), np.zeros(k)
    conf[rows] = np.where(ok, view * sil * res, 0.0)
    blend[rows] = np.where(ok, view * sil, 0.0)
    n_region = max(int(atlas.region.sum()), 1)
    return FrameTexture(lit=_scatter(k, rows, lit), irradiance=E, delit=_scatter(k, rows, delit), confidence=conf,
                        blend=blend, sharpness=sharpness(rgb, render.mask),
                        coverage=float((conf[atlas.region] > 0).sum() / n_region))


def _facing_texels(atlas: TextureAtlas, Vc: np.ndarray, N: np.ndarray) -> np.ndarray:
    """``(j,) int64``, ascending: the texels that may face the camera at ``Vc (n, 3)`` (camera frame, mm) with
    the vertex normals ``N (n, 3)``: all but those of triangles whose every corner normal faces away from
    every corner (``-N_a . V_b / |V_b| < -1e-6`` for all nine pairs).

    A texel's ``-n . p`` (its interpolated normal and point, barycentric weights ``>= 0`` summing to 1:
    :func:`femtools.uv.bake.rasterize`) is the weighted mean of those nine products, so it is negative
    there too and its view cosine below 0 <= ``min_view_cos``: left out by the view test anyway, and
    nothing else of :func:`frame_texture` but the irradiance (computed for every texel) reaches it.
    """
    if atlas.face is None:
        return np.arange(atlas.n_texels)
    F = atlas.faces
    Vn = Vc / np.maximum(np.linalg.norm(Vc, axis=1, keepdims=True), 1e-9)
    toward = np.full(len(F), -np.inf)
    for a in range(3):
        for b in range(3):
            toward = np.maximum(toward, -np.einsum("fj,fj->f", N[F[:, a]], Vn[F[:, b]]))
    return np.flatnonzero(toward[atlas.face] >= -1e-6)


def _irradiance(atlas, render, front, rows, N, sh, shading) -> np.ndarray:
    """``(k, 3)``: the fitted irradiance at every texel of the atlas, NaN behind the camera (``N``: the unit
    normals at the texels ``rows``, the rest interpolated here for ``pixel`` shading)."""
    from ..geometry import sh as shm

    if shading == "vertex":
        return np.where(front[:, None], atlas.points(shm.irradiance(render.vertex_normals, sh)), np.nan)
    E = np.full((len(front), 3), np.nan)
    E[rows] = shm.irradiance(N, sh)
    rest = np.setdiff1d(np.flatnonzero(front), rows, assume_unique=True)
    n = atlas.points(render.vertex_normals, rest)
    E[rest] = shm.irradiance(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12), sh)
    return E


def _delit(E, ok, looked):
    """``(lit, delit, ok)`` of :func:`frame_texture` at its texels ``rows``: the image colours ``looked`` kept
    where seen, lit (``E``, the irradiance there) and not saturated, and their quotient."""
    # whole-array passes (np.where, per-channel minima): scattering rows by a mask is the slow path
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = ok & (np.minimum(np.minimum(E[:, 0], E[:, 1]), E[:, 2]) > MIN_IRRADIANCE) & \
            (np.maximum(np.maximum(looked[:, 0], looked[:, 1]), looked[:, 2]) < _SATURATED)
        lit = np.where(ok[:, None], looked, np.nan)
        delit = np.where(ok[:, None], lit / E, np.nan)
    return lit, delit, ok


def _scatter(k: int, rows: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``(k, c)``: ``values (len(rows), c)`` at ``rows``, NaN elsewhere."""
    out = np.full((k,) + values.shape[1:], np.nan)
    out[rows] = values
    return out


def channel_gain(delit: np.ndarray, weight: np.ndarray, reference: np.ndarray, mask: np.ndarray | None = None
                 ) -> np.ndarray:
    """One gain per channel putting de-lit colours in the albedo model's scale (module docstring).

    ``g_c = sum w d_c p_c / sum w d_c^2`` over the texels with weight > 0 (and in ``mask``): the
    weighted least-squares match of ``g d`` to the reference ``p``; 1 where nothing matches.

    Parameters
    ----------
    delit, reference : (k, 3) float64
    weight : (k,) float64
    mask : (k,) bool, optional

    Returns
    -------
    (3,) float64
    """
    use = (weight > 0) & np.isfinite(delit).all(axis=1)
    if mask is not None and (use & mask).sum() >= 10:
        use &= mask
    if use.sum() < 10:
        return np.ones(3)
    w = weight[use, None]
    d, p = delit[use], reference[use]
    den = (w * d * d).sum(axis=0)
    g = np.divide((w * d * p).sum(axis=0), den, out=np.ones(3), where=den > 0)
    return np.clip(g, 0.25, 4.0)


def complete_texture(atlas: TextureAtlas, delit: np.ndarray, confidence: np.ndarray, pca: np.ndarray,
                     blend_texels: float) -> np.ndarray:
    """The completed texture (module docstring): ``(h, w, 3) float64`` in [0, 1].

    Parameters
    ----------
    atlas : TextureAtlas
    delit : (k, 3) float64
        De-lit colours in the albedo's scale (NaN where not seen).
    confidence : (k,) float64 in [0, 1]
    pca : (h, w, 3) float
        The fitted PCA albedo baked in the atlas; texels the mesh does not cover keep it.
    blend_texels : float
    """
    P = atlas.texels(pca)
    c = np.where(np.isfinite(delit).all(axis=1), np.clip(confidence, 0.0, 1.0), 0.0)
    D = np.where(c[:, None] > 0, np.nan_to_num(delit) - P, 0.0)
    if not (c > 0).any():
        return np.clip(np.asarray(pca, np.float64), 0.0, 1.0)
    seen = c > 0
    weighted = np.concatenate([c[:, None] * D, c[:, None]], axis=1)  # G's weights: the confidence before the fade
    far, inside = _seen_distances(atlas, seen, blend_texels)
    # the seen texels' own share also fades in over blend_texels / 4 from the nearest covered texel not seen:
    # the confidence falls to 0 at a silhouette or a grazing angle, but not where the depth test, an occluder,
    # the image border or saturation cuts the seen region
    c = c * np.clip(inside / max(blend_texels / 4.0, 1.0), 0.0, 1.0)
    ramp = np.where(seen, 1.0, np.clip(1.0 - far / blend_texels, 0.0, 1.0))
    near = np.flatnonzero(ramp > 0)  # G counts nowhere else
    num = smooth_texels(atlas.pixel, atlas.width, atlas.height, weighted, max(blend_texels / 2.0, 0.5), near)
    den = num[:, 3:]
    G = np.divide(num[:, :3], den, out=np.zeros_like(num[:, :3]), where=den > 1e-8)
    C = c[:, None] * D
    C[near] += (1.0 - c[near, None]) * G * ramp[near, None]
    return np.clip(atlas.image(P + C, base=pca), 0.0, 1.0)


def _seen_distances(atlas: TextureAtlas, seen: np.ndarray, blend_texels: float):
    """``(far, inside)``, ``(k,)`` texels: the distance of each texel to the nearest seen one, and of each seen
    texel to the nearest covered one not seen (exact Euclidean, texels, up to the blend's and the fade's
    reach; beyond, larger: :func:`.texture_images.bounded_distance`).

    Both only count within ``blend_texels`` of the seen region, so they are computed on the seen texels'
    bounding box grown by that much: the same values, on a part of the atlas.
    """
    rows, cols = np.divmod(atlas.pixel, atlas.width)
    pad = int(np.ceil(blend_texels)) + 2
    r0, c0 = max(int(rows[seen].min()) - pad, 0), max(int(cols[seen].min()) - pad, 0)
    r1, c1 = min(int(rows[seen].max()) + pad + 1, atlas.height), min(int(cols[seen].max()) + pad + 1, atlas.width)
    box = (rows >= r0) & (rows < r1) & (cols >= c0) & (cols < c1)
    at = (rows[box] - r0, cols[box] - c0)
    seen_img = np.zeros((r1 - r0, c1 - c0), bool)
    seen_img[rows[seen] - r0, cols[seen] - c0] = True
    covered = np.zeros_like(seen_img)
    covered[at] = True
    far = np.full(len(seen), np.inf)
    far[box] = bounded_distance(seen_img, blend_texels)[at]
    # a covered texel outside the box is farther than the fade's reach from every seen one
    inside = np.full(len(seen), np.inf)
    inside[box] = bounded_distance(covered & ~seen_img, max(blend_texels / 4.0, 1.0))[at]
    return far, inside


def seam_step(atlas: TextureAtlas, texture: np.ndarray, seen: np.ndarray) -> dict:
    """The colour step across the boundary of the seen region, against the step elsewhere.

    Over pairs of 4-neighbouring covered face-region texels: ``boundary_step`` is the mean absolute
    difference (RGB mean) of the pairs with one texel seen and one not, ``interior_step`` of the
    others, ``ratio`` their quotient (about 1: no seam; a visible edge is many times larger).

    Parameters
    ----------
    atlas : TextureAtlas
    texture : (h, w, 3) float
    seen : (k,) bool

    Returns
    -------
    dict
        ``boundary_step``, ``interior_step``, ``ratio``, ``boundary_pairs``.
    """
    T = np.asarray(texture, np.float64)
    inside = atlas.image(atlas.region, False).astype(bool)
    s = atlas.image(np.asarray(seen, bool), False).astype(bool)
    steps, across = [], []
    for a, b in (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                 ((slice(1, None), slice(None)), (slice(None, -1), slice(None)))):
        both = inside[a] & inside[b]
        steps.append(np.abs(T[a] - T[b]).mean(axis=-1)[both])
        across.append((s[a] != s[b])[both])
    steps, across = np.concatenate(steps), np.concatenate(across)
    bnd = float(steps[across].mean()) if across.any() else float("nan")
    inner = float(steps[~across].mean()) if (~across).any() else float("nan")
    return {"boundary_step": bnd, "interior_step": inner,
            "ratio": bnd / inner if inner > 0 else float("nan"), "boundary_pairs": int(across.sum())}
