"""Landmark files: named vertex landmarks of a mesh, in a versioned JSON schema.

The schema (``docs/landmarks.md``)::

    {"schema": "femtools.landmarks", "version": 1, "mesh": "<what mesh>",
     "n_vertices": N, "units": "mm",
     "landmarks": [{"name": "nose_tip", "group": "nose", "vertex": 123,
                    "position": [x, y, z]}, ...]}

``position`` is optional (all landmarks have one or none). Users of the real FaceWarehouse and
BFM data supply their own files in this schema; ``femtools synth`` writes the 26 landmarks of
the paper (Sec. II-B) for both synthetic meshes.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import write_json
from .errors import InputError

__all__ = ["LANDMARK_SCHEMA", "LANDMARK_VERSION", "Landmarks", "read_landmarks", "write_landmarks"]

LANDMARK_SCHEMA = "femtools.landmarks"
LANDMARK_VERSION = 1


@dataclass(frozen=True, eq=False)
class Landmarks:
    """Named landmarks of one mesh.

    Attributes
    ----------
    names : tuple of str
        Unique names, in file order.
    groups : tuple of str
        Group of each landmark (``eyes``, ``nose``, ``mouth``, ``ears``, ...).
    vertices : (k,) int64
        Vertex index of each landmark (0-based).
    positions : (k, 3) float64, mm, or None
        Position of each landmark when the file records them.
    mesh : str
        What mesh the indices refer to.
    n_vertices : int or None
        Vertex count of that mesh.
    """

    names: tuple
    groups: tuple
    vertices: np.ndarray
    positions: np.ndarray | None = None
    mesh: str = ""
    n_vertices: int | None = None

    def __post_init__(self):
        v = np.array(self.vertices, dtype=np.int64).reshape(-1)
        v.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        object.__setattr__(self, "groups", tuple(str(g) for g in self.groups))
        if not (len(self.names) == len(self.groups) == len(v)):
            raise ValueError("names, groups and vertices must have the same length")
        if len(set(self.names)) != len(self.names):
            raise ValueError("landmark names must be unique")
        if self.positions is not None:
            p = np.array(self.positions, dtype=np.float64)
            if p.shape != (len(v), 3):
                raise ValueError(f"positions must be ({len(v)}, 3), got {p.shape}")
            p.setflags(write=False)
            object.__setattr__(self, "positions", p)

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Position of landmark ``name`` in the file order."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no landmark named {name!r}") from None

    def group(self, group: str) -> np.ndarray:
        """Indices (into the file order) of the landmarks of ``group``, ``(j,) int64``."""
        return np.array([i for i, g in enumerate(self.groups) if g == group], dtype=np.int64)


def write_landmarks(path: str | os.PathLike, landmarks: Landmarks) -> Path:
    """Write ``landmarks`` to ``path`` in the schema above, atomically."""
    items = []
    for i, (name, group) in enumerate(zip(landmarks.names, landmarks.groups)):
        item = {"name": name, "group": group, "vertex": int(landmarks.vertices[i])}
        if landmarks.positions is not None:
            item["position"] = [round(float(x), 6) for x in landmarks.positions[i]]
        items.append(item)
    doc = {"schema": LANDMARK_SCHEMA, "version": LANDMARK_VERSION, "mesh": landmarks.mesh,
           "n_vertices": landmarks.n_vertices, "units": "mm", "landmarks": items}
    return write_json(path, doc)


def _fail(path, problem):
    raise InputError(path, problem)


def read_landmarks(path: str | os.PathLike, *, n_vertices: int | None = None) -> Landmarks:
    """Read and validate a landmark file.

    Parameters
    ----------
    path : str or PathLike
    n_vertices : int, optional
        Vertex count of the mesh the landmarks will be used with; indices are checked against
        it (and against the file's own ``n_vertices``, which must agree when both are given).

    Raises
    ------
    InputError
        Naming the file: unreadable JSON, wrong schema or version, missing fields, duplicate
        names, an index out of range, a non-finite position, a unit other than mm.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        _fail(path, "landmark file not found")
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        _fail(path, f"not a JSON landmark file ({exc})")
    if not isinstance(doc, dict) or doc.get("schema") != LANDMARK_SCHEMA:
        _fail(path, f'not a landmark file: "schema" must be "{LANDMARK_SCHEMA}"')
    if doc.get("version") != LANDMARK_VERSION:
        _fail(path, f"unsupported landmark schema version {doc.get('version')!r}; "
                    f"this femtools reads version {LANDMARK_VERSION}")
    if doc.get("units", "mm") != "mm":
        _fail(path, f"units must be \"mm\", got {doc.get('units')!r}")
    file_n = doc.get("n_vertices")
    if file_n is not None and (not isinstance(file_n, int) or isinstance(file_n, bool) or file_n <= 0):
        _fail(path, f"n_vertices must be a positive integer, got {file_n!r}")
    if n_vertices is not None and file_n is not None and file_n != n_vertices:
        _fail(path, f"landmarks are for a mesh of {file_n} vertices, not {n_vertices}")
    limit = n_vertices if n_vertices is not None else file_n
    items = doc.get("landmarks")
    if not isinstance(items, list) or not items:
        _fail(path, '"landmarks" must be a non-empty list')
    names, groups, verts, pos = [], [], [], []
    for i, it in enumerate(items):
        if not isinstance(it, dict):
            _fail(path, f"landmark {i} is not an object")
        name, group, v = it.get("name"), it.get("group", ""), it.get("vertex")
        if not isinstance(name, str) or not name:
            _fail(path, f"landmark {i} has no name")
        if not isinstance(group, str):
            _fail(path, f"landmark {name!r}: group must be a string")
        if name in names:
            _fail(path, f"duplicate landmark name {name!r}")
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            _fail(path, f"landmark {name!r}: vertex must be a non-negative integer, got {v!r}")
        if limit is not None and v >= limit:
            _fail(path, f"landmark {name!r}: vertex {v} out of range for {limit} vertices")
        p = it.get("position")
        if p is not None:
            if (not isinstance(p, list) or len(p) != 3
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in p)):
                _fail(path, f"landmark {name!r}: position must be [x, y, z]")
            if not all(math.isfinite(x) for x in p):
                _fail(path, f"landmark {name!r}: position is not finite")
        names.append(name)
        groups.append(group)
        verts.append(v)
        pos.append(p)
    has = [p is not None for p in pos]
    if any(has) and not all(has):
        _fail(path, "either every landmark has a position or none has")
    positions = np.array(pos, dtype=np.float64) if all(has) else None
    return Landmarks(names=tuple(names), groups=tuple(groups), vertices=np.array(verts, dtype=np.int64),
                     positions=positions, mesh=str(doc.get("mesh", "")), n_vertices=file_n)
