"""Correspondence maps between the resolution levels of the pyramid (paper II-C).

A level keeps a subset of the full-resolution vertices, so

* level -> full is an exact vertex index, ``level_to_full (k,) int64``;
* full -> level is barycentric: every full vertex of the *mean* face projected onto the level
  surface (closest point), ``face (n,)``, ``bary (n, 3)``, plus its nearest level vertex and
  the distances. Kept vertices land on themselves (distance 0).

Maps between two levels compose from these: a vertex of level ``a`` is full vertex
``level_to_full_a[j]``, so its place on level ``b`` is row ``level_to_full_a[j]`` of
``full_to_level_b``; when the levels are nested (chained decimation) it is also an exact
vertex of ``b`` where ``b`` is finer.

Saved as ``.npz`` (no pickles): :func:`save_level_map` / :func:`load_level_map`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..arrays import readonly_copy
from ..errors import InputError

__all__ = ["LevelMap", "level_map", "between", "save_level_map", "load_level_map", "save_between",
           "MAP_KEYS"]

MAP_KEYS = ("level_to_full", "face", "bary", "nearest", "distance", "nearest_distance", "n_full")


@dataclass(frozen=True, eq=False)
class LevelMap:
    """Maps between full resolution (``n`` vertices) and one level (``k`` vertices); read-only.

    Attributes
    ----------
    level_to_full : (k,) int64
        The full vertex each level vertex is.
    face : (n,) int64
        Level face holding the closest level-surface point of each full (mean-face) vertex.
    bary : (n, 3) float64
        Its barycentric coordinates on ``F_level[face]`` (rows sum to 1, non-negative).
    nearest : (n,) int64
        Nearest level vertex of each full vertex (Euclidean, mean face).
    distance : (n,) float64, mm
        Full vertex to level surface.
    nearest_distance : (n,) float64, mm
        Full vertex to its nearest level vertex.
    """

    level_to_full: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    nearest: np.ndarray
    distance: np.ndarray
    nearest_distance: np.ndarray

    @property
    def n_full(self) -> int:
        return int(len(self.face))

    @property
    def n_level(self) -> int:
        return int(len(self.level_to_full))

    def to_level(self, X_full: np.ndarray) -> np.ndarray:
        """Rows of a full-resolution per-vertex array at the level's vertices, ``(k, ...)``."""
        X = np.asarray(X_full)
        if X.shape[0] != self.n_full:
            raise InputError("X_full", f"expected {self.n_full} rows (full vertices), got {X.shape[0]}")
        return X[self.level_to_full]

    def to_full(self, X_level: np.ndarray, F_level: np.ndarray) -> np.ndarray:
        """Interpolate a level per-vertex array at every full vertex, ``(n, ...)`` float64.

        Parameters
        ----------
        X_level : (k, ...) float
            E.g. a level synthesis ``(k, 3)`` mm.
        F_level : (f, 3) int64
            The level's faces (``face`` indexes them).
        """
        X = np.asarray(X_level, dtype=np.float64)
        if X.shape[0] != self.n_level:
            raise InputError("X_level", f"expected {self.n_level} rows (level vertices), got {X.shape[0]}")
        corners = np.asarray(F_level, dtype=np.int64)[self.face]
        return np.einsum("nj,nj...->n...", self.bary, X[corners])


def level_map(V_full: np.ndarray, V_level: np.ndarray, F_level: np.ndarray, level_to_full: np.ndarray) -> LevelMap:
    """Compute the maps of one level from the mean face.

    Parameters
    ----------
    V_full : (n, 3) float64, mm
        Full-resolution mean face.
    V_level : (k, 3) float64, mm
        Level vertices (``V_full[level_to_full]`` for vertex-subset levels).
    F_level : (f, 3) int64
    level_to_full : (k,) int64

    Returns
    -------
    LevelMap
    """
    from ..geometry.surface import SurfaceQuery

    idx = np.asarray(level_to_full, dtype=np.int64)
    V_full = np.asarray(V_full, dtype=np.float64)
    if idx.ndim != 1 or len(idx) != len(V_level) or (idx.size and (idx.min() < 0 or idx.max() >= len(V_full))):
        raise InputError("level_to_full", f"expected {len(V_level)} indices into {len(V_full)} full vertices")
    q = SurfaceQuery(V_level, F_level, name="level")
    cp = q.closest_points(V_full)
    nearest, nd = q.nearest_vertices(V_full)
    face, bary, distance = np.array(cp.face), np.array(cp.bary), np.array(cp.distance)
    # A kept vertex is a corner of the level mesh: pin it there exactly (the float32 BVH would
    # leave ~1e-6 weights elsewhere), so full -> level -> full is the identity at kept vertices.
    corner_face, corner_slot = _vertex_corner(np.asarray(F_level, dtype=np.int64), len(idx))
    face[idx] = corner_face
    bary[idx] = 0.0
    bary[idx, corner_slot] = 1.0
    distance[idx] = 0.0
    nearest[idx] = np.arange(len(idx))
    nd = np.array(nd)
    nd[idx] = 0.0
    return LevelMap(level_to_full=readonly_copy(idx), face=readonly_copy(face, np.int64),
                    bary=readonly_copy(bary, np.float64), nearest=readonly_copy(nearest, np.int64),
                    distance=readonly_copy(distance, np.float64), nearest_distance=readonly_copy(nd, np.float64))


