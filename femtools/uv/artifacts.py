"""The ``uv`` stage's artifact contract: its file names, :func:`read_uv` and the model-UV writer
the pyramid uses for each level's carried copy."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import load_npy, save_npy
from ..errors import InputError

__all__ = ["UV_FILES", "UV_JSON", "pc_file", "UVOutput", "read_uv", "write_model_uv", "read_model_uv"]

UV_FILES = {
    "donor_uv": "donor_uv.npy",
    "donor_uv_faces": "donor_uv_faces.npy",
    "donor_uv_vertex_map": "donor_uv_vertex_map.npy",
    "model_uv": "model_uv.npy",
    "texture_mean_png": "texture_mean.png",
    "texture_mean": "texture_mean.npy",
    "texture_std": "texture_std.npy",
    "texture_mask": "texture_mask.png",
    "uv": "uv.json",
    "options": "options.json",
    "report": "qa/index.html",
}
#: the record every uv output has (the stage's marker)
UV_JSON = UV_FILES["uv"]


def pc_file(k: int) -> str:
    """File name of the ``k``-th component map (0-based): ``texture_pc_000.npy``."""
    return f"texture_pc_{k:03d}.npy"


def _load(p: Path, mmap: bool = False) -> np.ndarray:
    if not mmap:
        return load_npy(p, missing="missing (run `femtools uv` first)")
    if not p.is_file():
        raise InputError(p, "missing (run `femtools uv` first)")
    try:
        return np.load(p, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(p, f"not a readable .npy array ({exc})") from None


def read_model_uv(directory: str | os.PathLike, n_vertices: int | None = None) -> np.ndarray:
    """``(n, 2) float64`` model UVs of a uv output or of a pyramid level (``model_uv.npy``)."""
    d = Path(directory)
    p = d / UV_FILES["model_uv"] if d.is_dir() else d
    uv = _load(p)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError(p, f"expected (n, 2) texture coordinates, got shape {uv.shape}")
    if n_vertices is not None and len(uv) != n_vertices:
        raise InputError(p, f"{len(uv)} UVs but the model has {n_vertices} vertices")
    return uv.astype(np.float64)


def write_model_uv(directory: Path, uv: np.ndarray) -> str:
    """Write per-vertex model UVs into ``directory``; returns the file name."""
    save_npy(Path(directory) / UV_FILES["model_uv"], uv)
    return UV_FILES["model_uv"]


@dataclass(frozen=True, eq=False)
class UVOutput:
    """A ``femtools uv`` output as read back by :func:`read_uv`.

    Attributes
    ----------
    directory : Path
    meta : dict
        ``uv.json``.
    model_uv : (n, 2) float64
        UVs of the model's vertices in [0, 1]^2.
    texture_std : (K,) float64
        Coefficient standard deviations of the component maps.
    n_components : int
    """

    directory: Path
    meta: dict
    model_uv: np.ndarray
    texture_std: np.ndarray
    n_components: int

    def path(self, key: str) -> Path:
        """File of artifact ``key`` (a key of :data:`UV_FILES`)."""
        return self.directory / UV_FILES[key]

    def texture_mean(self, *, mmap: bool = False) -> np.ndarray:
        """``(h, w, 3) float32`` mean albedo map, RGB in [0, 1] (row 0 = v 1); ``mmap``: memory-mapped,
        read-only, read where it is used."""
        return _load(self.path("texture_mean"), mmap)

    def texture_pc(self, k: int, *, mmap: bool = False) -> np.ndarray:
        """``(h, w, 3) float32`` map of component ``k`` (unscaled: multiply by ``texture_std[k]``);
        ``mmap`` as :meth:`texture_mean`."""
        if not 0 <= k < self.n_components:
            raise InputError(self.directory, f"component {k} outside the {self.n_components} baked maps")
        return _load(self.directory / pc_file(k), mmap)


def read_uv(directory: str | os.PathLike) -> UVOutput:
    """Read and validate a ``femtools uv`` output.

    Raises
    ------
    InputError
        Naming the folder when it is not a uv output, or the file that is missing or bad.
    """
    from ..stage import open_output

    d, meta = open_output(directory, UV_JSON, "uv")
    std = _load(d / UV_FILES["texture_std"])
    n_pc = int(meta.get("texture", {}).get("n_components", len(std)))
    for k in (0, n_pc - 1) if n_pc else ():
        if not (d / pc_file(k)).is_file():
            raise InputError(d / pc_file(k), f"missing: uv.json lists {n_pc} component maps")
    return UVOutput(directory=d, meta=meta, model_uv=read_model_uv(d), texture_std=std.astype(np.float64),
                    n_components=n_pc)
