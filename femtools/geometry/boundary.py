"""Which closest points lie on a mesh's boundary (its rim or the rim of a hole).

A model vertex beyond the donor's crop, or over one of its holes, has its closest donor point
on the donor's boundary: pulling it there drags the mesh into the boundary (it slides). The
dense registration steps reject such pairs (Turk and Levoy's rule for zippered range scans).
"""

from __future__ import annotations

import numpy as np

__all__ = ["BoundaryTest"]


class BoundaryTest:
    """Boundary edges and vertices of one triangle mesh, for many on-boundary queries.

    Parameters
    ----------
    F : (m, 3) int64
        Triangles.
    n_vertices : int

    Attributes
    ----------
    edge_on_boundary : (m, 3) bool
        Whether the edge of face ``f`` opposite corner ``k`` is a boundary edge (one face only).
    vertex_on_boundary : (n,) bool
    """

    def __init__(self, F: np.ndarray, n_vertices: int):
        F = np.ascontiguousarray(F, dtype=np.int64)
        n = int(n_vertices)
        # An edge is on the boundary when one face only has it: count the undirected edges of
        # all faces (edge k of a face is the one opposite its corner k).
        a, b = F[:, [1, 2, 0]], F[:, [2, 0, 1]]
        keys = (np.minimum(a, b) * n + np.maximum(a, b)).ravel()
        _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
        self.edge_on_boundary = (counts[inverse] == 1).reshape(F.shape)
        self.vertex_on_boundary = np.zeros(n, dtype=bool)
        self.vertex_on_boundary[a[self.edge_on_boundary]] = True
        self.vertex_on_boundary[b[self.edge_on_boundary]] = True
        self.F = F
        self.has_boundary = bool(self.edge_on_boundary.any())

    def on_boundary(self, face: np.ndarray, bary: np.ndarray, *, eps: float = 1e-5) -> np.ndarray:
        """Which surface points ``(face, bary)`` lie on a boundary edge or vertex, ``(k,) bool``.

        A point is on the edge opposite corner ``j`` when its weight ``bary[:, j]`` is (up to
        ``eps``, Open3D computes in float32) zero, and at corner ``j`` when that weight is one.
        """
        face = np.asarray(face, dtype=np.int64)
        bary = np.asarray(bary, dtype=np.float64)
        if not self.has_boundary or face.size == 0:
            return np.zeros(face.shape[0], dtype=bool)
        on_edge = (self.edge_on_boundary[face] & (bary <= eps)).any(axis=1)
        at_vertex = (self.vertex_on_boundary[self.F[face]] & (bary >= 1.0 - eps)).any(axis=1)
        return on_edge | at_vertex
