"""The ``uv`` stage's artifact contract: its file names, :func:`read_uv` and the model-UV writer
the pyramid uses for each level's carried copy."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import load_npy, save_npy
from ..errors import InputError

__all__ = ["UV_FILES", "UV_JSON", "ATLAS_FILES", "pc_file", "UVOutput", "read_uv", "write_model_uv", "read_model_uv",
           "write_model_atlas", "has_model_atlas"]

UV_FILES = {
    "donor_uv": "donor_uv.npy",
    "donor_uv_faces": "donor_uv_faces.npy",
    "donor_uv_vertex_map": "donor_uv_vertex_map.npy",
    "model_uv": "model_uv.npy",
    "model_atlas_uv": "model_atlas_uv.npy",
    "model_atlas_faces": "model_atlas_faces.npy",
    "model_atlas_vertex_map": "model_atlas_vertex_map.npy",
    "model_atlas_chart": "model_atlas_chart.npy",
    "model_atlas_seams": "model_atlas_seams.npy",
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
#: the model atlas's arrays (:class:`~femtools.uv.atlas.ModelAtlas` field -> key of :data:`UV_FILES`)
ATLAS_FILES = {"uv": "model_atlas_uv", "faces_uv": "model_atlas_faces", "vertex_map": "model_atlas_vertex_map",
               "chart": "model_atlas_chart", "seams": "model_atlas_seams"}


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


def read_model_uv(directory: str | os.PathLike, n_vertices: int | None = None, *, atlas: bool = False,
                  faces=None):
    """Model UVs of a uv output or of a pyramid level.

    Parameters
    ----------
    directory : path-like
        The folder (or its ``model_uv.npy``).
    n_vertices : int, optional
        The model's vertex count, checked.
    atlas : bool
        False: the ``(n, 2) float64`` per-vertex UVs (``model_uv.npy``, exact on every face off a
        seam). True: the whole :class:`~femtools.uv.atlas.ModelAtlas` (per-corner rows
        ``faces_uv`` into ``uv``, exact on every face); a folder written before the atlas gives its
        per-vertex UVs as one chart over ``faces``.
    faces : (m, 3) int64, optional
        The model's faces, for a folder without atlas files (``atlas=True``).

    Raises
    ------
    InputError
        Naming the missing or bad file, or the count that does not match.
    """
    d = Path(directory)
    p = d / UV_FILES["model_uv"] if d.is_dir() else d
    uv = _load(p)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError(p, f"expected (n, 2) texture coordinates, got shape {uv.shape}")
    if n_vertices is not None and len(uv) != n_vertices:
        raise InputError(p, f"{len(uv)} UVs but the model has {n_vertices} vertices")
    uv = uv.astype(np.float64)
    return _read_atlas(p.parent, uv, faces) if atlas else uv


def has_model_atlas(directory: str | os.PathLike) -> bool:
    """Whether a uv output or pyramid level holds the atlas arrays (written since issue 21)."""
    return (Path(directory) / UV_FILES["model_atlas_uv"]).is_file()


def _read_atlas(d: Path, uv: np.ndarray, faces):
    from .atlas import ModelAtlas

    n = len(uv)
    if not has_model_atlas(d):
        if faces is None:
            raise InputError(d / UV_FILES["model_atlas_uv"], "missing (run `femtools uv` again for the model atlas)")
        F = np.asarray(faces, dtype=np.int64)
        return ModelAtlas(uv=uv, faces_uv=F, vertex_map=np.arange(n), chart=np.zeros(len(F), dtype=np.int64))
    arrays = {k: _load(d / UV_FILES[key]) for k, key in ATLAS_FILES.items()}
    a_uv, R, vm = arrays["uv"], arrays["faces_uv"], arrays["vertex_map"]
    if a_uv.ndim != 2 or a_uv.shape[1] != 2 or len(vm) != len(a_uv) or not np.array_equal(a_uv[:n], uv):
        raise InputError(d / UV_FILES["model_atlas_uv"], f"expected ({len(vm)}, 2) atlas UVs whose first {n} rows "
                                                         "are model_uv.npy")
    if R.ndim != 2 or R.shape[1] != 3 or (R.size and (R.min() < 0 or R.max() >= len(a_uv))) or \
            len(arrays["chart"]) != len(R) or not np.array_equal(vm[:n], np.arange(n)):
        raise InputError(d / UV_FILES["model_atlas_faces"], f"expected (m, 3) rows into {len(a_uv)} atlas UVs, one "
                         f"chart per face, and a vertex map starting with the {n} model vertices")
    placement = {}
    if (d / UV_FILES["uv"]).is_file():
        import json

        placement = json.loads((d / UV_FILES["uv"]).read_text()).get("atlas", {})
    return ModelAtlas(uv=a_uv, faces_uv=R, vertex_map=vm, chart=arrays["chart"], seams=arrays["seams"],
                      donor_scale=placement.get("donor_scale", 1.0),
                      donor_offset=np.asarray(placement.get("donor_offset", (0.0, 0.0)), dtype=np.float64))


def write_model_uv(directory: Path, uv: np.ndarray) -> str:
    """Write per-vertex model UVs into ``directory``; returns the file name."""
    save_npy(Path(directory) / UV_FILES["model_uv"], uv)
    return UV_FILES["model_uv"]


def write_model_atlas(directory: Path, atlas) -> list[str]:
    """Write a :class:`~femtools.uv.atlas.ModelAtlas`: ``model_uv.npy`` (its per-vertex rows) and the
    atlas arrays (:data:`ATLAS_FILES`); returns the file names."""
    names = [write_model_uv(directory, atlas.uv[:atlas.n_vertices])]
    for field_name, key in ATLAS_FILES.items():
        save_npy(Path(directory) / UV_FILES[key], getattr(atlas, field_name))
        names.append(UV_FILES[key])
    return names


@dataclass(frozen=True, eq=False)
class UVOutput:
    """A ``femtools uv`` output as read back by :func:`read_uv`.

    Attributes
    ----------
    directory : Path
    meta : dict
        ``uv.json``.
    model_uv : (n, 2) float64
        UVs of the model's vertices in [0, 1]^2 (the atlas's per-vertex rows).
    texture_std : (K,) float64
        Coefficient standard deviations of the component maps.
    n_components : int
    model_atlas : ModelAtlas or None
        The whole atlas (per-corner UVs, :func:`read_model_uv` with ``atlas=True``); None for an
        output written before the atlas.
    """

    directory: Path
    meta: dict
    model_uv: np.ndarray
    texture_std: np.ndarray
    n_components: int
    model_atlas: object = None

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
                    n_components=n_pc, model_atlas=read_model_uv(d, atlas=True) if has_model_atlas(d) else None)
