"""Carry semantics down the decimation pyramid (paper II-C, Fig. 6).

A decimated level keeps a subset of the full-resolution vertices (or moves them); the pyramid
records, per full vertex, the level vertex it collapsed into (``full_to_level``) and, per level
vertex, the full vertex it is (``level_to_full``). Landmarks and contour vertices move to the
surviving vertex their full vertex collapsed into, contours are re-snapped to simple paths along
the level's edges, and regions take the value of the full vertex each level vertex is.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .schema import CONTOUR_NAMES, Semantics

__all__ = ["carry_semantics"]


def carry_semantics(sem, full_to_level, level_to_full, level_F, *, level_V=None, waypoint_stride: int = 4):
    """Semantics of a decimated level.

    Parameters
    ----------
    sem : Semantics or dict
        On the full-resolution mesh; a version-1 document (parsed JSON) is validated and the
        result returned as a document too.
    full_to_level : (n_full,) int64, or a map with a ``nearest`` attribute
        Level vertex each full vertex maps to (itself when it survives, else the vertex it
        collapsed into); a :class:`femtools.pyramid.maps.LevelMap` gives its ``nearest``.
    level_to_full : (n_level,) int64 or None
        Full vertex each level vertex is. Regions and segments are read there; when ``None``
        (the level moved its vertices) a level vertex is in a region if any full vertex mapping
        to it is, and takes the segment of the first.
    level_F : (m, 3) int64
        Level triangles.
    level_V : (n_level, 3) float64, mm, optional
        Level vertices (e.g. the level's mean shape). With them contours are re-snapped through
        every ``waypoint_stride``-th mapped vertex by length-weighted shortest paths, which
        straightens the staircase a collapsed full-resolution path leaves; without them every
        mapped vertex is kept and gaps are bridged by fewest edges.
    waypoint_stride : int
        See ``level_V``.

    Returns
    -------
    Semantics (dict when ``sem`` is a dict)
        On the level: landmark vertices may coincide when their full vertices collapsed into
        one; the upper face and contours hold no duplicates.

    Raises
    ------
    InputError
        Maps of the wrong length or range, a full-resolution vertex kept by ``level_to_full``
        that ``full_to_level`` sends elsewhere, or a contour collapsing to one vertex.
    """
    from .paths import connect_path, edge_graph
    from .schema import from_document, to_document

    if isinstance(sem, dict):
        return to_document(carry_semantics(from_document(sem, "semantics document"), full_to_level, level_to_full,
                                           level_F, level_V=level_V, waypoint_stride=waypoint_stride))
    if hasattr(full_to_level, "nearest"):
        full_to_level = full_to_level.nearest
    f2l = np.asarray(full_to_level)
    level_F = np.asarray(level_F, dtype=np.int64)
    if f2l.shape != (sem.n_vertices,) or not np.issubdtype(f2l.dtype, np.integer):
        raise InputError("full_to_level", f"expected ({sem.n_vertices},) integers, got shape {f2l.shape}")
    f2l = f2l.astype(np.int64)
    n_level = int(f2l.max()) + 1 if level_to_full is None else len(level_to_full)
    if level_V is not None:
        n_level = len(level_V)
    if f2l.min() < 0 or f2l.max() >= n_level:
        raise InputError("full_to_level", f"indices must be in 0..{n_level - 1}")
    if level_F.size and level_F.max() >= n_level:
        raise InputError("level_F", f"faces index {level_F.max() + 1} vertices, the level has {n_level}")
    l2f = None
    if level_to_full is not None:
        l2f = np.asarray(level_to_full)
        if l2f.ndim != 1 or not np.issubdtype(l2f.dtype, np.integer):
            raise InputError("level_to_full", f"expected (n_level,) integers, got shape {l2f.shape}")
        l2f = l2f.astype(np.int64)
        if l2f.min() < 0 or l2f.max() >= sem.n_vertices:
            raise InputError("level_to_full", f"indices must be in 0..{sem.n_vertices - 1}")
        if np.any(f2l[l2f] != np.arange(len(l2f))):
            j = int(np.flatnonzero(f2l[l2f] != np.arange(len(l2f)))[0])
            raise InputError("full_to_level", f"level vertex {j} is full vertex {l2f[j]}, which full_to_level "
                                              f"maps to {f2l[l2f[j]]}: the maps disagree")

    graph = edge_graph(level_F, n_level, level_V)
    contours = []
    stride = max(1, int(waypoint_stride)) if level_V is not None else 1
    for name, c in zip(CONTOUR_NAMES, sem.contours):
        seq = f2l[c]
        seq = seq[np.r_[True, seq[1:] != seq[:-1]]]
        if stride > 1:
            seq = np.r_[seq[:-1:stride], seq[-1]]
        path = connect_path(graph, seq)
        if len(path) < 2:
            raise InputError(name, "collapses to a single vertex at this level")
        contours.append(path)

    if l2f is not None:
        upper = np.flatnonzero(sem.upper_face_mask()[l2f])
        labels = None if sem.segment_labels is None else sem.segment_labels[l2f]
        weights = None if sem.segment_weights is None else sem.segment_weights[l2f]
    else:
        upper = np.unique(f2l[sem.upper_face])
        first = np.full(n_level, -1, dtype=np.int64)
        # reversed assignment leaves, for every level vertex, the lowest full index mapping to it
        first[f2l[::-1]] = np.arange(sem.n_vertices)[::-1]
        if np.any(first < 0):
            raise InputError("full_to_level", "some level vertices receive no full-resolution vertex")
        labels = None if sem.segment_labels is None else sem.segment_labels[first]
        weights = None if sem.segment_weights is None else sem.segment_weights[first]
    return Semantics(n_vertices=n_level, upper_face=upper, landmarks=f2l[sem.landmarks], contours=tuple(contours),
                     segment_names=sem.segment_names, segment_labels=labels, segment_weights=weights,
                     source=sem.source, mesh=f"{sem.mesh} (decimated to {n_level} vertices)",
                     provenance={**sem.provenance, "decimated_from": sem.n_vertices})
