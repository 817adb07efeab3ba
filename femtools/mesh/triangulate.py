"""Polygon triangulation that keeps every vertex where it is and reports each triangle's source.

Rules (documented because downstream correspondence maps depend on them):

* triangles pass through unchanged;
* a quad ``(a, b, c, d)`` is split along the diagonal ``a-c`` into ``(a, b, c), (a, c, d)``;
  when ``V`` is given the shorter diagonal is used instead, ``b-d`` giving
  ``(a, b, d), (b, c, d)`` (ties keep ``a-c``), which avoids slivers on sheared quads;
* an n-gon (n > 4) is fanned from its first corner: ``(p0, p_i, p_i+1)``.

Every rule keeps the cyclic corner order, so a CCW polygon yields CCW triangles.
"""

from __future__ import annotations

import numpy as np

from ..errors import MeshValidationError
from .types import Polygons

__all__ = ["triangulate", "triangulate_with_uv"]


def _corner_pattern(faces: Polygons, V: np.ndarray | None):
    """Return ``(source_face (t,), corners (t, 3))``: local corner positions of each triangle."""
    if isinstance(faces, np.ndarray):
        groups = [(np.arange(len(faces)), faces)]
    else:
        sizes = np.array([len(f) for f in faces], dtype=np.int64)
        groups = []
        for k in np.unique(sizes):
            idx = np.flatnonzero(sizes == k)
            groups.append((idx, np.stack([faces[i] for i in idx]).astype(np.int64)))
    src_parts, tri_parts = [], []
    for idx, block in groups:
        k = block.shape[1]
        if k < 3:
            raise MeshValidationError("faces", f"polygons with {k} corners cannot be triangulated")
        if k == 3:
            src_parts.append(idx)
            tri_parts.append(np.broadcast_to(np.array([0, 1, 2]), (len(idx), 3)))
            continue
        if k == 4:
            first = np.array([[0, 1, 2], [0, 2, 3]])
            second = np.array([[0, 1, 3], [1, 2, 3]])
            use_bd = np.zeros(len(idx), dtype=bool)
            if V is not None:
                d_ac = np.linalg.norm(V[block[:, 0]] - V[block[:, 2]], axis=1)
                d_bd = np.linalg.norm(V[block[:, 1]] - V[block[:, 3]], axis=1)
                use_bd = d_bd < d_ac
            pattern = np.where(use_bd[:, None, None], second[None], first[None])  # (q, 2, 3)
            src_parts.append(np.repeat(idx, 2))
            tri_parts.append(pattern.reshape(-1, 3))
            continue
        fan = np.stack([np.zeros(k - 2, dtype=np.int64), np.arange(1, k - 1), np.arange(2, k)], axis=1)
        src_parts.append(np.repeat(idx, k - 2))
        tri_parts.append(np.tile(fan, (len(idx), 1)))
    if not src_parts:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3), dtype=np.int64)
    src = np.concatenate(src_parts)
    corners = np.concatenate([np.asarray(t, dtype=np.int64) for t in tri_parts])
    # Order triangles by source face (stable) so triangles of face i precede those of face i+1.
    order = np.argsort(src, kind="stable")
    return src[order], corners[order]


def _apply(faces: Polygons, src: np.ndarray, corners: np.ndarray) -> np.ndarray:
    if isinstance(faces, np.ndarray):
        return np.asarray(faces, dtype=np.int64)[src[:, None], corners]
    out = np.empty((len(src), 3), dtype=np.int64)
    for t, (s, c) in enumerate(zip(src, corners)):
        out[t] = np.asarray(faces[s])[c]
    return out


def _as_polygons(faces) -> Polygons:
    if isinstance(faces, np.ndarray):
        if faces.ndim != 2:
            raise MeshValidationError("faces", f"expected (m, k) polygons, got shape {faces.shape}")
        return faces
    faces = [np.asarray(f, dtype=np.int64).ravel() for f in faces]
    if faces and len({len(f) for f in faces}) == 1:
        return np.stack(faces)
    return tuple(faces)


def triangulate(faces, V=None) -> tuple[np.ndarray, np.ndarray]:
    """Split polygons into triangles without touching the vertices.

    Parameters
    ----------
    faces : (m, k) int array or sequence of int arrays
        0-based polygons (CCW); mixed sizes allowed.
    V : (n, 3) float64, mm, optional
        If given, quads are split along their shorter diagonal; otherwise along ``a-c``.

    Returns
    -------
    F : (t, 3) int64
        Triangles, CCW when the polygons are; the vertex array is unchanged.
    source_face : (t,) int64
        Index of the polygon each triangle came from (non-decreasing).
    """
    polys = _as_polygons(faces)
    Va = None if V is None else np.asarray(V, dtype=np.float64)
    src, corners = _corner_pattern(polys, Va)
    return _apply(polys, src, corners), src


def triangulate_with_uv(faces, faces_uv=None, V=None):
    """Triangulate ``faces`` and ``faces_uv`` with the same split.

    Returns
    -------
    F : (t, 3) int64
    F_uv : (t, 3) int64 or None
    source_face : (t,) int64
    """
    polys = _as_polygons(faces)
    Va = None if V is None else np.asarray(V, dtype=np.float64)
    src, corners = _corner_pattern(polys, Va)
    F = _apply(polys, src, corners)
    F_uv = None if faces_uv is None else _apply(_as_polygons(faces_uv), src, corners)
    return F, F_uv, src
