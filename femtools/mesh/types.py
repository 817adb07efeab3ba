"""Immutable mesh containers: :class:`Mesh` (triangles) and :class:`PolyMesh` (OBJ polygons).

Both validate on construction and store read-only copies, so a mesh handed to several stages
cannot be changed behind their backs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence, Union

import numpy as np

from ..arrays import readonly_copy
from ..errors import MeshValidationError
from .validate import validate_faces, validate_vertices

__all__ = ["Mesh", "PolyMesh", "Polygons", "polygon_sizes"]

#: Polygons: ``(m, k) int64`` when every face has k corners, else a tuple of 1-D int64 arrays.
Polygons = Union[np.ndarray, tuple]


_frozen = readonly_copy


def _check_polygons(faces, n: int, name: str) -> Polygons:
    """Return faces as read-only ``(m, k) int64`` or a tuple of read-only int64 arrays."""
    if isinstance(faces, np.ndarray) or (
        isinstance(faces, Sequence) and len(faces) and len({np.size(f) for f in faces}) == 1
    ):
        arr = np.asarray(faces)
        if arr.dtype == object:
            raise MeshValidationError(name, "faces are not an integer array")
        return _frozen(validate_faces(arr, n, name=name, corners=None))
    if isinstance(faces, Sequence) and len(faces) == 0:
        return _frozen(np.zeros((0, 3), dtype=np.int64))
    out = []
    for i, f in enumerate(faces):
        fa = np.asarray(f).reshape(1, -1)
        if fa.shape[1] < 3:
            raise MeshValidationError(name, f"face {i} has {fa.shape[1]} corners; at least 3 are needed")
        try:
            out.append(_frozen(validate_faces(fa, n, name=name, corners=None)[0]))
        except MeshValidationError as exc:
            raise MeshValidationError(name, f"face {i}: {exc.problem}") from None
    return tuple(out)


def polygon_sizes(faces: Polygons) -> np.ndarray:
    """Number of corners of each polygon, ``(m,) int64``."""
    if isinstance(faces, np.ndarray):
        return np.full(len(faces), faces.shape[1], dtype=np.int64)
    return np.array([len(f) for f in faces], dtype=np.int64)


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh with optional per-corner texture coordinates.

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64, 0-based, CCW seen from outside
    uv : (t, 2) float64 or None
        Texture coordinates.
    F_uv : (m, 3) int64 or None
        Index of the uv of each face corner; required with ``uv``.

    Arrays are stored as read-only copies; structure is validated (shapes, finite values,
    index range) but degenerate or duplicate faces are allowed here; use
    :func:`femtools.mesh.validate_mesh` to reject them at a stage boundary.
    """

    V: np.ndarray
    F: np.ndarray
    uv: np.ndarray | None = None
    F_uv: np.ndarray | None = None
    name: str = "mesh"

    def __post_init__(self):
        V = validate_vertices(self.V, name=self.name)
        F = validate_faces(self.F, len(V), name=self.name, corners=3)
        object.__setattr__(self, "V", _frozen(V))
        object.__setattr__(self, "F", _frozen(F))
        if (self.uv is None) != (self.F_uv is None):
            raise MeshValidationError(self.name, "uv and F_uv must be given together")
        if self.uv is not None:
            uv = validate_vertices(self.uv, name=f"{self.name} (uv)", dim=2)
            F_uv = validate_faces(self.F_uv, len(uv), name=f"{self.name} (F_uv)", corners=3)
            if len(F_uv) != len(F):
                raise MeshValidationError(self.name, f"F_uv has {len(F_uv)} faces but F has {len(F)}")
            object.__setattr__(self, "uv", _frozen(uv))
            object.__setattr__(self, "F_uv", _frozen(F_uv))

    @property
    def n_vertices(self) -> int:
        return int(len(self.V))

    @property
    def n_faces(self) -> int:
        return int(len(self.F))


@dataclass(frozen=True, eq=False)
class PolyMesh:
    """A polygon mesh as an OBJ holds it (FaceWarehouse and ICT are quads with uv).

    Parameters
    ----------
    V : (n, 3) float64, mm (or the file's unit until a dataset loader scales it)
    faces : (m, k) int64 or tuple of int64 arrays
        0-based polygons; uniform (``k=4`` for quads) when every face has the same size.
    uv : (t, 2) float64 or None
    faces_uv : same layout as ``faces``, or None
        uv index of each polygon corner.
    """

    V: np.ndarray
    faces: Polygons
    uv: np.ndarray | None = None
    faces_uv: Polygons | None = None
    name: str = "mesh"

    def __post_init__(self):
        V = validate_vertices(self.V, name=self.name)
        object.__setattr__(self, "V", _frozen(V))
        object.__setattr__(self, "faces", _check_polygons(self.faces, len(V), self.name))
        if (self.uv is None) != (self.faces_uv is None):
            raise MeshValidationError(self.name, "uv and faces_uv must be given together")
        if self.uv is not None:
            uv = validate_vertices(self.uv, name=f"{self.name} (uv)", dim=2)
            fuv = _check_polygons(self.faces_uv, len(uv), f"{self.name} (faces_uv)")
            if not np.array_equal(polygon_sizes(fuv), polygon_sizes(self.faces)):
                raise MeshValidationError(self.name, "faces_uv polygons do not match the sizes of faces")
            object.__setattr__(self, "uv", _frozen(uv))
            object.__setattr__(self, "faces_uv", fuv)

    @property
    def n_vertices(self) -> int:
        return int(len(self.V))

    @property
    def n_faces(self) -> int:
        return int(len(self.faces))

    @property
    def is_uniform(self) -> bool:
        """True when every polygon has the same number of corners (faces is one array)."""
        return isinstance(self.faces, np.ndarray)

    def triangulated(self) -> Mesh:
        """This mesh as a :class:`Mesh` (see :func:`femtools.mesh.triangulate`); vertices kept."""
        from .triangulate import triangulate_with_uv

        F, F_uv, _ = triangulate_with_uv(self.faces, self.faces_uv, self.V)
        return Mesh(self.V, F, self.uv if F_uv is not None else None, F_uv, name=self.name)
