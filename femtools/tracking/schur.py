"""Block-arrow normal equations, solved by the Schur complement of the shared block.

A joint fit of K keyframes has per-keyframe unknowns ``x_k`` (pose and ``beta``) and shared ones
``s`` (``alpha``). Each keyframe's residuals touch only ``x_k`` and ``s``, so the Gauss-Newton
matrix is block-arrow shaped::

    [ H_1              B_1 ] [dx_1]     [g_1]
    [      H_2         B_2 ] [dx_2]     [g_2]
    [           ...    ... ] [ .. ] = - [...]
    [ B_1^T B_2^T ...  H_s ] [ds  ]     [g_s]

Eliminating the diagonal blocks (bundle adjustment's reduced camera system, with the roles of
points and cameras played by the keyframes and the identity) leaves the small dense system of
the shared block::

    (H_s - sum_k B_k^T H_k^-1 B_k) ds = -g_s + sum_k B_k^T H_k^-1 g_k
    dx_k = -H_k^-1 (g_k + B_k ds)

Cost: K Cholesky factorisations of ``p x p`` blocks and one of ``s x s``, linear in K, where a
dense solve of the whole ``(K p + s)`` system grows as its cube (K = 5, p = 31, s = 50: 205
unknowns; ``benchmarks/bench_track.py`` times both).

:class:`BlockArrow` is a :class:`~femtools.solvers.lm.StructuredMatrix`: the keyframe fit hands
it to :func:`~femtools.solvers.lm.levenberg_marquardt` in its normal equations, with
``linear_solve=``:func:`schur_linear_solve`, so the one LM damps, predicts and stops on it
without ever forming the dense matrix. Vectors of the whole system are flat, the keyframes'
entries first (in order) and the shared ones last.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BlockArrow", "solve_block_arrow", "schur_linear_solve", "dense_block_arrow"]


@dataclass(frozen=True, eq=False)
class BlockArrow:
    """A symmetric block-arrow matrix (module docstring), by its blocks.

    Attributes
    ----------
    H : tuple of (p_k, p_k) float64
        Per-keyframe diagonal blocks.
    B : tuple of (p_k, s) float64
        Per-keyframe couplings with the shared unknowns.
    Hs : (s, s) float64
        The shared block (summed over the keyframes, plus the shared prior).
    """

    H: tuple
    B: tuple
    Hs: np.ndarray

    @property
    def sizes(self) -> tuple:
        """``(p_1, ..., p_K, s)``."""
        return tuple(H.shape[0] for H in self.H) + (self.Hs.shape[0],)

    def split(self, v: np.ndarray) -> list:
        """A flat ``(n,)`` vector cut into the keyframes' parts and the shared one (views)."""
        return np.split(np.asarray(v), np.cumsum(self.sizes)[:-1])

    def diagonal(self) -> np.ndarray:
        """The whole matrix's diagonal ``(n,)``, keyframes first then the shared block."""
        return np.concatenate([np.diag(H) for H in self.H] + [np.diag(self.Hs)])

    def __matmul__(self, v: np.ndarray) -> np.ndarray:
        """``A v`` for a flat ``(n,)`` vector, blockwise."""
        *parts, vs = self.split(v)
        out = [H @ x + B @ vs for H, B, x in zip(self.H, self.B, parts)]
        ys = self.Hs @ vs
        for B, x in zip(self.B, parts):
            ys = ys + B.T @ x
        return np.concatenate(out + [ys])

    def all_finite(self) -> bool:
        return bool(np.isfinite(self.Hs).all() and all(np.isfinite(M).all() for M in self.H + self.B))

    def add_diagonal(self, d: np.ndarray) -> "BlockArrow":
        """The matrix plus ``diag(d)``, ``d (n,)`` flat (a Levenberg-Marquardt damping)."""
        *parts, ds = self.split(d)
        return BlockArrow(tuple(H + np.diag(x) for H, x in zip(self.H, parts)), self.B, self.Hs + np.diag(ds))


def solve_block_arrow(system: BlockArrow, g: np.ndarray) -> np.ndarray:
    """Solve ``A dx = -g`` by the Schur complement on the shared block.

    Parameters
    ----------
    system : BlockArrow
        ``A`` (symmetric positive definite).
    g : (n,) float64
        Flat, keyframes first then the shared block.

    Returns
    -------
    (n,) float64
        ``dx``, laid out as ``g``.

    Raises
    ------
    numpy.linalg.LinAlgError
        A block (or the Schur complement) is not positive definite.
    """
    from scipy.linalg import cho_factor, cho_solve

    *gk, gs = system.split(np.asarray(g, dtype=np.float64))
    S = np.array(system.Hs, dtype=np.float64, copy=True)
    rhs = -gs.copy()
    parts = []
    for H, B, gi in zip(system.H, system.B, gk):
        c = cho_factor(H, check_finite=False)
        Y = cho_solve(c, B, check_finite=False)        # H_k^-1 B_k
        z = cho_solve(c, gi, check_finite=False)       # H_k^-1 g_k
        S -= B.T @ Y
        rhs += B.T @ z
        parts.append((Y, z))
    ds = cho_solve(cho_factor(0.5 * (S + S.T), check_finite=False), rhs, check_finite=False)
    return np.concatenate([-(z + Y @ ds) for Y, z in parts] + [ds])


def schur_linear_solve(normal, damping: np.ndarray) -> np.ndarray:
    """The ``linear_solve`` of :func:`~femtools.solvers.lm.levenberg_marquardt` for normal
    equations whose ``H`` is a :class:`BlockArrow`: ``(H + diag(damping)) dx = -g``."""
    return solve_block_arrow(normal.H.add_diagonal(damping), normal.g)


def dense_block_arrow(system: BlockArrow) -> np.ndarray:
    """The whole matrix, dense ``(n, n)`` (the test oracle)."""
    sizes = system.sizes
    s, n = sizes[-1], sum(sizes)
    A = np.zeros((n, n))
    o = 0
    for H, B, p in zip(system.H, system.B, sizes):
        A[o:o + p, o:o + p] = H
        A[o:o + p, n - s:] = B
        A[n - s:, o:o + p] = B.T
        o += p
    A[n - s:, n - s:] = system.Hs
    return A
