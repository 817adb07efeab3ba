"""Mesh types, the boundary validator, OBJ/PLY I/O and order-preserving triangulation.

Everything here keeps vertex order: readers never merge, drop or reorder vertices, and
:func:`triangulate` only splits faces.
"""

from .io import MESH_SUFFIXES, read_mesh, write_mesh
from .obj import read_obj, read_obj_vertices, write_obj
from .ply import read_ply, write_ply
from .triangulate import triangulate, triangulate_with_uv
from .types import Mesh, PolyMesh, polygon_sizes
from .validate import validate_faces, validate_mesh, validate_vertices

__all__ = [
    "Mesh",
    "PolyMesh",
    "polygon_sizes",
    "validate_mesh",
    "validate_vertices",
    "validate_faces",
    "read_obj",
    "read_obj_vertices",
    "write_obj",
    "read_ply",
    "write_ply",
    "triangulate",
    "triangulate_with_uv",
    "read_mesh",
    "write_mesh",
    "MESH_SUFFIXES",
]
