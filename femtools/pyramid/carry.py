"""Carry the model and its per-vertex data to a decimated level (paper II-C).

Levels keep a subset of the full vertices, so every per-vertex quantity is carried *exactly*
by taking rows: the core tensor's ``3v, 3v+1, 3v+2`` columns, the albedo mean and basis rows,
segment labels and weights, UVs. The level model therefore synthesises, at its vertices,
exactly what the full model does (same ``alpha``, ``beta``, priors and factors).

Semantics (landmarks, contours, regions) need moving to surviving vertices rather than row
selection; that is the semantics package's ``carry_semantics``, called by the stage when a
semantics file is given.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["vertex_columns", "level_model", "carry_rows", "carry_basis", "carry_transfer", "carry_uv"]

def vertex_columns(index: np.ndarray) -> np.ndarray:
    """Flattened ``x, y, z`` columns of vertices ``index``: ``(3k,) int64`` (``3v + c``)."""
    v = np.asarray(index, dtype=np.int64).ravel()
    return (3 * v[:, None] + np.arange(3)).ravel()


def level_model(model, level_to_full: np.ndarray, F_level: np.ndarray, *, info: dict | None = None):
    """The bilinear model of a level: core columns of the kept vertices, same factors and priors.

    Parameters
    ----------
    model : BilinearModel
        Full resolution.
    level_to_full : (k,) int64
    F_level : (f, 3) int64
    info : dict, optional
        Recorded under ``build_info["decimation"]``.

    Returns
    -------
    BilinearModel
        ``synthesize(alpha, beta)`` equals ``model.synthesize(alpha, beta)[level_to_full]``.
        The template polygons and their UVs are not carried (their faces do not exist at the
        level); per-vertex UVs come from :func:`carry_uv`.
    """
    from ..model import BilinearModel

    cols = vertex_columns(level_to_full)
    core = np.ascontiguousarray(np.asarray(model.core)[:, :, cols])
    build_info = dict(model.build_info)
    build_info["decimation"] = dict(info or {}, n_full_vertices=model.n_vertices)
    return BilinearModel(core=core, U_id=model.U_id, U_exp=model.U_exp, sv_id=model.sv_id, sv_exp=model.sv_exp,
                         mu_alpha=model.mu_alpha, sigma_alpha=model.sigma_alpha, mu_beta=model.mu_beta,
                         sigma_beta=model.sigma_beta, faces=F_level, tester_names=model.tester_names,
                         build_info=build_info)


def carry_rows(X: np.ndarray, level_to_full: np.ndarray, *, n_full: int, name: str = "array") -> np.ndarray:
    """Rows of a per-vertex array ``(n, ...)`` at the level's vertices, ``(k, ...)``."""
    X = np.asarray(X)
    if X.ndim < 1 or X.shape[0] != n_full:
        raise InputError(name, f"expected {n_full} rows (one per model vertex), got shape {X.shape}")
    return np.ascontiguousarray(X[np.asarray(level_to_full, dtype=np.int64)])


def carry_basis(B: np.ndarray, level_to_full: np.ndarray, *, n_full: int, name: str = "basis") -> np.ndarray:
    """Rows of a ``(3n, M)`` basis in the ``x0, y0, z0, x1, ...`` layout: ``(3k, M)``."""
    B = np.asarray(B)
    if B.ndim != 2 or B.shape[0] != 3 * n_full:
        raise InputError(name, f"expected (3 x {n_full}, M) rows, got shape {B.shape}")
    return np.ascontiguousarray(B[vertex_columns(level_to_full)])


def carry_transfer(transfer, level_to_full: np.ndarray, out_dir: str | os.PathLike, *, n_full: int) -> list[str]:
    """Write a transfer output's per-vertex arrays at a level into ``out_dir``.

    Parameters
    ----------
    transfer : TransferOutput
        From :func:`femtools.transfer.artifacts.read_transfer` (albedo, segments).
    level_to_full : (k,) int64
    out_dir : path-like
    n_full : int

    Returns
    -------
    list of str
        File names written (by the transfer stage's own writer).
    """
    from ..transfer.albedo import AlbedoModel
    from ..transfer.artifacts import write_vertex_arrays

    a = transfer.albedo
    albedo = AlbedoModel(mean=carry_rows(a.mean, level_to_full, n_full=n_full, name="albedo mean"),
                         basis=carry_basis(a.basis, level_to_full, n_full=n_full, name="albedo basis"),
                         std=a.std, units=a.units, source={**a.source, "level_to_full": "rows"})
    labels = weights = None
    if transfer.segment_labels is not None:
        labels = carry_rows(transfer.segment_labels, level_to_full, n_full=n_full, name="segment labels")
    if transfer.segment_weights is not None:
        weights = carry_rows(transfer.segment_weights, level_to_full, n_full=n_full, name="segment weights")
    return write_vertex_arrays(Path(out_dir), albedo=albedo, segment_labels=labels, segment_weights=weights,
                               segments_meta=transfer.segments_meta)


def carry_uv(model_uv, level_to_full: np.ndarray, out_dir: str | os.PathLike, *,
             n_full: int, full_faces=None, level_faces=None, full_V=None) -> list[str]:
    """Write the UV stage's model UVs at a level: per-vertex ``(n, 2)`` rows as ``(k, 2)``, or a
    :class:`~femtools.uv.atlas.ModelAtlas` (with ``full_faces``, ``level_faces`` and the mean shape ``full_V``) as the level's
    atlas (:func:`~femtools.uv.level_uv.level_atlas`) with its quality (``model_atlas_quality.json``)."""
    from ..uv.artifacts import write_model_atlas, write_model_uv

    if isinstance(model_uv, np.ndarray):
        return [write_model_uv(Path(out_dir), carry_rows(model_uv, level_to_full, n_full=n_full, name="model UVs"))]
    from ..atomic import write_json
    from ..uv.level_uv import LEVEL_ATLAS_JSON, level_atlas, level_atlas_quality

    carry_rows(model_uv.uv[:n_full], level_to_full, n_full=n_full, name="model UVs")  # checks the map
    atlas, info = level_atlas(model_uv, full_faces, level_to_full, level_faces, full_V)
    write_json(Path(out_dir) / LEVEL_ATLAS_JSON, level_atlas_quality(model_uv, full_faces, full_V, atlas, info,
                                                                     level_to_full, level_faces))
    return write_model_atlas(Path(out_dir), atlas) + [LEVEL_ATLAS_JSON]
