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
import shutil
from pathlib import Path

import numpy as np

from ..atomic import read_json as _read_json, save_npy
from ..errors import InputError

__all__ = ["vertex_columns", "level_model", "carry_rows", "carry_basis", "carry_transfer", "carry_uv",
           "TRANSFER_ARRAYS", "UV_FILE"]

#: per-vertex arrays of a transfer output: file -> layout ("rows": (n, ...), "xyz": (3n, M), "same": copied)
TRANSFER_ARRAYS = {
    "albedo_mean.npy": "rows",
    "albedo_basis.npy": "xyz",
    "albedo_std.npy": "same",
    "segments_labels.npy": "rows",
    "segments_weights.npy": "rows",
}
#: side files of a transfer output copied as they are (names, counts)
TRANSFER_SIDE_FILES = ("segments.json",)
#: the UV stage's per-model-vertex coordinates
UV_FILE = "model_uv.npy"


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


def _load(path: Path) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(path, f"not a readable .npy array ({exc})") from None


def carry_transfer(transfer_dir: str | os.PathLike, level_to_full: np.ndarray, out_dir: str | os.PathLike, *,
                   n_full: int) -> list[str]:
    """Write a transfer output's per-vertex arrays at a level into ``out_dir``.

    Carries whichever of :data:`TRANSFER_ARRAYS` exist (the albedo files are required) and
    copies ``segments.json``.

    Returns
    -------
    list of str
        File names written.

    Raises
    ------
    InputError
        Naming the file: albedo missing, unreadable, or not one row (or 3 rows) per model vertex.
    """
    transfer_dir, out_dir = Path(transfer_dir), Path(out_dir)
    if not transfer_dir.is_dir():
        raise InputError(transfer_dir, "transfer directory does not exist")
    written = []
    for fname, layout in TRANSFER_ARRAYS.items():
        p = transfer_dir / fname
        if not p.is_file():
            if fname.startswith("albedo_"):
                raise InputError(p, "missing albedo file (is this a femtools transfer directory?)")
            continue
        X = _load(p)
        if layout == "rows":
            X = carry_rows(X, level_to_full, n_full=n_full, name=str(p))
        elif layout == "xyz":
            X = carry_basis(X, level_to_full, n_full=n_full, name=str(p))
        save_npy(out_dir / fname, X)
        written.append(fname)
    for fname in TRANSFER_SIDE_FILES:
        if (transfer_dir / fname).is_file():
            shutil.copyfile(transfer_dir / fname, out_dir / fname)
            written.append(fname)
    return written


def carry_uv(uv_dir: str | os.PathLike, level_to_full: np.ndarray, out_dir: str | os.PathLike, *,
             n_full: int) -> list[str]:
    """Write the UV stage's per-vertex ``model_uv.npy (n, 2)`` at a level as ``(k, 2)``."""
    uv_dir = Path(uv_dir)
    p = uv_dir / UV_FILE if uv_dir.is_dir() else uv_dir
    if not p.is_file():
        raise InputError(p, f"missing {UV_FILE} (run `femtools uv` first)")
    uv = _load(p)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError(p, f"expected (n, 2) texture coordinates, got shape {uv.shape}")
    save_npy(Path(out_dir) / UV_FILE, carry_rows(uv, level_to_full, n_full=n_full, name=str(p)))
    return [UV_FILE]


def read_json(path: Path) -> dict:
    """A JSON object from ``path``, with an :class:`InputError` naming it when unreadable."""
    if not Path(path).is_file():
        raise InputError(path, "file does not exist")
    obj = _read_json(path)
    if not isinstance(obj, dict):
        raise InputError(path, "is not a JSON object")
    return obj
