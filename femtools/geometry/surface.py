"""Closest points, nearest vertices, normals and pair rejection against a donor surface.

The dense steps of the registration (paper II-B, steps 2 and 3) and the transfer of albedo and
segments pair every model vertex with the donor. :class:`SurfaceQuery` builds the acceleration
structures once (an Open3D ``RaycastingScene`` BVH for closest points on the triangles, an
Open3D KD-tree over the vertices) and answers many cheap queries: the solver-object pattern.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arrays import readonly_copy
from ..errors import InputError

__all__ = ["ClosestPoints", "SurfaceQuery", "vertex_normals", "reject_pairs"]


def _frozen(a, dtype):
    # a copy: marking the caller's own array read-only would be a side effect
    return readonly_copy(a, dtype)


@dataclass(frozen=True, eq=False)
class ClosestPoints:
    """Closest points on a triangle mesh for a set of query points.

    Attributes
    ----------
    points : (k, 3) float64, mm
        Closest surface point of each query, ``bary @ V[F[face]]``.
    face : (k,) int64
        Triangle holding it.
    bary : (k, 3) float64
        Barycentric weights of the point w.r.t. the corners ``F[face]`` (non-negative, sum 1).
    distance : (k,) float64, mm
        Euclidean distance query -> closest point.
    normal : (k, 3) float64
        Unit surface normal at the point: the area-weighted vertex normals interpolated with
        ``bary`` (smooth across edges, so normal-angle tests do not jump at face borders).
    """

    points: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    distance: np.ndarray
    normal: np.ndarray


def _check_mesh(V, F, name: str):
    from ..mesh import validate_mesh

    return validate_mesh(V, F, name=name, allow_degenerate=True, allow_duplicate=True)


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (outward for CCW faces).

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64

    Returns
    -------
    (n, 3) float64
        Unit normals; zero for vertices no (non-degenerate) face touches.
    """
    import igl

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if F.shape[0] == 0:
        return np.zeros_like(V)
    N = igl.per_vertex_normals(V, F, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_AREA)
    N = np.nan_to_num(np.asarray(N, dtype=np.float64), nan=0.0)
    length = np.linalg.norm(N, axis=1, keepdims=True)
    return np.divide(N, length, out=np.zeros_like(N), where=length > 0)


