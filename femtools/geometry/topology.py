"""Mesh statistics for QA: counts, boundary loops, manifoldness, degeneracies, edge lengths.

:func:`mesh_stats` accepts any index-valid triangle mesh, including broken ones (degenerate,
duplicate or non-manifold faces), since reporting those is its job; it never modifies its input.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

#: A face whose area is at most this is counted as degenerate (mm^2). Coordinates in mm of a
#: ~200 mm head give round-off areas around 1e-12 mm^2, far below any real triangle.
ZERO_AREA_MM2 = 1e-10
#: How many offending indices each problem keeps in :attr:`MeshStats.examples`.
MAX_EXAMPLES = 20


@dataclass(frozen=True, kw_only=True)
class MeshStats:
    """Statistics of one triangle mesh (lengths in mm, areas in mm^2).

    Topological counts (edges, boundary, manifoldness, components, Euler characteristic,
    orientation) are computed on the *clean* faces: faces repeating a vertex index are left
    out and duplicate faces (same vertex set) are counted once.

    Attributes
    ----------
    n_vertices, n_faces : int
        As given.
    n_edges : int
        Unique undirected edges of the clean faces.
    n_unreferenced_vertices : int
        Vertices used by no face.
    n_boundary_edges : int
        Edges with exactly one incident (clean) face.
    n_boundary_loops : int
        Closed boundary curves (holes and outer rims); 0 for a closed surface.
    boundary_loop_lengths : tuple of int
        Number of edges of each loop, longest perimeter first.
    boundary_loop_perimeters_mm : tuple of float
        Length of each loop in mm, same order.
    boundary_loops : tuple of tuple of int
        Ordered vertex indices of each loop, same order (not in :meth:`to_dict` by default).
    boundary_manifold : bool
        Every boundary vertex has exactly two boundary edges; otherwise the loops were
        separated as connected pieces of the boundary graph (see :func:`boundary_loops`).
    n_nonmanifold_edges : int
        Edges with more than two incident faces.
    n_nonmanifold_vertices : int
        Referenced vertices whose incident faces form more than one fan (libigl's test).
    n_degenerate_faces : int
        Faces repeating a vertex index or with area <= ``zero_area_mm2`` (default
        :data:`ZERO_AREA_MM2`).
    n_duplicate_faces : int
        Faces whose vertex set equals an earlier face's (either winding).
    n_inconsistent_edges : int
        Edges traversed twice in the same direction, i.e. neighbouring faces with opposite
        winding (an orientable surface can be fixed by flipping faces).
    n_components : int
        Vertex-connected components of the faces.
    euler_characteristic : int
        ``V - E + F`` over referenced vertices and clean faces (2 for a closed sphere-like
        surface, 1 for a disc, 1 - h for a disc with h holes).
    edge_length_min_mm, edge_length_mean_mm, edge_length_median_mm, edge_length_max_mm : float
        Over unique edges; NaN without faces.
    bbox_min_mm, bbox_max_mm, extent_mm : tuple of 3 float
        Axis-aligned bounding box of the referenced vertices (all vertices without faces).
    surface_area_mm2 : float
        Sum of face areas.
    examples : dict
        Up to :data:`MAX_EXAMPLES` offending indices per problem, for reports.
    """

    n_vertices: int
    n_faces: int
    n_edges: int
    n_unreferenced_vertices: int
    n_boundary_edges: int
    n_boundary_loops: int
    boundary_loop_lengths: tuple[int, ...]
    boundary_loop_perimeters_mm: tuple[float, ...]
    boundary_loops: tuple[tuple[int, ...], ...] = field(repr=False)
    boundary_manifold: bool
    n_nonmanifold_edges: int
    n_nonmanifold_vertices: int
    n_degenerate_faces: int
    n_duplicate_faces: int
    n_inconsistent_edges: int
    n_components: int
    euler_characteristic: int
    edge_length_min_mm: float
    edge_length_mean_mm: float
    edge_length_median_mm: float
    edge_length_max_mm: float
    bbox_min_mm: tuple[float, float, float]
    bbox_max_mm: tuple[float, float, float]
    extent_mm: tuple[float, float, float]
    surface_area_mm2: float
    examples: dict = field(default_factory=dict, repr=False)

    @property
    def is_closed(self) -> bool:
        """No boundary edges (and at least one face)."""
        return self.n_faces > 0 and self.n_boundary_edges == 0

    @property
    def is_clean(self) -> bool:
        """No degenerate, duplicate, non-manifold or inconsistently oriented elements."""
        return not (
            self.n_degenerate_faces or self.n_duplicate_faces or self.n_nonmanifold_edges
            or self.n_nonmanifold_vertices or self.n_inconsistent_edges
        )

    def to_dict(self, *, loops: bool = False) -> dict:
        """A JSON-ready dict (tuples as lists, NaN as None); ``loops`` adds the loop vertices."""
        out = {}
        for f in dataclasses.fields(self):
            if f.name == "boundary_loops" and not loops:
                continue
            out[f.name] = _plain(getattr(self, f.name))
        out["is_closed"] = self.is_closed
        out["is_clean"] = self.is_clean
        return out

    def summary_rows(self) -> list[dict]:
        """``[{"quantity": ..., "value": ...}]`` rows for a report table."""
        loops = ", ".join(str(n) for n in self.boundary_loop_lengths[:8])
        if len(self.boundary_loop_lengths) > 8:
            loops += ", ..."
        rows = [
            ("vertices", self.n_vertices),
            ("faces", self.n_faces),
            ("edges", self.n_edges),
            ("unreferenced vertices", self.n_unreferenced_vertices),
            ("connected components", self.n_components),
            ("Euler characteristic", self.euler_characteristic),
            ("boundary loops", self.n_boundary_loops),
            ("boundary loop lengths (edges)", loops or "\u2014"),
            ("boundary edges", self.n_boundary_edges),
            ("non-manifold edges", self.n_nonmanifold_edges),
            ("non-manifold vertices", self.n_nonmanifold_vertices),
            ("degenerate faces", self.n_degenerate_faces),
            ("duplicate faces", self.n_duplicate_faces),
            ("inconsistently oriented edges", self.n_inconsistent_edges),
            ("edge length min (mm)", self.edge_length_min_mm),
            ("edge length mean (mm)", self.edge_length_mean_mm),
            ("edge length median (mm)", self.edge_length_median_mm),
            ("edge length max (mm)", self.edge_length_max_mm),
            ("extent x, y, z (mm)", list(self.extent_mm)),
            ("surface area (mm\u00b2)", self.surface_area_mm2),
        ]
        return [{"quantity": k, "value": v} for k, v in rows]


def _plain(v):
    if isinstance(v, float) and math.isnan(v):
        return None
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def _unique_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique rows and, per input row, the index of its unique row (numpy-2 safe shape)."""
    if len(a) == 0:
        return a.reshape(0, a.shape[1]), np.zeros(0, dtype=np.int64)
    uniq, inverse = np.unique(a, axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1)


def boundary_loops(F: np.ndarray, E_boundary: np.ndarray, manifold: bool) -> list[list[int]]:
    """Ordered boundary loops of clean faces ``F (m,3) int64``.

    Parameters
    ----------
    F : (m, 3) int64
        Clean faces (no repeated index, no duplicates).
    E_boundary : (b, 2) int64
        Undirected edges with exactly one incident face.
    manifold : bool
        The mesh is edge- and vertex-manifold and consistently oriented: libigl's
        ``boundary_loop_all`` is then exact and is used.

    Returns
    -------
    list of list of int
        One ordered vertex list per loop.
    """
    import igl

    if manifold:
        return [list(map(int, loop)) for loop in igl.boundary_loop_all(F) if len(loop)]
    # igl.boundary_loop_all assumes a manifold mesh and silently returns wrong loops
    # otherwise (a bow-tie gives [[0, 1, 2], [3, 4]]), so on broken meshes each connected
    # piece of the boundary-edge graph counts as one loop.
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(E_boundary) == 0:
        return []
    verts, local = np.unique(E_boundary, return_inverse=True)
    local = local.reshape(-1, 2)
    k = len(verts)
    A = coo_matrix((np.ones(len(local)), (local[:, 0], local[:, 1])), shape=(k, k))
    n_comp, labels = connected_components(A, directed=False)
    loops = []
    for c in range(n_comp):
        loops.append(_walk([tuple(e) for e in local[labels[local[:, 0]] == c]], verts))
    return loops


def _walk(edges: list[tuple[int, int]], verts: np.ndarray) -> list[int]:
    """Vertices of one boundary piece in walking order (greedy Euler-style walk)."""
    adj: dict[int, list[int]] = {}
    for a, b in edges:
        adj.setdefault(a, []).append(b)
        adj.setdefault(b, []).append(a)
    used: set[frozenset] = set()
    start = edges[0][0]
    order, cur = [start], start
    while True:
        nxt = next((w for w in adj[cur] if frozenset((cur, w)) not in used), None)
        if nxt is None:
            break
        used.add(frozenset((cur, nxt)))
        if nxt == start and len(used) == len(edges):
            break
        order.append(nxt)
        cur = nxt
    seen = set(order)
    order += sorted(v for v in adj if v not in seen)  # pieces a greedy walk could not reach
    return [int(verts[v]) for v in order]


def mesh_stats(V, F, *, name: str = "mesh", zero_area_mm2: float = ZERO_AREA_MM2) -> MeshStats:
    """Compute :class:`MeshStats` of a triangle mesh.

    Parameters
    ----------
    V : (n, 3) array_like, mm
        Vertices.
    F : (m, 3) array_like of int
        0-based triangles, counter-clockwise seen from outside.
    name : str
        Mesh or file name used in error messages.
    zero_area_mm2 : float, mm^2
        Faces with at most this area count as degenerate.

    Returns
    -------
    MeshStats

    Raises
    ------
    MeshValidationError
        If ``V``/``F`` have the wrong shape, non-finite coordinates or out-of-range indices.
        Degenerate, duplicate and non-manifold faces are reported, not rejected.
    """
    import igl

    from ..mesh.validate import validate_mesh

    V, F = validate_mesh(V, F, name=name, allow_degenerate=True, allow_duplicate=True)
    n, m = len(V), len(F)
    examples: dict[str, list] = {}

    def note(key: str, idx) -> None:
        idx = np.asarray(idx)
        if len(idx):
            examples[key] = idx[:MAX_EXAMPLES].tolist()

    # Faces: repeated index, zero area, duplicates.
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    dblA = igl.doublearea(V, F) if m else np.zeros(0)
    degenerate = repeated | (0.5 * dblA <= zero_area_mm2)
    note("degenerate_faces", np.flatnonzero(degenerate))
    duplicate = np.zeros(m, dtype=bool)
    if m:
        _, first, inv = np.unique(np.sort(F, axis=1), axis=0, return_index=True, return_inverse=True)
        duplicate = first[inv.reshape(-1)] != np.arange(m)
    note("duplicate_faces", np.flatnonzero(duplicate))
    Fc = np.ascontiguousarray(F[~repeated & ~duplicate])

    used = np.zeros(n, dtype=bool)
    used[F.ravel()] = True
    note("unreferenced_vertices", np.flatnonzero(~used))

    # Edges: each directed half-edge of the clean faces, grouped by undirected edge.
    half = np.concatenate([Fc[:, [0, 1]], Fc[:, [1, 2]], Fc[:, [2, 0]]]) if len(Fc) else np.zeros((0, 2), np.int64)
    E, e_of_half = _unique_rows(np.sort(half, axis=1))
    faces_per_edge = np.bincount(e_of_half, minlength=len(E))
    nonmanifold_e = faces_per_edge > 2
    note("nonmanifold_edges", E[nonmanifold_e])
    _, d_of_half = _unique_rows(half)
    same_dir = np.bincount(d_of_half, minlength=len(half)) > 1 if len(half) else np.zeros(0, bool)
    inconsistent_e = np.zeros(len(E), dtype=bool)
    inconsistent_e[e_of_half[same_dir[d_of_half]]] = True
    note("inconsistent_edges", E[inconsistent_e])
    E_boundary = E[faces_per_edge == 1]

    if len(Fc):
        vm = igl.is_vertex_manifold(Fc)
        ref_c = np.zeros(n, dtype=bool)
        ref_c[Fc.ravel()] = True
        # libigl also flags unreferenced vertices (zero fans); those are counted separately.
        nonmanifold_v = np.zeros(n, dtype=bool)
        nonmanifold_v[: len(vm)] = ~vm.astype(bool)
        nonmanifold_v &= ref_c
        comp = igl.vertex_components(Fc)
        n_components = len(np.unique(comp[np.unique(Fc)]))
    else:
        nonmanifold_v = np.zeros(n, dtype=bool)
        n_components = 0
    note("nonmanifold_vertices", np.flatnonzero(nonmanifold_v))

    bdeg = np.bincount(E_boundary.ravel(), minlength=n)
    boundary_manifold = bool(np.all(bdeg[bdeg > 0] == 2))
    manifold = not nonmanifold_e.any() and not nonmanifold_v.any() and not inconsistent_e.any()
    loops = boundary_loops(Fc, E_boundary, manifold and boundary_manifold)
    loop_edges = [_loop_edge_count(loop, E_boundary) for loop in loops]
    perims = [_perimeter(V, loop) for loop in loops]
    # Longest perimeter first: on a face scan that is the outer rim, then mouth and eyes.
    order = sorted(range(len(loops)), key=lambda i: (-perims[i], -loop_edges[i]))

    lengths = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1) if len(E) else np.zeros(0)
    pts = V[used] if used.any() else V
    lo = pts.min(axis=0) if len(pts) else np.zeros(3)
    hi = pts.max(axis=0) if len(pts) else np.zeros(3)
    stat = (lambda f: float(f(lengths))) if len(lengths) else (lambda f: math.nan)

    return MeshStats(
        n_vertices=n,
        n_faces=m,
        n_edges=len(E),
        n_unreferenced_vertices=int((~used).sum()),
        n_boundary_edges=len(E_boundary),
        n_boundary_loops=len(loops),
        boundary_loop_lengths=tuple(loop_edges[i] for i in order),
        boundary_loop_perimeters_mm=tuple(perims[i] for i in order),
        boundary_loops=tuple(tuple(loops[i]) for i in order),
        boundary_manifold=boundary_manifold,
        n_nonmanifold_edges=int(nonmanifold_e.sum()),
        n_nonmanifold_vertices=int(nonmanifold_v.sum()),
        n_degenerate_faces=int(degenerate.sum()),
        n_duplicate_faces=int(duplicate.sum()),
        n_inconsistent_edges=int(inconsistent_e.sum()),
        n_components=int(n_components),
        euler_characteristic=int(np.unique(Fc).size - len(E) + len(Fc)),
        edge_length_min_mm=stat(np.min),
        edge_length_mean_mm=stat(np.mean),
        edge_length_median_mm=stat(np.median),
        edge_length_max_mm=stat(np.max),
        bbox_min_mm=tuple(float(x) for x in lo),
        bbox_max_mm=tuple(float(x) for x in hi),
        extent_mm=tuple(float(x) for x in hi - lo),
        surface_area_mm2=float(0.5 * dblA.sum()),
        examples=examples,
    )


def _loop_edge_count(loop: list[int], E_boundary: np.ndarray) -> int:
    """Boundary edges among a loop's vertices (equals ``len(loop)`` for a simple loop)."""
    s = np.zeros(int(E_boundary.max()) + 1 if len(E_boundary) else 0, dtype=bool)
    s[loop] = True
    return int((s[E_boundary[:, 0]] & s[E_boundary[:, 1]]).sum()) if len(E_boundary) else 0


def _perimeter(V: np.ndarray, loop: list[int]) -> float:
    P = V[np.asarray(loop)]
    return float(np.linalg.norm(P - np.roll(P, -1, axis=0), axis=1).sum())
