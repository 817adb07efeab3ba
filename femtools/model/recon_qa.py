"""Reconstruction QA: how well the truncated model reproduces its own training meshes.

For a training mesh ``(i, e)`` the truncated reconstruction is
``T~[i, e] = C_r x2 U_id[i, :k] x3 U_exp[e, :l]`` (paper eq. 2); its error at vertex ``v`` is
the Euclidean distance ``|T[i, e, v] - T~[i, e, v]|`` in mm. Two computations:

* :class:`ResidualAccumulator`: the exact errors at the model's own dims over **all**
  vertices and meshes, fed slab by slab during the core pass (no extra read of the tensor).
* :func:`grid_errors`: a grid of ``(k, l)`` truncations on a vertex set (all vertices or a
  seeded sample). The set is rotated once into the full eigenbasis, ``C = X x2 U_id^T x3
  U_exp^T``; a truncation is then the sub-block ``C[:k, :l]``, and reconstructions for growing
  ``k`` and ``l`` are built incrementally (each new block of modes is added once), so the whole
  grid costs about one full-basis reconstruction per identity grid value plus the distances.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

__all__ = [
    "ResidualAccumulator",
    "ChosenDimsError",
    "GridErrors",
    "ReconQA",
    "resolve_grid",
    "sample_vertices",
    "grid_errors",
]


def resolve_grid(values: Sequence[int], limit: int, include: Sequence[int] = ()) -> tuple[int, ...]:
    """Grid values clipped to ``[1, limit]``, with ``limit`` (full rank) and ``include`` added.

    Parameters
    ----------
    values : sequence of int
        Requested dims; those above ``limit`` are dropped (``limit`` stands in for them).
    limit : int
        Number of modes (``I`` or ``E``).
    include : sequence of int
        Extra values always present (the model's own dims).

    Returns
    -------
    tuple of int, sorted, unique
    """
    keep = {int(v) for v in values if 1 <= int(v) <= limit}
    keep.update(int(v) for v in include if 1 <= int(v) <= limit)
    keep.add(int(limit))
    return tuple(sorted(keep))


def sample_vertices(n: int, count: int, seed: int) -> np.ndarray | None:
    """Sorted seeded sample of ``count`` vertex indices, or None when ``count`` is 0 or >= n."""
    if count <= 0 or count >= n:
        return None
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=int(count), replace=False)).astype(np.int64)


_ONES3 = np.ones(3)


def _squared_distances(X: np.ndarray, Xr: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Squared per-vertex distances ``out (I, E, c)`` between ``(I, E, 3c)`` slabs, mm^2.

    ``Xr`` is overwritten. The xyz sum is a BLAS matrix-vector product: numpy's reduction over
    a length-3 axis is much slower (BENCHMARKS.md, "one-off measurements"), and this runs on every
    grid cell.
    """
    np.subtract(X, Xr, out=Xr)
    np.square(Xr, out=Xr)
    np.matmul(Xr.reshape(-1, 3), _ONES3, out=out.reshape(-1))
    return out


@dataclass(frozen=True, eq=False)
class ChosenDimsError:
    """Exact reconstruction errors at the model's dims, all vertices and all training meshes.

    Attributes
    ----------
    id_dims, exp_dims : int
    mean_mm, max_mm, rms_mm : float
        Mean, maximum and root-mean-square vertex error over every mesh and vertex, mm.
    per_vertex_mean_mm, per_vertex_max_mm : (n,) float64, mm
        Mean and maximum over the training meshes, per vertex.
    per_mesh_mean_mm : (I, E) float64, mm
        Mean over vertices, per training mesh.
    """

    id_dims: int
    exp_dims: int
    mean_mm: float
    max_mm: float
    rms_mm: float
    per_vertex_mean_mm: np.ndarray
    per_vertex_max_mm: np.ndarray
    per_mesh_mean_mm: np.ndarray


class ResidualAccumulator:
    """Accumulate exact reconstruction errors slab by slab (a ``mode_product_core`` callback).

    Parameters
    ----------
    U_id : (I, K_id) float64
        Truncated identity factor.
    U_exp : (E, K_exp) float64
        Truncated expression factor.
    n : int
        Number of vertices.

    Use as ``on_slab`` of :func:`femtools.model.decomposition.mode_product_core` with the same
    factors, then call :meth:`result`.
    """

    def __init__(self, U_id: np.ndarray, U_exp: np.ndarray, n: int):
        self.U_id = np.asarray(U_id, dtype=np.float64)
        self.U_exp = np.asarray(U_exp, dtype=np.float64)
        I, E = len(self.U_id), len(self.U_exp)
        self.n = int(n)
        self.per_vertex_sum = np.zeros(self.n)
        self.per_vertex_max = np.zeros(self.n)
        self.per_mesh_sum = np.zeros((I, E))
        self.sum_sq = 0.0
        self.seen = np.zeros(self.n, dtype=bool)
        self._buf: np.ndarray | None = None  # reused across slabs (page faults are costly)
        self._dbuf: np.ndarray | None = None

    def __call__(self, sl: slice, X: np.ndarray, block: np.ndarray) -> None:
        """Add one slab: ``X (I, E, 3c)`` training data, ``block (K_id, K_exp, 3c)`` core."""
        I, E = X.shape[:2]
        K_id, K_exp, c3 = block.shape
        # Expression mode first (batch of K_id), then one large GEMM over identities.
        Z = np.matmul(self.U_exp, block)  # (K_id, E, 3c)
        if self._buf is None or self._buf.size < I * E * c3:
            self._buf = np.empty(I * E * c3)
            self._dbuf = np.empty(I * E * c3 // 3)
        Xr = self._buf[: I * E * c3].reshape(I, E * c3)
        np.matmul(self.U_id, Z.reshape(K_id, E * c3), out=Xr)
        d = _squared_distances(X, Xr.reshape(I, E, c3), self._dbuf[: I * E * c3 // 3].reshape(I, E, -1))
        self.sum_sq += float(d.sum())
        np.sqrt(d, out=d)
        self.per_vertex_sum[sl] += d.sum(axis=(0, 1))
        self.per_vertex_max[sl] = np.maximum(self.per_vertex_max[sl], d.max(axis=(0, 1)))
        self.per_mesh_sum += d.sum(axis=2)
        self.seen[sl] = True

    def result(self) -> ChosenDimsError:
        """The accumulated errors (every vertex must have been seen)."""
        if not self.seen.all():
            raise RuntimeError("ResidualAccumulator: not every vertex slab was added")
        I, E = self.per_mesh_sum.shape
        meshes = I * E
        return ChosenDimsError(
            id_dims=self.U_id.shape[1],
            exp_dims=self.U_exp.shape[1],
            mean_mm=float(self.per_vertex_sum.sum() / (meshes * self.n)),
            max_mm=float(self.per_vertex_max.max()),
            rms_mm=float(np.sqrt(self.sum_sq / (meshes * self.n))),
            per_vertex_mean_mm=self.per_vertex_sum / meshes,
            per_vertex_max_mm=self.per_vertex_max.copy(),
            per_mesh_mean_mm=self.per_mesh_sum / self.n,
        )


@dataclass(frozen=True, eq=False)
class GridErrors:
    """Reconstruction error of every training mesh for a grid of truncations.

    Attributes
    ----------
    id_grid, exp_grid : tuple of int
        Identity and expression dims of the rows and columns.
    mean_mm, max_mm, rms_mm : (len(id_grid), len(exp_grid)) float64, mm
        Mean, maximum and RMS per-vertex error over all training meshes and the vertex set.
    vertices : (k,) int64 or None
        The vertex sample used (None: every vertex).
    n_vertices : int
        Number of vertices of the model (the sample is a subset of them).
    seed : int
        Seed of the sample.
    """

    id_grid: tuple[int, ...]
    exp_grid: tuple[int, ...]
    mean_mm: np.ndarray
    max_mm: np.ndarray
    rms_mm: np.ndarray
    vertices: np.ndarray | None
    n_vertices: int
    seed: int

    def rows(self) -> list[dict]:
        """One dict per grid cell (for tables and JSON)."""
        out = []
        for a, k in enumerate(self.id_grid):
            for b, l in enumerate(self.exp_grid):
                out.append({"id_dims": k, "exp_dims": l, "mean_mm": float(self.mean_mm[a, b]),
                            "max_mm": float(self.max_mm[a, b]), "rms_mm": float(self.rms_mm[a, b])})
        return out


def grid_errors(
    X: np.ndarray,
    U_id: np.ndarray,
    U_exp: np.ndarray,
    id_grid: Sequence[int],
    exp_grid: Sequence[int],
    *,
    vertices: np.ndarray | None = None,
    n_vertices: int | None = None,
    seed: int = 0,
) -> GridErrors:
    """Errors of all truncations ``(k, l)`` in ``id_grid x exp_grid`` on a vertex set.

    Parameters
    ----------
    X : (I, E, 3c) float64, mm
        The training tensor restricted to the vertex set (flattened xyz).
    U_id : (I, I) float64
        Full identity eigenbasis (orthonormal columns, decreasing singular value).
    U_exp : (E, E) float64
        Full expression eigenbasis.
    id_grid, exp_grid : sequence of int
        Dims to evaluate, each within ``[1, I]`` and ``[1, E]``.
    vertices : (c,) int64 or None
        Recorded in the result: which vertices ``X`` holds (None: all).
    n_vertices : int or None
        Model vertex count (defaults to ``c``).
    seed : int
        Recorded in the result.

    Returns
    -------
    GridErrors
    """
    X = np.asarray(X, dtype=np.float64)
    I, E, c3 = X.shape
    kg = sorted({int(k) for k in id_grid})
    lg = sorted({int(v) for v in exp_grid})
    if not kg or not lg or kg[0] < 1 or kg[-1] > I or lg[0] < 1 or lg[-1] > E:
        raise ValueError(f"grid {kg} x {lg} outside [1, {I}] x [1, {E}]")
    from scipy.linalg.blas import sgemm

    U_id = np.asarray(U_id, dtype=np.float64)
    U_exp = np.asarray(U_exp, dtype=np.float64)
    # Rotate once into the full eigenbasis: C = X x2 U_id^T x3 U_exp^T, kept as (I, E, 3c).
    C = np.matmul(U_exp.T, (U_id.T @ X.reshape(I, E * c3)).reshape(I, E, c3))
    mean = np.empty((len(kg), len(lg)))
    mx = np.empty_like(mean)
    rms = np.empty_like(mean)
    # The grid is memory-bound (a few passes over I x E x 3c per cell), so the residuals are
    # kept in float32: half the traffic, and ~1e-5 mm of rounding on errors reported in 0.01 mm.
    X32 = X.reshape(I, E * c3).astype(np.float32)
    B = np.zeros((I, E, c3), dtype=np.float32)  # C[:, :l] x3 U_exp[:, :l]: expression-truncated
    Bf = B.reshape(I, E * c3)
    Res = np.empty((I, E * c3), dtype=np.float32)  # X minus the reconstruction, mm
    tmp = np.empty((I, E, c3), dtype=np.float32)
    d = np.empty((I, E, c3 // 3), dtype=np.float32)
    ones3 = np.ones(3, dtype=np.float32)
    l_prev = 0
    for b, l in enumerate(lg):
        B += np.matmul(U_exp[:, l_prev:l], C[:, l_prev:l, :])
        l_prev = l
        np.copyto(Res, X32)
        k_prev = 0
        for a, k in enumerate(kg):
            # Res -= U_id[:, k_prev:k] @ B[k_prev:k] in place (BLAS beta=1: no temporary and
            # no extra pass). Res^T is Fortran-ordered, which BLAS writes into without a copy.
            Uk = np.ascontiguousarray(U_id[:, k_prev:k], dtype=np.float32)
            sgemm(-1.0, Bf[k_prev:k].T, Uk.T, beta=1.0, c=Res.T, overwrite_c=1)
            k_prev = k
            np.square(Res.reshape(I, E, c3), out=tmp)
            np.matmul(tmp.reshape(-1, 3), ones3, out=d.reshape(-1))
            rms[a, b] = np.sqrt(d.mean(dtype=np.float64))
            np.sqrt(d, out=d)
            mean[a, b] = d.mean(dtype=np.float64)
            mx[a, b] = d.max()
    return GridErrors(tuple(kg), tuple(lg), mean, mx, rms, vertices,
                      int(c3 // 3 if n_vertices is None else n_vertices), int(seed))


@dataclass(frozen=True, eq=False)
class ReconQA:
    """Everything the reconstruction QA measured (written as ``qa/recon_qa.json``).

    Attributes
    ----------
    chosen : ChosenDimsError
        Exact errors at the model's dims.
    grid : GridErrors or None
        Grid of truncations (None when the grid was switched off).
    seconds : dict
        Wall time of each QA step.
    """

    chosen: ChosenDimsError
    grid: GridErrors | None
    seconds: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """A JSON-ready summary (per-vertex arrays reduced to quantiles)."""
        c = self.chosen
        q = np.quantile(c.per_vertex_mean_mm, [0.5, 0.9, 0.99, 1.0])
        out = {
            "chosen": {"id_dims": c.id_dims, "exp_dims": c.exp_dims, "mean_mm": c.mean_mm,
                       "max_mm": c.max_mm, "rms_mm": c.rms_mm, "vertices": "all",
                       "per_vertex_mean_mm_quantiles": {"p50": q[0], "p90": q[1], "p99": q[2], "max": q[3]}},
            "seconds": dict(self.seconds),
        }
        if self.grid is not None:
            g = self.grid
            out["grid"] = {
                "id_grid": list(g.id_grid), "exp_grid": list(g.exp_grid),
                "vertex_set": "all" if g.vertices is None else
                f"seeded sample of {len(g.vertices)} of {g.n_vertices} vertices (seed {g.seed})",
                "n_vertices_used": g.n_vertices if g.vertices is None else int(len(g.vertices)),
                "cells": g.rows(),
            }
        return out
