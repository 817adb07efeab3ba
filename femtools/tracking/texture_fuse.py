"""The face's own texture fused over frames: ``femtools track`` and the multi-photo fit (issue 21).

Each frame is de-lit by its own lighting, re-estimated on its own seen texels
(:func:`femtools.fitting.texture_light.relit_frame_texture`; with ``relight`` false,
:class:`~femtools.fitting.texture.TextureOptions`, by its fitted lighting,
:func:`femtools.fitting.texture.frame_texture`), put in the albedo model's colour scale by its own
channel gains (:func:`~femtools.fitting.texture.channel_gain`), and each texel is the weighted mean
over the frames of those de-lit colours, with weights

    confidence (view angle, distance to the silhouette, resolution) x frame sharpness

(the frame's Laplacian variance over the face, relative to the first fused frame's: a blurred
frame weighs less). The fused texture is then completed by the shared PCA albedo as one frame's is
(:func:`~femtools.fitting.texture.complete_texture`, with each texel's best blend weight, view x
silhouette, over the frames).

Files written beside the stage's own (:data:`FUSED_FILES`): ``texture.png`` (fused, de-lit and
completed), ``texture_coverage.png`` (per texel the number of frames that saw it, white = every
fused frame), ``texture_figure.png`` (PCA albedo | fused texture | coverage, side by side),
``albedo_pca.png`` and ``texture.json`` (frames fused, their gains and coverage, the fused
coverage, the seam step). A sequence tracks ``max_frames`` frames at most (evenly spread).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..fitting.texture import (
    TextureAtlas,
    TextureOptions,
    channel_gain,
    complete_texture,
    frame_texture,
    level_atlas,
    level_atlas_check,
    pca_texture,
    seam_step,
)
from ..fitting.texture_fit import coverage_warning
from ..fitting.texture_light import relit_frame_texture

__all__ = ["FUSED_FILES", "TextureFusion", "FusedTexture", "TrackTexture", "photos_texture", "write_fused"]

FUSED_FILES = {"texture": "texture.png", "coverage": "texture_coverage.png", "figure": "texture_figure.png",
               "albedo_pca": "albedo_pca.png", "record": "texture.json"}


@dataclass(frozen=True, eq=False)
class FusedTexture:
    """The result of :meth:`TextureFusion.result`.

    Attributes
    ----------
    texture : (h, w, 3) float64 in [0, 1]
        Fused, completed.
    delit : (k, 3) float64
        The weighted mean de-lit colour per texel (NaN where no frame saw it).
    confidence : (k,) float64
        Best blend weight (view x silhouette) over the frames: the de-lit share of the completion.
    count : (k,) int64
        Frames that saw each texel.
    albedo_pca : (h, w, 3) float64
    record : dict
        ``texture.json``.
    warnings : tuple of str
    """

    texture: np.ndarray
    delit: np.ndarray
    confidence: np.ndarray
    count: np.ndarray
    albedo_pca: np.ndarray
    record: dict
    warnings: tuple = ()


class TextureFusion:
    """Streaming weighted mean of de-lit frame textures on one atlas (module docstring).

    Parameters
    ----------
    atlas : TextureAtlas
    pca : (h, w, 3) float
        The shared PCA albedo baked in the atlas (the gain reference and the completion).
    options : TextureOptions
    """

    def __init__(self, atlas: TextureAtlas, pca: np.ndarray, options: TextureOptions):
        self.atlas, self.options = atlas, options
        self.pca = np.asarray(pca, np.float64)
        self._P = atlas.texels(self.pca)
        k = atlas.n_texels
        self._S, self._W = np.zeros((k, 3)), np.zeros(k)
        self._C, self._N = np.zeros(k), np.zeros(k, np.int64)
        self._sharp0 = None
        self.frames: list[dict] = []

    def add(self, ft, frame: int) -> dict:
        """Fuse one :class:`~femtools.fitting.texture.FrameTexture`; returns its record."""
        gain = channel_gain(ft.delit, ft.confidence, self._P, self.atlas.region)
        if self._sharp0 is None and ft.sharpness > 0:
            self._sharp0 = ft.sharpness
        rel = float(np.clip(ft.sharpness / self._sharp0, 0.1, 10.0)) if self._sharp0 else 1.0
        seen = ft.seen
        w = ft.confidence[seen] * rel
        self._S[seen] += w[:, None] * ft.delit[seen] * gain
        self._W[seen] += w
        self._C = np.maximum(self._C, ft.blend)
        self._N[seen] += 1
        rec = {"frame": int(frame), "coverage": ft.coverage, "gain": gain.tolist(), "sharpness_weight": rel}
        self.frames.append(rec)
        return rec

    def result(self) -> FusedTexture:
        """The fused, completed texture and its record."""
        seen = self._W > 0
        D = np.full(self._S.shape, np.nan)
        D[seen] = self._S[seen] / self._W[seen, None]
        texture = complete_texture(self.atlas, D, self._C, self.pca, self.options.blend_texels)
        n_region = max(int(self.atlas.region.sum()), 1)
        coverage = float(seen[self.atlas.region].sum() / n_region)
        warnings = coverage_warning(coverage, self.options, f"the {len(self.frames)} fused frames together")
        record = {"frames": self.frames, "n_frames": len(self.frames), "coverage": coverage,
                  "min_coverage": self.options.min_coverage, "face_region_texels": n_region,
                  "size": [self.atlas.width, self.atlas.height], "seam": seam_step(self.atlas, texture, seen),
                  "warnings": warnings}
        return FusedTexture(texture=texture, delit=D, confidence=self._C.copy(), count=self._N.copy(),
                            albedo_pca=np.clip(self.pca, 0.0, 1.0), record=record, warnings=tuple(warnings))


def write_fused(directory, fused: FusedTexture, atlas: TextureAtlas) -> dict:
    """:data:`FUSED_FILES` into ``directory`` (atomically each); returns ``{key: file name}`` with the keys
    ``texture``, ``texture_coverage``, ``texture_figure``, ``texture_albedo_pca``, ``texture_record``."""
    from pathlib import Path

    from ..atomic import json_ready, write_json
    from ..uv.bake import write_png

    d = Path(directory)
    n = max(int(fused.record["n_frames"]), 1)
    cov = np.repeat(atlas.image(np.clip(fused.count / n, 0.0, 1.0))[..., None], 3, axis=2)
    write_png(d / FUSED_FILES["texture"], fused.texture)
    write_png(d / FUSED_FILES["coverage"], cov)
    write_png(d / FUSED_FILES["albedo_pca"], fused.albedo_pca)
    gap = np.ones((fused.texture.shape[0], 8, 3))
    write_png(d / FUSED_FILES["figure"], np.concatenate([fused.albedo_pca, gap, fused.texture, gap, cov], axis=1))
    write_json(d / FUSED_FILES["record"], json_ready(fused.record))
    return {k if k == "texture" else f"texture_{k}": v for k, v in FUSED_FILES.items()}


class TrackTexture:
    """The fused texture of ``femtools track`` (module docstring): made before tracking (a build without
    a uv stage is refused then), fed by the stage's ``on_frame`` (:meth:`chain`), written by :meth:`write`.

    Parameters
    ----------
    run : the track stage's run
        Its options (``texture``, ``level``, ``appearance.shading``).
    build : FitBuild
    n_frames : int
        Frames of the sequence (for the even spread of ``max_frames``).
    """

    def __init__(self, run, build, n_frames: int):
        o = run.options
        self.options: TextureOptions = getattr(o, "texture", None) or TextureOptions()
        self.build, self.level = build, build.level(o.level)
        self.shading = o.appearance.shading
        self.fusion = None
        m = self.options.max_frames
        self.stride = 1 if m <= 0 else max(1, int(np.ceil(n_frames / m)))
        if self.options.enabled:
            level_atlas_check(build, self.level)

    def chain(self, on_frame):
        """The ``on_frame`` callback that fuses the frame, then calls ``on_frame``."""

        def call(i, frame, ft, tracker):
            self(i, frame, ft, tracker)
            if on_frame is not None:
                on_frame(i, frame, ft, tracker)
        return call

    def __call__(self, i, frame, ft, tracker) -> None:
        if not self.options.enabled or i % self.stride or not ft.fitted or not np.isfinite(ft.sh).all():
            return
        coeffs = tracker.identity.albedo_coeffs
        if coeffs is None:
            return
        if self.fusion is None:
            self.fusion = TextureFusion(level_atlas(self.build, self.level), pca_texture(self.build, coeffs),
                                        self.options)
        depth = _depth_map(frame)
        tex = _frame(self.fusion, tracker.rig.shape(ft.beta), ft.R, ft.t, frame.color_camera, frame.rgb, ft.sh,
                     shading=self.shading, depth_map=depth)
        self.fusion.add(tex, ft.frame)

    def write(self, run) -> dict:
        """The fused files into ``run.tmp``, their warnings into ``run.warnings``; ``{key: final path}``."""
        if self.fusion is None or not self.fusion.frames:
            if self.options.enabled:
                run.warnings.append("no frame with fitted lighting and albedo: no fused texture written")
            return {}
        fused = self.fusion.result()
        run.warnings.extend(fused.warnings)
        return {k: run.final(v) for k, v in write_fused(run.tmp, fused, self.fusion.atlas).items()}


def _frame(fusion: TextureFusion, V, R, t, camera, rgb, sh, *, shading: str, depth_map=None):
    """One frame's texture for ``fusion``: with ``relight``, de-lit by its re-estimated light
    (:func:`~femtools.fitting.texture_light.relit_frame_texture`), else by its fitted one."""
    o = fusion.options
    if not o.relight:
        return frame_texture(fusion.atlas, V, R, t, camera, rgb, sh, o, shading=shading, depth_map=depth_map)
    return relit_frame_texture(fusion.atlas, V, R, t, camera, rgb, sh, fusion.pca, o, shading=shading,
                               depth_map=depth_map)[0]


def _depth_map(frame):
    if not np.isfinite(frame.depth).any():
        return None
    from ..fitting.association import DepthMap

    return DepthMap.from_frame(frame)


def _reduced(frame, camera, max_width: int = 1280):
    """``(camera, rgb)`` of a photo at most ``max_width`` wide (a block mean), in the fit's camera."""
    k = max(1, int(np.ceil(camera.width / max_width)))
    if k == 1:
        return camera, np.asarray(frame.rgb, np.float64)
    cam = camera.scaled(1.0 / k)
    h, w = cam.shape
    rgb = np.asarray(frame.rgb, np.float64)[:h * k, :w * k]
    return cam, rgb.reshape(h, k, w, k, 3).mean(axis=(1, 3))


def photos_texture(run, build, frames, result) -> dict:
    """The multi-photo fit's fused texture (module docstring) into ``run.tmp``: ``{key: file name}``
    (empty when the fit has no albedo or the texture is off; a build without uv: InputError)."""
    o = getattr(run.options, "texture", None) or TextureOptions()
    if not o.enabled or result.albedo_coeffs is None:
        return {}
    full = build.full
    fusion = TextureFusion(level_atlas(build, full), pca_texture(build, result.albedo_coeffs), o)
    shading = run.options.appearance.shading
    for frame, p in zip(frames, result.photos):
        if p.sh is None or not np.isfinite(p.sh).all():
            continue
        cam, rgb = _reduced(frame, p.camera)
        tex = _frame(fusion, full.model.synthesize(result.alpha, p.beta), p.R, p.t, cam, rgb, p.sh, shading=shading)
        fusion.add(tex, p.index)
    if not fusion.frames:
        return {}
    fused = fusion.result()
    run.warnings.extend(fused.warnings)
    return write_fused(run.tmp, fused, fusion.atlas)