class SurfaceQuery:
    """Closest-point and nearest-vertex queries against one triangle mesh (built once).

    Parameters
    ----------
    V : (n, 3) float, mm
        Surface vertices (the donor).
    F : (m, 3) int
        Triangles, CCW seen from outside.
    name : str
        Name of the surface for error messages (the donor file).

    Notes
    -----
    Open3D's BVH works in float32. The mesh is shifted to its centroid before it is handed over
    so float32 rounding stays ~1e-5 mm for head-sized data wherever it sits in space, and the
    returned points are recomputed in float64 from the face and barycentric weights, so they lie
    exactly on the triangle.
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, *, name: str = "donor"):
        import open3d as o3d

        V, F = _check_mesh(V, F, name)
        if F.shape[0] == 0:
            raise InputError(name, "surface has no faces")
        self.name = name
        self.V = _frozen(V, np.float64)
        self.F = _frozen(F, np.int64)
        self._origin = self.V.mean(axis=0)
        self.vertex_normals = _frozen(vertex_normals(self.V, self.F), np.float64)
        fn = np.cross(self.V[self.F[:, 1]] - self.V[self.F[:, 0]], self.V[self.F[:, 2]] - self.V[self.F[:, 0]])
        length = np.linalg.norm(fn, axis=1, keepdims=True)
        self.face_normals = _frozen(np.divide(fn, length, out=np.zeros_like(fn), where=length > 0), np.float64)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(self.V - self._origin, dtype=np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(self.F, dtype=np.uint32)),
        )
        # Vectorised Open3D KD-tree (core.nns, float64, exact); the legacy KDTreeFlann answers
        # one query per Python call.
        self._nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(self.V - self._origin))
        self._nns.knn_index()

    @property
    def n_vertices(self) -> int:
        return int(self.V.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.F.shape[0])

    def _queries(self, P, name: str) -> np.ndarray:
        from .points import validate_points

        return validate_points(P, name=name)

    def closest_points(self, P: np.ndarray) -> ClosestPoints:
        """Closest point on the surface of each query point.

        Parameters
        ----------
        P : (k, 3) float, mm

        Returns
        -------
        ClosestPoints
        """
        import open3d as o3d

        P = self._queries(P, "query points")
        if P.shape[0] == 0:
            z3 = np.zeros((0, 3))
            return ClosestPoints(z3, np.zeros(0, np.int64), z3.copy(), np.zeros(0), z3.copy())
        out = self._scene.compute_closest_points(
            o3d.core.Tensor(np.ascontiguousarray(P - self._origin, dtype=np.float32)))
        face = out["primitive_ids"].numpy().astype(np.int64)
        uv = out["primitive_uvs"].numpy().astype(np.float64)
        # Open3D's primitive_uvs (u, v) weight corners 1 and 2: p = (1-u-v) a + u b + v c
        # (tested in tests/test_registration_correspondence.py).
        bary = np.column_stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]])
        bary = np.clip(bary, 0.0, None)
        bary /= bary.sum(axis=1, keepdims=True)
        corners = self.F[face]
        points = np.einsum("kj,kjd->kd", bary, self.V[corners])
        normal = np.einsum("kj,kjd->kd", bary, self.vertex_normals[corners])
        length = np.linalg.norm(normal, axis=1, keepdims=True)
        # Fall back to the face normal where interpolated vertex normals cancel (a fold).
        normal = np.where(length > 1e-12, normal / np.maximum(length, 1e-300), self.face_normals[face])
        distance = np.linalg.norm(P - points, axis=1)
        return ClosestPoints(_frozen(points, np.float64), _frozen(face, np.int64), _frozen(bary, np.float64),
                             _frozen(distance, np.float64), _frozen(normal, np.float64))

    def nearest_vertices(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest surface vertex of each query point (the paper's correspondence).

        Parameters
        ----------
        P : (k, 3) float, mm

        Returns
        -------
        index : (k,) int64
        distance : (k,) float64, mm
        """
        import open3d as o3d

        P = self._queries(P, "query points")
        if P.shape[0] == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        idx, d2 = self._nns.knn_search(o3d.core.Tensor(np.ascontiguousarray(P - self._origin)), 1)
        idx = idx.numpy()[:, 0].astype(np.int64)
        # Recomputed in float64 from the original coordinates rather than trusting d2.
        return idx, np.linalg.norm(P - self.V[idx], axis=1)


def reject_pairs(distance: np.ndarray, n_src: np.ndarray, n_dst: np.ndarray, *,
                 max_distance_mm: float | None = 3.0,
                 max_normal_angle_deg: float | None = 45.0) -> np.ndarray:
    """Which correspondence pairs to keep (paper II-B: pairs farther than 3 mm are rejected).

    Parameters
    ----------
    distance : (k,) float, mm
        Pair distances.
    n_src, n_dst : (k, 3) float
        Normals at the two ends (need not be unit length).
    max_distance_mm : float or None
        Keep pairs with ``distance <= max_distance_mm`` (None: no distance test).
    max_normal_angle_deg : float or None
        Keep pairs whose normals differ by at most this angle (None: no normal test). A pair
        with a zero-length normal fails the test, since its orientation is unknown.

    Returns
    -------
    (k,) bool
        True for pairs to keep. Non-finite distances are never kept.
    """
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    keep = np.isfinite(d)
    if max_distance_mm is not None:
        if not max_distance_mm >= 0:
            raise InputError("max_distance_mm", f"must be >= 0, got {max_distance_mm}")
        keep &= d <= max_distance_mm
    if max_normal_angle_deg is not None:
        a = np.asarray(n_src, dtype=np.float64)
        b = np.asarray(n_dst, dtype=np.float64)
        if a.shape != (d.size, 3) or b.shape != (d.size, 3):
            raise InputError("normals", f"expected ({d.size}, 3) normals, got {a.shape} and {b.shape}")
        la, lb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
        ok = (la > 0) & (lb > 0)
        cos = np.einsum("ij,ij->i", a, b) / np.where(ok, la * lb, 1.0)
        keep &= ok & (cos >= np.cos(np.deg2rad(max_normal_angle_deg)) - 1e-12)
    return keep
