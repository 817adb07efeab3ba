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
weighted local mean of ``D - P`` (a normalised Gaussian convolution of width ``blend_texels / 2``),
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
from pathlib import Path

import numpy as np

from ..errors import InputError, OptionsError
from ..options import opt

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
    relight: bool = opt(True, "de-light with the SH lighting solved again on the seen texels against the PCA "
                              "albedo plus a smooth residual (femtools.fitting.texture_light); false: the fit's")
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
        The mesh's triangles (the atlas's, with per-vertex UVs).
    pixel : (k,) int64
        Flat (row-major) index of each covered texel.
    corners : (k, 3) int64
        Vertices of its triangle.
    bary : (k, 3) float64
        Their weights at the texel centre.
    region : (k,) bool
        Texels of the face region (the weights' majority of region vertices).
    """

    width: int
    height: int
    faces: np.ndarray
    pixel: np.ndarray
    corners: np.ndarray
    bary: np.ndarray
    region: np.ndarray

    @property
    def n_texels(self) -> int:
        return len(self.pixel)

    def points(self, V: np.ndarray) -> np.ndarray:
        """``(k, c)``: per-vertex values ``V (n, c)`` (positions, normals, colours) at the texels."""
        return np.einsum("kj,kjc->kc", self.bary, np.asarray(V, np.float64)[self.corners])

    def image(self, values: np.ndarray, fill=0.0, base: np.ndarray | None = None) -> np.ndarray:
        """``(h, w[, c]) float64``: texel values ``(k[, c])`` placed in the atlas over ``base`` (or ``fill``)."""
        v = np.asarray(values, np.float64)
        shape = (self.height * self.width,) + v.shape[1:]
        img = np.full(shape, fill, np.float64) if base is None else np.array(base, np.float64).reshape(shape)
        img[self.pixel] = v
        return img.reshape((self.height, self.width) + v.shape[1:])

    def texels(self, image: np.ndarray) -> np.ndarray:
        """``(k[, c]) float64``: an atlas image's values at the covered texels."""
        img = np.asarray(image)
        return np.asarray(img.reshape((self.height * self.width,) + img.shape[2:])[self.pixel], np.float64)


def texture_atlas(uv: np.ndarray, faces: np.ndarray, size: tuple[int, int], region: np.ndarray | None = None
                  ) -> TextureAtlas:
    """Rasterise the atlas of a mesh once (:func:`femtools.uv.bake.rasterize`, no dilation).

    Parameters
    ----------
    uv : (n, 2) float64
        Per-vertex texture coordinates in [0, 1]^2 (``read_model_uv`` or a level's ``model_uv()``).
    faces : (m, 3) int64
    size : (width, height)
        Texture size in pixels (the uv stage's maps).
    region : (n,) bool, optional
        The face region's vertices (all when None).

    Returns
    -------
    TextureAtlas
    """
    from ..uv.bake import rasterize

    uv = np.asarray(uv, np.float64)
    F = np.asarray(faces, np.int64)
    reg = np.ones(len(uv), bool) if region is None else np.asarray(region, bool)
    if reg.shape != (len(uv),):
        raise InputError("region", f"expected ({len(uv)},) bool, got shape {reg.shape}")
    r = rasterize(uv, F, size, dilation_px=0)
    pixel, corners, bary = r.pixel, r.corners, r.bary
    face_tris = reg[F].all(axis=1)
    if face_tris.any() and not face_tris.all() and _lost_texels(uv, F, face_tris, r):
        # where triangles overlap in UV (a layout folded beyond the donor), the face region's own
        # triangles own the texel: the face is what the texture is for; a one-to-one atlas has no overlap
        # and this changes nothing
        rf = rasterize(uv, F[face_tris], size, dilation_px=0)
        keep = ~np.isin(pixel, rf.pixel)
        order = np.argsort(np.concatenate([pixel[keep], rf.pixel]), kind="stable")
        pixel = np.concatenate([pixel[keep], rf.pixel])[order]
        corners = np.concatenate([corners[keep], rf.corners])[order]
        bary = np.concatenate([bary[keep], rf.bary])[order]
    in_region = np.einsum("kj,kj->k", bary, reg[corners].astype(np.float64)) >= 0.5
    return TextureAtlas(width=r.width, height=r.height, faces=F, pixel=pixel, corners=corners, bary=bary,
                        region=in_region)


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
    """The atlas of a build's level (its faces, its UVs, its face region), at the uv maps' size.

    Raises
    ------
    InputError
        The build has no uv stage (or the level no UVs): naming what to run (:func:`level_atlas_check`).
    """
    level_atlas_check(build, level)
    h, w = _map_shape(build.texture_dir)
    return texture_atlas(level.uv, level.faces, (w, h), level.face_region)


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


def _bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``(k, c)`` bilinear samples of an ``(h, w, c)`` image at pixel positions ``uv (k, 2)`` (x, y)."""
    from scipy import ndimage

    coords = np.stack([uv[:, 1], uv[:, 0]])
    return np.stack([ndimage.map_coordinates(image[..., c], coords, order=1, mode="nearest")
                     for c in range(image.shape[2])], 1)


def _edge_distance(render, edge_mm: float) -> np.ndarray:
    """``(h, w)`` distance in pixels from each pixel to the nearest non-face pixel or depth edge."""
    from scipy import ndimage

    z = np.where(render.mask, render.depth, np.inf)
    edge = ~render.mask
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
    return ndimage.distance_transform_edt(~edge)


def _sharpness(rgb: np.ndarray, mask: np.ndarray) -> float:
    from scipy import ndimage

    rows, cols = np.nonzero(mask)
    if rows.size < 9:
        return 0.0
    grey = np.asarray(rgb[rows.min():rows.max() + 1, cols.min():cols.max() + 1], np.float64).mean(axis=2)
    return float(np.var(ndimage.laplace(grey)))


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
    from ..geometry import sh as shm
    from ..geometry.camera import Pose
    from ..geometry.raycast import Renderer

    o = options or TextureOptions()
    rgb = np.asarray(rgb, np.float64)
    if rgb.shape[:2] != camera.shape:
        raise InputError("rgb", f"image {rgb.shape[:2]} does not match the camera {camera.shape}")
    render = Renderer(camera, atlas.faces, nthreads=1).cast(np.asarray(V, np.float64), Pose(R, t))
    P = atlas.points(np.asarray(V, np.float64) @ np.asarray(R).T + np.asarray(t))
    N = atlas.points(render.vertex_normals)
    N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
    dist = np.linalg.norm(P, axis=1)
    cos = -np.einsum("kj,kj->k", N, P) / np.maximum(dist, 1e-9)
    k = atlas.n_texels
    front = P[:, 2] > 1e-6
    uv = np.full((k, 2), -1e9)
    uv[front] = camera.project(P[front])
    ok = front & camera.inside(uv) & (cos >= o.min_view_cos)
    h, w = camera.shape
    r = np.clip(np.floor(uv[:, 1] + 0.5), 0, h - 1).astype(np.int64)
    c = np.clip(np.floor(uv[:, 0] + 0.5), 0, w - 1).astype(np.int64)
    # the depth test on the ray-cast depth interpolated at the texel's position: exact on a plane, where the
    # nearest pixel's depth is off by the slope times half a pixel (mm on a coarse image); a pixel without a
    # hit (NaN) fails it
    z_cast = np.full(k, np.nan)
    z_cast[ok] = _bilinear(np.asarray(render.depth)[..., None], uv[ok])[:, 0]
    with np.errstate(invalid="ignore"):
        ok &= np.abs(z_cast - P[:, 2]) <= o.depth_tolerance_mm
    d_edge = _edge_distance(render, o.edge_mm)[r, c]
    ok &= d_edge >= o.silhouette_px
    if depth_map is not None and o.occlusion_mm > 0 and ok.any():
        idx = np.flatnonzero(ok)
        ok[idx[depth_map.in_front(P[idx], o.occlusion_mm)]] = False
    E = np.full((k, 3), np.nan)
    E[front] = atlas.points(shm.irradiance(render.vertex_normals, sh))[front] if shading == "vertex" else \
        shm.irradiance(N[front], sh)
    lit = np.full((k, 3), np.nan)
    lit[ok] = _bilinear(rgb, uv[ok])
    with np.errstate(invalid="ignore"):
        ok &= (E.min(axis=1) > MIN_IRRADIANCE) & (lit.max(axis=1) < _SATURATED)
    lit[~ok] = np.nan
    delit = np.full((k, 3), np.nan)
    delit[ok] = lit[ok] / E[ok]
    view = np.clip((cos - o.min_view_cos) / (1.0 - o.min_view_cos), 0.0, 1.0)
    sil = np.clip((d_edge - o.silhouette_px) / o.feather_px, 0.0, 1.0)
    res = np.clip(camera.fx / np.maximum(P[:, 2], 1e-9) / o.full_px_per_mm, 0.0, 1.0)
    conf = np.where(ok, view * sil * res, 0.0)
    n_region = max(int(atlas.region.sum()), 1)
    return FrameTexture(lit=lit, irradiance=E, delit=delit, confidence=conf, blend=np.where(ok, view * sil, 0.0),
                        sharpness=_sharpness(rgb, render.mask), coverage=float((conf[atlas.region] > 0).sum() / n_region))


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
    from scipy import ndimage

    P = atlas.texels(pca)
    c = np.where(np.isfinite(delit).all(axis=1), np.clip(confidence, 0.0, 1.0), 0.0)
    D = np.where(c[:, None] > 0, np.nan_to_num(delit) - P, 0.0)
    if not (c > 0).any():
        return np.clip(np.asarray(pca, np.float64), 0.0, 1.0)
    sigma = max(blend_texels / 2.0, 0.5)
    num = ndimage.gaussian_filter(atlas.image(c[:, None] * D), (sigma, sigma, 0), mode="constant")
    den = ndimage.gaussian_filter(atlas.image(c), sigma, mode="constant")
    G = atlas.texels(np.divide(num, den[..., None], out=np.zeros_like(num), where=den[..., None] > 1e-8))
    seen_img = atlas.image(c > 0, False).astype(bool)
    covered = atlas.image(np.ones(atlas.n_texels), 0.0).astype(bool)
    far = atlas.texels(ndimage.distance_transform_edt(~seen_img))
    # the seen texels' own share also fades in over blend_texels / 4 from the nearest covered texel not seen:
    # the confidence falls to 0 at a silhouette or a grazing angle, but not where the depth test, an occluder,
    # the image border or saturation cuts the seen region
    inside = atlas.texels(ndimage.distance_transform_edt(seen_img | ~covered))
    c = c * np.clip(inside / max(blend_texels / 4.0, 1.0), 0.0, 1.0)
    ramp = np.where(seen_img.reshape(-1)[atlas.pixel], 1.0, np.clip(1.0 - far / blend_texels, 0.0, 1.0))
    C = c[:, None] * D + (1.0 - c[:, None]) * G * ramp[:, None]
    return np.clip(atlas.image(P + C, base=pca), 0.0, 1.0)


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
