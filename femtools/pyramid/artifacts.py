"""The ``decimate`` stage's artifact contract: the pyramid's file names and :func:`read_pyramid`.

A pyramid level folder is a model bundle plus ``maps.npz`` and the carried per-vertex data, each
written by its owner's writer (transfer arrays, model UVs, semantics), so a level is read with the
same readers as the full-resolution outputs. Fitting reads levels only through :func:`read_pyramid`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError

__all__ = ["PYRAMID_JSON", "MAPS_BETWEEN", "LEVEL_MAP", "level_dirname", "PyramidLevel", "PyramidOutput",
           "read_pyramid"]

#: the record every decimate output has (the stage's marker)
PYRAMID_JSON = "pyramid.json"
#: every level-to-level map (:func:`femtools.pyramid.maps.save_between`)
MAPS_BETWEEN = "maps_between.npz"
#: a level's maps to and from full resolution (:func:`femtools.pyramid.maps.save_level_map`)
LEVEL_MAP = "maps.npz"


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

    def model_uv(self):
        """The carried ``(k, 2)`` model UVs."""
        from ..uv.artifacts import read_model_uv

        return read_model_uv(self.directory, self.n_vertices)

    def semantics(self):
        """The carried semantics (indices into the level's vertices)."""
        from ..semantics.artifacts import read_semantics_output

        return read_semantics_output(self.directory, n_vertices=self.n_vertices)

    def has(self, what: str) -> bool:
        """Whether the level carries ``albedo``, ``uv`` or ``semantics``."""
        from ..semantics.artifacts import SEMANTICS_FILE
        from ..transfer.artifacts import TRANSFER_FILES
        from ..uv.artifacts import UV_FILES

        name = {"albedo": TRANSFER_FILES["albedo_mean"], "uv": UV_FILES["model_uv"], "semantics": SEMANTICS_FILE}[what]
        return name in self.files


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
