"""The ``decimate`` stage's artifact contract: the pyramid's file names and :func:`read_pyramid`.

A pyramid level folder is a model bundle plus ``maps.npz`` and the carried per-vertex data, each
written by its owner's writer (transfer arrays, model UVs, semantics), so a level is read with the
same readers as the full-resolution outputs, and ``core_rows.npy``: the level's core, vertex-major
(:func:`vertex_major_core`), which every fit at the level gathers its rows from, written once here
instead of being rebuilt by every fitting process (:meth:`PyramidLevel.core_rows` memory-maps it).
Fitting reads levels only through :func:`read_pyramid`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["PYRAMID_JSON", "MAPS_BETWEEN", "LEVEL_MAP", "CORE_ROWS", "level_dirname", "vertex_major_core",
           "PyramidLevel", "PyramidOutput", "read_pyramid"]

#: the record every decimate output has (the stage's marker)
PYRAMID_JSON = "pyramid.json"
#: every level-to-level map (:func:`femtools.pyramid.maps.save_between`)
MAPS_BETWEEN = "maps_between.npz"
#: a level's maps to and from full resolution (:func:`femtools.pyramid.maps.save_level_map`)
LEVEL_MAP = "maps.npz"
#: a level's core rows, vertex-major (:func:`vertex_major_core`); absent from builds made before it
CORE_ROWS = "core_rows.npy"
#: vertices whose rows :meth:`PyramidLevel.core_rows` compares with the level's core (spread evenly)
_CHECKED_VERTICES = 16


def vertex_major_core(core: np.ndarray) -> np.ndarray:
    """The core ``(K_id, K_exp, 3k)`` vertex-major: ``(3k, K_id, K_exp)``, C-contiguous, same dtype.

    Row ``3 j + c`` is coordinate ``c`` of vertex ``j``, one contiguous ``K_id x K_exp`` slab, so a
    fit gathers the rows of a vertex set without striding through the whole core
    (:class:`femtools.fitting.core_rows.CoreRows` holds the same array for every vertex).
    """
    return np.ascontiguousarray(np.moveaxis(np.asarray(core), 2, 0))


def level_dirname(target: int) -> str:
    """Folder of the level with ``target`` vertices: ``level_8000``."""
    return f"level_{int(target)}"


@dataclass(frozen=True)
class PyramidLevel:
    """One level of a pyramid output.

    Attributes
    ----------
    target : int
        Target vertex count (the folder's name).
    directory : Path
    n_vertices, n_faces : int
    files : tuple of str
        What was carried onto the level (``maps.npz``, albedo, UVs, semantics).
    """

    target: int
    directory: Path
    n_vertices: int
    n_faces: int
    files: tuple

    def model(self, *, mmap: bool = True):
        """The level's :class:`~femtools.model.BilinearModel` (rows of the full model)."""
        from ..model import load_bundle

        return load_bundle(self.directory, mmap=mmap)

    def level_map(self):
        """The level's :class:`~femtools.pyramid.maps.LevelMap` (``level_to_full``, barycentric map back)."""
        from .maps import load_level_map

        return load_level_map(self.directory / LEVEL_MAP)

    def transfer(self):
        """The carried albedo and segments (:class:`~femtools.transfer.artifacts.TransferOutput`, no map)."""
        from ..transfer.artifacts import read_transfer

        return read_transfer(self.directory, n_vertices=self.n_vertices, carried=True)

    def model_uv(self, *, atlas: bool = False):
        """The carried ``(k, 2)`` per-vertex model UVs; ``atlas``: the level's whole
        :class:`~femtools.uv.atlas.ModelAtlas` (per-corner rows, exact on every face)."""
        from ..uv.artifacts import read_model_uv

        faces = self.model().faces if atlas else None
        return read_model_uv(self.directory, self.n_vertices, atlas=atlas, faces=faces)

    def semantics(self):
        """The carried semantics (indices into the level's vertices)."""
        from ..semantics.artifacts import read_semantics_output

        return read_semantics_output(self.directory, n_vertices=self.n_vertices)

    def has(self, what: str) -> bool:
        """Whether the level carries ``albedo``, ``uv``, ``semantics`` or ``core_rows``."""
        from ..semantics.artifacts import SEMANTICS_FILE
        from ..transfer.artifacts import TRANSFER_FILES
        from ..uv.artifacts import UV_FILES

        name = {"albedo": TRANSFER_FILES["albedo_mean"], "uv": UV_FILES["model_uv"], "semantics": SEMANTICS_FILE,
                "core_rows": CORE_ROWS}[what]
        return name in self.files

    def core_rows(self, model) -> np.ndarray | None:
        """The level's vertex-major core rows (:data:`CORE_ROWS`), memory-mapped read-only.

        Parameters
        ----------
        model : BilinearModel
            The level's model (:meth:`model`), which the file must be the rows of.

        Returns
        -------
        (3k, K_id, K_exp) ndarray in the core's dtype, or None
            None for a level written before the file existed (not listed in ``pyramid.json``):
            the caller computes the rows from the core, as then.

        Raises
        ------
        InputError
            Naming the file when it is unreadable, of another shape or dtype than the level's
            core, or not the rows of this core (another model's: a sample of vertices is
            compared exactly).
        """
        if CORE_ROWS not in self.files:
            return None
        p = self.directory / CORE_ROWS
        core = model.core
        want = (core.shape[2], core.shape[0], core.shape[1])
        try:
            rows = np.asarray(np.load(p, mmap_mode="r", allow_pickle=False))
        except (OSError, ValueError) as exc:
            raise InputError(p, f"is not a readable .npy array ({exc}): rerun `femtools decimate`") from None
        if rows.shape != want or rows.dtype != core.dtype:
            raise InputError(p, f"holds {rows.dtype} {rows.shape}, but the level's core needs {core.dtype} {want}: "
                                "rerun `femtools decimate`")
        v = np.unique(np.linspace(0, want[0] // 3 - 1, _CHECKED_VERTICES).astype(np.int64))
        cols = (3 * v[:, None] + np.arange(3)).ravel()
        if not np.array_equal(rows[cols], np.moveaxis(core[:, :, cols], 2, 0)):
            raise InputError(p, "does not hold this level's core rows (another model's?): rerun `femtools decimate`")
        return rows


@dataclass(frozen=True)
class PyramidOutput:
    """A ``femtools decimate`` output as read back by :func:`read_pyramid`.

    Attributes
    ----------
    directory : Path
    meta : dict
        ``pyramid.json``.
    n_full_vertices : int
    levels : dict of int -> PyramidLevel
        By target vertex count, finest first.
    """

    directory: Path
    meta: dict
    n_full_vertices: int
    levels: dict

    @property
    def maps_between(self) -> Path:
        return self.directory / MAPS_BETWEEN

    def level(self, target: int) -> PyramidLevel:
        """The level of ``target`` vertices; InputError naming the pyramid and its levels if absent."""
        try:
            return self.levels[int(target)]
        except KeyError:
            raise InputError(self.directory, f"has no level {target}; levels: "
                                             f"{', '.join(str(k) for k in self.levels)}") from None


def read_pyramid(directory: str | os.PathLike) -> PyramidOutput:
    """Read and check a ``femtools decimate`` output (every listed level folder must exist).

    Raises
    ------
    InputError
        Naming the folder when it is not a decimate output, or the level folder that is missing.
    """
    from ..stage import open_output

    d, meta = open_output(directory, PYRAMID_JSON, "decimate")
    p = d / PYRAMID_JSON
    if not isinstance(meta.get("levels"), dict):
        raise InputError(p, "does not list the levels")
    levels = {}
    for key, v in sorted(meta["levels"].items(), key=lambda kv: -int(kv[0])):
        ldir = d / v.get("dir", level_dirname(int(key)))
        if not (ldir / LEVEL_MAP).is_file():
            raise InputError(ldir, f"level {key} listed in {PYRAMID_JSON} is missing or has no {LEVEL_MAP}")
        levels[int(key)] = PyramidLevel(target=int(key), directory=ldir, n_vertices=int(v["n_vertices"]),
                                        n_faces=int(v["n_faces"]), files=tuple(v.get("files", ())))
    return PyramidOutput(directory=d, meta=meta, n_full_vertices=int(meta.get("n_full_vertices", 0)), levels=levels)
