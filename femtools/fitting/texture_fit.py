"""The textures ``femtools fit`` writes for one fitted frame (:func:`fit_textures`, :func:`write_fit_textures`):
the method is :mod:`.texture`'s (module docstring there), the files :data:`~.texture.TEXTURE_FILES`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .texture import (
    TEXTURE_FILES,
    FrameTexture,
    TextureAtlas,
    TextureOptions,
    channel_gain,
    complete_texture,
    frame_texture,
    level_atlas,
    pca_texture,
    seam_step,
)
from .texture_light import relit_frame_texture

__all__ = ["FitTextures", "fit_textures", "write_fit_textures", "coverage_warning"]


@dataclass(frozen=True, eq=False)
class FitTextures:
    """The textures of one fitted frame (:func:`fit_textures`), atlas images ``(h, w, 3)`` in [0, 1].

    Attributes
    ----------
    texture : completed (de-lit where seen, PCA elsewhere, blended)
    lit : image colours where seen, black elsewhere
    confidence : (h, w) float64 in [0, 1]
    albedo_pca : the fitted PCA albedo
    frame : FrameTexture
    gain : (3,) float64
        The channel gains applied to the de-lit colours.
    record : dict
        ``texture.json`` (coverage, gains, seam step, warnings).
    warnings : tuple of str
    """

    texture: np.ndarray
    lit: np.ndarray
    confidence: np.ndarray
    albedo_pca: np.ndarray
    frame: FrameTexture
    gain: np.ndarray
    record: dict = field(default_factory=dict)
    warnings: tuple = ()


def coverage_warning(coverage: float, options: TextureOptions, what: str = "the frame") -> list[str]:
    """The warning of a texture seeing less than ``min_coverage`` of the face region (none otherwise)."""
    if coverage >= options.min_coverage:
        return []
    return [f"{what} shows {100 * coverage:.1f} % of the face region's texels (less than "
            f"{100 * options.min_coverage:.0f} %): the texture is mostly the PCA albedo"]


def fit_textures(build, level, V: np.ndarray, R, t, sh, albedo_coeffs, camera, rgb, options: TextureOptions, *,
                 shading: str = "vertex", depth_map=None, atlas: TextureAtlas | None = None) -> FitTextures:
    """Every texture of one fitted frame (module docstring), on ``level``'s mesh.

    Parameters
    ----------
    build : FitBuild
    level : FitLevel
        The mesh's level (its UVs, faces, face region).
    V : (n, 3) float64, mm
        The fitted mesh of that level, model frame.
    R, t, sh, albedo_coeffs : the fitted pose, lighting and albedo coefficients
    camera, rgb : the colour camera and its image
    options : TextureOptions
    shading, depth_map : as :func:`frame_texture`
    atlas : TextureAtlas, optional
        The level's (:func:`level_atlas`; made here when None).

    Raises
    ------
    InputError
        The build has no uv stage (:func:`level_atlas`).
    """
    atlas = atlas or level_atlas(build, level)
    pca = np.asarray(pca_texture(build, albedo_coeffs), np.float64)
    rl = None
    if options.relight:
        ft, rl = relit_frame_texture(atlas, V, R, t, camera, rgb, sh, pca, options, shading=shading,
                                    depth_map=depth_map)
    else:
        ft = frame_texture(atlas, V, R, t, camera, rgb, sh, options, shading=shading, depth_map=depth_map)
    P = atlas.texels(pca)
    gain = channel_gain(ft.delit, ft.confidence, P, atlas.region)
    texture = complete_texture(atlas, ft.delit * gain, ft.blend, pca, options.blend_texels)
    warnings = coverage_warning(ft.coverage, options)
    seam = seam_step(atlas, texture, ft.seen)
    record = {"coverage": ft.coverage, "min_coverage": options.min_coverage, "gain": gain.tolist(),
              "seen_texels": int(ft.seen.sum()), "face_region_texels": int(atlas.region.sum()),
              "size": [atlas.width, atlas.height], "seam": seam, "sharpness": ft.sharpness,
              "warnings": list(warnings), "relight": None if rl is None else rl.record()}
    return FitTextures(texture=texture, lit=atlas.image(np.nan_to_num(ft.lit)), confidence=atlas.image(ft.confidence),
                       albedo_pca=np.clip(pca, 0.0, 1.0), frame=ft, gain=gain, record=record,
                       warnings=tuple(warnings))


def write_fit_textures(directory: Path, tex: FitTextures) -> dict:
    """``texture.png``, ``texture_lit.png``, ``texture_confidence.png``, ``albedo_pca.png`` and
    ``texture.json`` into ``directory`` (atomically each); returns ``{key: file name}``."""
    from ..atomic import json_ready, write_json
    from ..uv.bake import write_png

    d = Path(directory)
    write_png(d / TEXTURE_FILES["texture"], tex.texture)  # the material: compressed as fit.png was
    # the others are for inspection: written fast, as shaded.png
    write_png(d / TEXTURE_FILES["lit"], np.clip(tex.lit, 0.0, 1.0), compress_level=1)
    write_png(d / TEXTURE_FILES["confidence"], np.repeat(np.clip(tex.confidence, 0, 1)[..., None], 3, axis=2),
              compress_level=1)
    write_png(d / TEXTURE_FILES["albedo_pca"], tex.albedo_pca, compress_level=1)
    write_json(d / TEXTURE_FILES["record"], json_ready(tex.record))
    return {"texture": TEXTURE_FILES["texture"], "texture_lit": TEXTURE_FILES["lit"],
            "texture_confidence": TEXTURE_FILES["confidence"], "albedo_pca": TEXTURE_FILES["albedo_pca"],
            "texture_record": TEXTURE_FILES["record"]}