def _vertex_corner(F: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """One (face, corner slot) per vertex of a mesh in which every vertex is referenced."""
    face = np.full(k, -1, dtype=np.int64)
    slot = np.zeros(k, dtype=np.int64)
    flat = F.ravel()
    # later writes win; any incident face will do
    face[flat] = np.repeat(np.arange(len(F)), 3)
    slot[flat] = np.tile(np.arange(3), len(F))
    if (face < 0).any():
        raise InputError("F_level", "has unreferenced vertices")
    return face, slot


def between(map_a: LevelMap, map_b: LevelMap) -> dict[str, np.ndarray]:
    """Maps from level ``a`` to level ``b`` composed through full resolution.

    Returns
    -------
    dict
        ``face (k_a,)``, ``bary (k_a, 3)``, ``nearest (k_a,)``, ``distance (k_a,)`` mm: each
        ``a`` vertex on the ``b`` surface (mean face); ``vertex (k_a,) int64``: the ``b``
        vertex that *is* the ``a`` vertex, or -1 where ``b`` does not keep it (all kept when
        ``b`` is a finer level of a nested pyramid).
    """
    if map_a.n_full != map_b.n_full:
        raise InputError("maps", f"levels of different full meshes ({map_a.n_full} and {map_b.n_full} vertices)")
    rows = map_a.level_to_full
    inverse_b = np.full(map_b.n_full, -1, dtype=np.int64)
    inverse_b[map_b.level_to_full] = np.arange(map_b.n_level)
    return {"face": map_b.face[rows].copy(), "bary": map_b.bary[rows].copy(), "nearest": map_b.nearest[rows].copy(),
            "distance": map_b.distance[rows].copy(), "vertex": inverse_b[rows]}


def save_level_map(path: str | os.PathLike, m: LevelMap) -> Path:
    """Write a :class:`LevelMap` as ``.npz`` (keys :data:`MAP_KEYS`) atomically."""
    from ..atomic import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, level_to_full=m.level_to_full, face=m.face, bary=m.bary, nearest=m.nearest,
                     distance=m.distance, nearest_distance=m.nearest_distance, n_full=np.int64(m.n_full))
    return path


def load_level_map(path: str | os.PathLike) -> LevelMap:
    """Read a map written by :func:`save_level_map`; :class:`InputError` naming the file if bad."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in MAP_KEYS}
    except FileNotFoundError:
        raise InputError(path, "level map file does not exist") from None
    except KeyError as exc:
        raise InputError(path, f"not a level map: missing array {exc}") from None
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(path, f"cannot be read as .npz ({exc})") from None
    n, k = int(data["n_full"]), len(data["level_to_full"])
    if any(len(data[key]) != n for key in ("face", "bary", "nearest", "distance", "nearest_distance")) \
            or data["bary"].shape[1:] != (3,):
        raise InputError(path, f"inconsistent level map: arrays do not all have {n} rows")
    if k and (data["level_to_full"].min() < 0 or data["level_to_full"].max() >= n):
        raise InputError(path, f"level_to_full holds indices outside [0, {n})")
    if n and (data["nearest"].min() < 0 or data["nearest"].max() >= k):
        raise InputError(path, f"nearest holds indices outside [0, {k})")
    return LevelMap(**{key: readonly_copy(data[key]) for key in MAP_KEYS if key != "n_full"})


def save_between(path: str | os.PathLike, maps: dict[int, LevelMap]) -> Path:
    """Write every level-to-level map into one ``.npz``: keys ``"<a>_to_<b>_<field>"``.

    ``a, b`` are level vertex counts (``"full"`` for full resolution is not needed: that is
    each level's own map).
    """
    from ..atomic import atomic_path

    arrays = {}
    for a, ma in maps.items():
        for b, mb in maps.items():
            if a != b:
                for key, v in between(ma, mb).items():
                    arrays[f"{a}_to_{b}_{key}"] = v
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
    return path
