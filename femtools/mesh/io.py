"""Read any supported mesh file as a triangle :class:`~femtools.mesh.Mesh` (dispatch on suffix)."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import MeshFormatError
from .obj import read_obj, write_obj
from .ply import read_ply, write_ply
from .types import Mesh

__all__ = ["read_mesh", "write_mesh", "MESH_SUFFIXES"]

#: Suffixes :func:`read_mesh` understands.
MESH_SUFFIXES = (".obj", ".ply")


def read_mesh(path: str | os.PathLike) -> Mesh:
    """Read ``.obj`` (polygons triangulated along the shorter quad diagonal, uv kept) or ``.ply``.

    Vertex order is the file's. Raises :class:`~femtools.errors.MeshFormatError` for an
    unknown suffix or a malformed file.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        return read_obj(path).triangulated()
    if suffix == ".ply":
        return read_ply(path)
    raise MeshFormatError(path, f"unknown mesh format {suffix!r}; expected one of {', '.join(MESH_SUFFIXES)}")


def write_mesh(path: str | os.PathLike, mesh: Mesh) -> Path:
    """Write a :class:`Mesh` as ``.obj`` (with uv when present) or binary ``.ply``."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        return write_obj(path, mesh.V, mesh.F, mesh.uv, mesh.F_uv)
    if suffix == ".ply":
        return write_ply(path, mesh.V, mesh.F)
    raise MeshFormatError(path, f"unknown mesh format {suffix!r}; expected one of {', '.join(MESH_SUFFIXES)}")
