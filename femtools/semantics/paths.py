"""Vertex paths along mesh edges: the edge graph, shortest paths, and checks against a mesh.

Contours are vertex polylines that must follow mesh edges, so every stage that moves them to
another mesh (transfer, decimation) re-snaps them with Dijkstra shortest paths on the edge
graph (:func:`scipy.sparse.csgraph.dijkstra`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..errors import InputError

__all__ = ["edge_graph", "shortest_path", "connect_path", "remove_loops", "is_edge_path", "check_on_mesh"]


def _edges(F: np.ndarray) -> np.ndarray:
    F = np.asarray(F, dtype=np.int64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.sort(e, axis=1)
    return np.unique(e, axis=0)


def edge_graph(F, n: int, V=None):
    """Symmetric sparse edge graph of a triangle mesh.

    Parameters
    ----------
    F : (m, 3) int64
    n : int
        Vertex count.
    V : (n, 3) float64, mm, optional
        Edge weights are the edge lengths when given, else 1 (hop count).

    Returns
    -------
    scipy.sparse.csr_matrix, (n, n)
    """
    from scipy.sparse import coo_matrix

    e = _edges(F)
    if V is None:
        w = np.ones(len(e))
    else:
        V = np.asarray(V, dtype=np.float64)
        # a zero-length edge would read as "no edge" in the sparse graph
        w = np.maximum(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1), 1e-9)
    i = np.concatenate([e[:, 0], e[:, 1]])
    j = np.concatenate([e[:, 1], e[:, 0]])
    return coo_matrix((np.concatenate([w, w]), (i, j)), shape=(n, n)).tocsr()


def shortest_path(graph, a: int, b: int) -> np.ndarray:
    """Vertices ``(k,) int64`` of the shortest edge path from ``a`` to ``b`` (both included).

    Raises
    ------
    ValueError
        If ``b`` cannot be reached from ``a``.
    """
    from scipy.sparse.csgraph import dijkstra

    a, b = int(a), int(b)
    if a == b:
        return np.array([a], dtype=np.int64)
    _dist, pred = dijkstra(graph, directed=False, indices=a, return_predecessors=True)
    if pred[b] < 0:
        raise ValueError(f"vertex {b} is not connected to vertex {a} along mesh edges")
    out = [b]
    while out[-1] != a:
        out.append(int(pred[out[-1]]))
    return np.array(out[::-1], dtype=np.int64)


def remove_loops(path: Sequence[int]) -> np.ndarray:
    """``path`` with every excursion that returns to an earlier vertex cut out, ``(k,) int64``."""
    out: list[int] = []
    where: dict[int, int] = {}
    for v in (int(x) for x in path):
        if v in where:
            cut = where[v]
            for u in out[cut + 1:]:
                del where[u]
            del out[cut + 1:]
        else:
            where[v] = len(out)
            out.append(v)
    return np.array(out, dtype=np.int64)


def connect_path(graph, seq: Sequence[int]) -> np.ndarray:
    """A simple edge path through the vertices ``seq`` in order, ``(k,) int64``.

    Consecutive vertices that are not adjacent are joined by shortest paths; repeated vertices
    and loops are removed, so the result is a simple path from ``seq[0]`` to ``seq[-1]``.
    """
    seq = [int(v) for v in seq]
    seq = [v for i, v in enumerate(seq) if i == 0 or v != seq[i - 1]]
    out = [seq[0]]
    indptr, indices = graph.indptr, graph.indices
    for a, b in zip(seq[:-1], seq[1:]):
        if b in indices[indptr[a]:indptr[a + 1]]:
            out.append(b)
        else:
            out.extend(shortest_path(graph, a, b)[1:].tolist())
    return remove_loops(out)


def is_edge_path(graph, path: Sequence[int]) -> bool:
    """Whether consecutive vertices of ``path`` share a mesh edge."""
    p = np.asarray(path, dtype=np.int64)
    if len(p) < 2:
        return True
    return bool(np.all(np.asarray(graph[p[:-1], p[1:]]).ravel() > 0))


def check_on_mesh(sem, F, *, name: str = "semantics") -> None:
    """Check semantics against the mesh they index: every index a vertex of a face, contours
    connected along mesh edges.

    Parameters
    ----------
    sem : Semantics
    F : (m, 3) int64
        The mesh's triangles (``sem.n_vertices`` vertices).
    name : str
        The file or array named in the error.

    Raises
    ------
    InputError
        Naming ``name``: a landmark, upper-face or contour vertex no face uses (it would lie
        outside the mesh surface), or a contour step that is not a mesh edge.
    """
    from .schema import CONTOUR_NAMES, INNER49_NAMES

    F = np.asarray(F, dtype=np.int64)
    if F.size and F.max() >= sem.n_vertices:
        raise InputError(name, f"mesh faces index {F.max() + 1} vertices, the semantics {sem.n_vertices}")
    used = np.zeros(sem.n_vertices, dtype=bool)
    used[F.ravel()] = True
    for lname, v in zip(INNER49_NAMES, sem.landmarks):
        if not used[v]:
            raise InputError(name, f"landmark {lname!r}: vertex {v} is not on the mesh surface (no face uses it)")
    if not used[sem.upper_face].all():
        raise InputError(name, f"upper_face: vertex {int(sem.upper_face[~used[sem.upper_face]][0])} is in no face")
    graph = edge_graph(F, sem.n_vertices)
    for cname, c in zip(CONTOUR_NAMES, sem.contours):
        if not used[c].all():
            raise InputError(name, f"contour {cname!r}: vertex {int(c[~used[c]][0])} is in no face")
        if not is_edge_path(graph, c):
            p = np.asarray(c)
            bad = int(np.flatnonzero(np.asarray(graph[p[:-1], p[1:]]).ravel() == 0)[0])
            raise InputError(name, f"contour {cname!r}: vertices {int(p[bad])} and {int(p[bad + 1])} "
                                   "are consecutive but share no mesh edge")
