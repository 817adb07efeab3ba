"""Quadric-error (QSlim) vertex-subset decimation of the model topology (paper II-C, Fig. 6).

The mean face is decimated once and the result shared by every identity and expression: a
level keeps a *subset* of the full-resolution vertices at their original positions, so its
level-to-full map is an exact vertex index and the level's core tensor is a row subset of the
full core (synthesis at kept vertices is exact, not interpolated).

Two back ends of Garland and Heckbert's quadric error metric [6]:

``fast-simplification``
    Sp4cerat's fast quadric simplifier (``fast_simplification.simplify`` with the collapse
    record, ``preserve_border=True``). It places vertices optimally; the collapse record names
    the original vertex each survivor is, and survivors are snapped back to it.
``pymeshlab``
    MeshLab's ``meshing_decimation_quadric_edge_collapse`` with ``optimalplacement=False``
    (every survivor stays exactly at an original vertex), boundary, normal and topology
    preservation; survivors are identified by their exact coordinates.

Both keep every boundary vertex, so eye and mouth holes and the outer rim keep their loops.
The face count asked for follows from Euler's formula (:func:`faces_for_vertices`), which is
what makes the vertex counts land on the targets.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..arrays import readonly_copy
from ..errors import MeshValidationError, OptionsError

__all__ = ["METHODS", "Decimation", "faces_for_vertices", "check_decimatable", "decimate_mesh", "decimate_chain"]

METHODS = ("pymeshlab", "fast-simplification")
Method = Literal["pymeshlab", "fast-simplification"]
#: the one default back end (vertex subset, no flips; see the module docstring)
DEFAULT_METHOD: Method = "pymeshlab"


@dataclass(frozen=True, eq=False)
class Decimation:
    """One decimated level of a source mesh (arrays read-only).

    Attributes
    ----------
    V : (k, 3) float64, mm
        Level vertices, equal to ``V_source[source_index]`` (vertex subset).
    F : (f, 3) int64
        Level faces, CCW like the source.
    source_index : (k,) int64
        The source vertex each level vertex is (increasing).
    target : int
        Vertex count asked for.
    method : str
    seconds : float
        Wall time of the decimation.
    """

    V: np.ndarray
    F: np.ndarray
    source_index: np.ndarray
    target: int
    method: str
    seconds: float

    @property
    def n_vertices(self) -> int:
        return int(len(self.V))


def faces_for_vertices(n_vertices: int, n_boundary_edges: int, euler: int) -> int:
    """Triangle count of a manifold mesh with given vertices, boundary edges and Euler characteristic.

    Every interior edge borders two triangles and a boundary edge one, so ``3F = 2E - b``;
    with ``V - E + F = chi`` this gives ``F = 2 (V - chi) - b``. Decimation that keeps the
    boundary keeps ``b`` and (topology preserved) ``chi``.
    """
    return int(2 * (n_vertices - euler) - n_boundary_edges)


def check_decimatable(V: np.ndarray, F: np.ndarray, *, name: str = "mesh"):
    """Validate a model mesh for decimation; return ``(V, F, MeshStats)``.

    Raises
    ------
    MeshValidationError
        Bad arrays, non-manifold edges or vertices, unreferenced vertices, inconsistent winding.
    """
    from ..geometry.topology import mesh_stats
    from ..mesh import validate_mesh

    V, F = validate_mesh(V, F, name=name)
    st = mesh_stats(V, F)
    problems = []
    if st.n_nonmanifold_edges:
        problems.append(f"{st.n_nonmanifold_edges} non-manifold edges")
    if st.n_nonmanifold_vertices:
        problems.append(f"{st.n_nonmanifold_vertices} non-manifold vertices")
    if st.n_inconsistent_edges:
        problems.append(f"{st.n_inconsistent_edges} edges with inconsistent winding")
    if st.n_unreferenced_vertices:
        problems.append(f"{st.n_unreferenced_vertices} unreferenced vertices")
    if not st.boundary_manifold:
        problems.append("a boundary vertex touching more than two boundary edges")
    if problems:
        raise MeshValidationError(name, "cannot be decimated: " + ", ".join(problems)
                                  + " (QSlim needs a manifold, consistently oriented triangle mesh)")
    return V, F, st


def _boundary_and_euler(F: np.ndarray, n_vertices: int) -> tuple[int, int]:
    """Boundary edge count and Euler characteristic of an already checked mesh.

    Hand-written with numpy because :func:`femtools.geometry.topology.mesh_stats` computes far more (loops,
    fans, lengths) and on the full model takes a sizeable share of the pyramid's time budget
    (BENCHMARKS.md, "one-off measurements").
    """
    e = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(e[:, 0] * np.int64(n_vertices) + e[:, 1], return_counts=True)
    return int((counts == 1).sum()), int(n_vertices - len(counts) + len(F))


def _fast_simplification(V: np.ndarray, F: np.ndarray, n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    import fast_simplification

    _, _, collapses = fast_simplification.simplify(
        np.array(V, dtype=np.float64, order="C"), np.array(F, dtype=np.int64, order="C"),
        target_count=n_faces, return_collapses=True, preserve_border=True)
    # (Fresh writable copies: the C++ binding rejects read-only arrays.) Replaying the record on the source gives
    # the topology and, per source vertex, the output vertex it became; a survivor (never the removed end of a
    # collapse) maps to itself.
    _, F_out, mapping = fast_simplification.replay_simplification(
        np.array(V, dtype=np.float64, order="C"), np.array(F, dtype=np.int64, order="C"), collapses)
    kept = np.setdiff1d(np.arange(len(V)), np.asarray(collapses)[:, 1]) if len(collapses) else np.arange(len(V))
    index = np.full(len(kept), -1, dtype=np.int64)
    index[np.asarray(mapping, dtype=np.int64)[kept]] = kept
    if (index < 0).any() or np.asarray(F_out).max() >= len(index):
        raise RuntimeError("fast_simplification's collapse record does not match its output")
    return index, np.asarray(F_out, dtype=np.int64)


def _pymeshlab(V: np.ndarray, F: np.ndarray, n_faces: int, boundary_weight: float) -> tuple[np.ndarray, np.ndarray]:
    import pymeshlab
    from scipy.spatial import cKDTree

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(V, dtype=np.float64),
                               face_matrix=np.ascontiguousarray(F, dtype=np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(n_faces), qualitythr=0.3, preserveboundary=True, boundaryweight=float(boundary_weight),
        preservenormal=True, preservetopology=True, optimalplacement=False, planarquadric=True,
        planarweight=0.001, autoclean=True)
    m = ms.current_mesh()
    Vd = np.asarray(m.vertex_matrix(), dtype=np.float64)
    Fd = np.asarray(m.face_matrix(), dtype=np.int64)
    # With optimalplacement=False every survivor sits exactly on a source vertex: recover its
    # index by an exact coordinate match (MeshLab does not hand back vertex ids).
    dist, index = cKDTree(V).query(Vd)
    if dist.max(initial=0.0) > 1e-9 or len(np.unique(index)) != len(index):
        raise RuntimeError("pymeshlab moved or merged vertices: survivors do not match source vertices")
    order = np.argsort(index)
    inverse = np.empty_like(order)
    inverse[order] = np.arange(len(order))
    return index[order].astype(np.int64), inverse[Fd]


def decimate_mesh(V: np.ndarray, F: np.ndarray, target: int, *, method: Method = DEFAULT_METHOD,
                  name: str = "mesh", boundary_weight: float = 1.0, checked: bool = False) -> Decimation:
    """Decimate a manifold triangle mesh to about ``target`` vertices, keeping a vertex subset.

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64, CCW
    target : int
        Vertex count wanted; every boundary vertex is kept, so it must exceed their number.
    method : {"fast-simplification", "pymeshlab"}
    name : str
        Names the mesh in error messages.
    boundary_weight : float
        pymeshlab's ``boundaryweight`` (ignored by fast-simplification, which locks the border).
    checked : bool
        Skip :func:`check_decimatable` (the caller already ran it on this mesh).

    Returns
    -------
    Decimation
        ``V`` is exactly ``V[source_index]``; faces reference the level's vertices.

    Raises
    ------
    OptionsError
        Unknown method; ``target`` above ``n`` or not above the boundary vertex count.
    MeshValidationError
        A non-manifold or badly oriented input mesh.
    """
    if method not in METHODS:
        raise OptionsError(f"decimation method must be one of {', '.join(METHODS)}, got {method!r}")
    if checked:
        V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
        n_boundary, euler = _boundary_and_euler(F, len(V))
    else:
        V, F, st = check_decimatable(V, F, name=name)
        n_boundary, euler = int(st.n_boundary_edges), int(st.euler_characteristic)
    n = len(V)
    target = int(target)
    if target > n:
        raise OptionsError(f"{name}: requested level of {target} vertices is above the mesh's {n} vertices")
    if target <= n_boundary + 3:
        raise OptionsError(f"{name}: requested level of {target} vertices cannot keep the {n_boundary} boundary "
                           "vertices (holes and rim) plus an interior")
    t0 = time.perf_counter()
    if target == n:
        index, Fl = np.arange(n, dtype=np.int64), F.copy()
    else:
        n_faces = faces_for_vertices(target, n_boundary, euler)
        if method == "fast-simplification":
            index, Fl = _fast_simplification(V, F, n_faces)
        else:
            index, Fl = _pymeshlab(V, F, n_faces, boundary_weight)
    seconds = time.perf_counter() - t0
    return Decimation(V=readonly_copy(V[index]), F=readonly_copy(Fl, np.int64), source_index=readonly_copy(index),
                      target=target, method=method, seconds=seconds)


def decimate_chain(V: np.ndarray, F: np.ndarray, targets, *, method: Method = DEFAULT_METHOD,
                   name: str = "mesh") -> list[Decimation]:
    """Decimate to several vertex counts, each level from the previous (finer) one.

    Chaining (8K from full, 4K from 8K, ...) makes the levels *nested*: every vertex of a
    coarse level is a vertex of each finer level, so coarse-to-fine maps are exact indices
    (what hierarchical, coarse-to-fine fitting wants), and each decimation starts from a
    smaller mesh, which is faster. QSlim's greedy order makes the chained result nearly the
    same as decimating from full resolution.

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64
    targets : sequence of int
        Vertex counts, strictly decreasing, each below ``n``... or equal to it.

    Returns
    -------
    list of Decimation
        In the order of ``targets``; ``source_index`` refers to the *full* mesh ``V``.
    """
    targets = [int(t) for t in targets]
    if not targets:
        raise OptionsError("at least one level is needed")
    if any(b >= a for a, b in zip(targets, targets[1:])):
        raise OptionsError(f"levels must be strictly decreasing, got {targets}")
    V, F, _ = check_decimatable(V, F, name=name)
    if targets[0] > len(V):
        raise OptionsError(f"{name}: requested level of {targets[0]} vertices is above the mesh's {len(V)} vertices")
    out: list[Decimation] = []
    cur_V, cur_F, cur_index = V, F, np.arange(len(V), dtype=np.int64)
    for i, target in enumerate(targets):
        d = decimate_mesh(cur_V, cur_F, target, method=method, name=name, checked=i > 0)
        index = cur_index[d.source_index]
        out.append(Decimation(V=d.V, F=d.F, source_index=readonly_copy(index), target=target, method=method,
                              seconds=d.seconds))
        cur_V, cur_F, cur_index = d.V, d.F, index
    return out
