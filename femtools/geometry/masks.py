"""Vertex masks of a mesh: which vertices may form correspondence pairs (off the boundary)."""

from __future__ import annotations

import numpy as np

__all__ = ["eligible_vertices"]


def eligible_vertices(F: np.ndarray, n: int, *, boundary_rings: int = 1, stride: int = 1) -> np.ndarray:
    """Model vertices allowed to form dense pairs: referenced, off the boundary, subsampled.

    Parameters
    ----------
    F : (m, 3) int64
    n : int
        Vertex count.
    boundary_rings : int
        Rings of neighbours of boundary vertices excluded as well.
    stride : int
        Keep every ``stride``-th remaining vertex.

    Returns
    -------
    (k,) int64, increasing
    """
    import igl

    F = np.ascontiguousarray(F, dtype=np.int64)
    used = np.zeros(n, dtype=bool)
    used[F.ravel()] = True
    bad = np.zeros(n, dtype=bool)
    E = igl.boundary_facets(F)  # boundary edges, also at non-manifold spots
    E = np.asarray(E[0] if isinstance(E, tuple) else E, dtype=np.int64)
    if E.size:
        bad[E.ravel()] = True
        if boundary_rings > 0:
            import scipy.sparse as sp

            A = sp.csr_matrix(igl.adjacency_matrix(F))
            A.resize((n, n))  # igl sizes it by the largest index used
            for _ in range(boundary_rings):
                bad |= (A @ bad.astype(np.float64)) > 0
    return np.flatnonzero(used & ~bad)[::stride].astype(np.int64)
