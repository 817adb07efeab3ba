"""Transfer semantics from a reference mesh that has them to the model, after registration.

The model mesh must already sit on the reference (registration step 3, or the closest points of
a :class:`~femtools.transfer.correspondence.CorrespondenceMap`). Then:

* landmarks: the model vertex nearest to each reference landmark position (distinct vertices
  by an optimal assignment among the few nearest candidates);
* regions and segments: each model vertex takes the value of its nearest reference vertex;
* contours: each reference polyline vertex goes to its nearest model vertex and the result is
  re-snapped to a simple path along model edges (Dijkstra between consecutive mapped vertices).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .schema import Semantics

__all__ = ["distinct_nearest", "transfer_semantics", "transfer_through_map"]


def distinct_nearest(P, V, candidates: np.ndarray | None = None, *, k: int = 8) -> np.ndarray:
    """Nearest vertex of ``V`` to each point of ``P``, distinct where possible, ``(p,) int64``.

    The plain nearest vertex is kept when all are distinct; otherwise one optimal assignment
    (minimum total squared distance) over the ``k`` nearest candidates of every point decides.

    Parameters
    ----------
    P : (p, 3) float64, mm
    V : (n, 3) float64, mm
    candidates : (c,) int64, optional
        The vertices that may be chosen (e.g. the ones faces use); default all.
    """
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial import cKDTree

    P = np.asarray(P, dtype=np.float64)
    cand = np.arange(len(V)) if candidates is None else np.asarray(candidates, dtype=np.int64)
    tree = cKDTree(np.asarray(V, dtype=np.float64)[cand])
    _d, j = tree.query(P, k=1)
    first = cand[j]
    if len(np.unique(first)) == len(first):
        return first.astype(np.int64)
    kk = min(max(k, 2), len(cand))
    d, j = tree.query(P, k=kk)
    cols = np.unique(j)
    cost = np.full((len(P), len(cols)), 1e18)
    pos = np.searchsorted(cols, j)
    np.put_along_axis(cost, pos, d**2, axis=1)
    rows, sel = linear_sum_assignment(cost)
    out = np.empty(len(P), dtype=np.int64)
    out[rows] = cand[cols[sel]]
    return out


def transfer_semantics(reference: Semantics, V_ref, V_model, F_model, *, nearest_ref=None,
                       weights=None, mesh: str = "", provenance: dict | None = None) -> Semantics:
    """Semantics of the model from a reference mesh's semantics.

    Parameters
    ----------
    reference : Semantics
        On the reference mesh (``reference.n_vertices == len(V_ref)``).
    V_ref : (N, 3) float64, mm
        Reference mesh vertices.
    V_model : (n, 3) float64, mm
        The model mesh registered onto the reference (same frame and scale).
    F_model : (m, 3) int64
        Model triangles (contours follow their edges).
    nearest_ref : (n,) int64, optional
        Nearest reference vertex of each model vertex (e.g. ``CorrespondenceMap.vertex``);
        computed with a KD-tree when omitted.
    weights : (n, N) sparse matrix, optional
        Interpolates per-vertex reference values onto the model (``CorrespondenceMap.matrix()``);
        used for the soft segment weights, which otherwise come from the nearest vertex.
    mesh : str
    provenance : dict, optional
        Extra provenance recorded with ``source="transferred"``.

    Raises
    ------
    InputError
        If the arrays do not match the reference's vertex count, or a contour collapses to a
        single model vertex (the model is much coarser than the reference there).
    """
    from scipy.spatial import cKDTree

    from .paths import connect_path, edge_graph
    from .schema import CONTOUR_NAMES

    V_ref = np.asarray(V_ref, dtype=np.float64)
    V_model = np.asarray(V_model, dtype=np.float64)
    F_model = np.asarray(F_model, dtype=np.int64)
    if V_ref.shape != (reference.n_vertices, 3):
        raise InputError("V_ref", f"expected ({reference.n_vertices}, 3) reference vertices, got {V_ref.shape}")
    if V_model.ndim != 2 or V_model.shape[1] != 3 or not np.isfinite(V_model).all():
        raise InputError("V_model", f"expected finite (n, 3) model vertices, got {V_model.shape}")
    n = len(V_model)
    if nearest_ref is None:
        _d, nearest_ref = cKDTree(V_ref).query(V_model, k=1)
    nearest_ref = np.asarray(nearest_ref, dtype=np.int64)
    if nearest_ref.shape != (n,) or nearest_ref.min() < 0 or nearest_ref.max() >= reference.n_vertices:
        raise InputError("nearest_ref", f"expected ({n},) indices into {reference.n_vertices} reference vertices")
    used = np.unique(F_model.ravel())
    landmarks = distinct_nearest(V_ref[reference.landmarks], V_model, used)
    upper = np.flatnonzero(reference.upper_face_mask()[nearest_ref])
    upper = upper[np.isin(upper, used)]

    graph = edge_graph(F_model, n, V_model)
    tree = cKDTree(V_model[used])
    contours = []
    for name, c in zip(CONTOUR_NAMES, reference.contours):
        _d, j = tree.query(V_ref[c], k=1)
        path = connect_path(graph, used[j])
        if len(path) < 2:
            raise InputError(name, "collapses to a single model vertex: the model is too coarse along this contour")
        contours.append(path)

    kw = {}
    if reference.has_segments:
        kw["segment_names"] = reference.segment_names
        if reference.segment_labels is not None:
            kw["segment_labels"] = reference.segment_labels[nearest_ref]
        if reference.segment_weights is not None:
            w = reference.segment_weights[nearest_ref] if weights is None else np.asarray(
                weights @ reference.segment_weights)
            kw["segment_weights"] = w / w.sum(axis=1, keepdims=True)
    return Semantics(n_vertices=n, upper_face=upper, landmarks=landmarks, contours=tuple(contours),
                     source="transferred", mesh=mesh,
                     provenance={"from_mesh": reference.mesh, "from_source": reference.source,
                                 "reference_vertices": reference.n_vertices, **(provenance or {})}, **kw)


def transfer_through_map(reference: Semantics, V_ref, cmap, F_model, *, mesh: str = "",
                         provenance: dict | None = None) -> Semantics:
    """:func:`transfer_semantics` through a model -> reference correspondence map.

    Each model vertex is placed at its closest point on the reference (``cmap`` barycentric
    coordinates on the reference triangles), ``cmap.vertex`` gives the nearest reference vertex.

    Parameters
    ----------
    reference : Semantics
    V_ref : (N, 3) float64, mm
    cmap : femtools.transfer.correspondence.CorrespondenceMap
        ``cmap.n_donor == N``.
    F_model : (m, 3) int64
    """
    V_ref = np.asarray(V_ref, dtype=np.float64)
    if cmap.n_donor != len(V_ref) or cmap.n_donor != reference.n_vertices:
        raise InputError("correspondence", f"map refers to {cmap.n_donor} reference vertices, the reference "
                                           f"mesh has {len(V_ref)} and its semantics {reference.n_vertices}")
    P = np.einsum("nk,nkd->nd", cmap.bary, V_ref[cmap.corners])
    return transfer_semantics(reference, V_ref, P, F_model, nearest_ref=cmap.vertex,
                              weights=cmap.with_mode("barycentric").matrix(), mesh=mesh,
                              provenance={"via": "correspondence map", **(provenance or {})})
