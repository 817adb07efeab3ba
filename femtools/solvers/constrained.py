"""A convex quadratic minimised under linear inequality constraints (Lawson & Hanson's LSI).

The appearance fit's linear halves and its joint steps (``fitting/appearance*.py``) solve
problems of the form::

    minimise  1/2 x^T H x + g^T x      subject to  C x >= d

with ``H`` positive definite (a normal matrix, damped or with a prior) and a few to tens of
thousands of rows in ``C`` (non-negative irradiance at sampled normals, albedo bounds at
vertices), of which only a handful are active at the solution.

Method
------
Lawson & Hanson, *Solving Least Squares Problems* (1974), ch. 23: with ``H = L L^T`` and
``z = L^T x + L^{-1} g`` the problem is the least-distance program ``min |z|`` subject to
``(C L^{-T}) z >= d + C H^{-1} g``, whose solution is read off the residual of one
non-negative least-squares problem (``scipy.optimize.nnls``) on the transposed constraints.
scipy has no general inequality-constrained least squares (``lsq_linear`` takes box bounds only;
``minimize(method="SLSQP")`` iterates on a dense quadratic model and is neither exact nor fast
here), hence this reduction to the NNLS it has.

Most rows are far from active, so the rows are brought in as they are violated (constraint
generation): solve with a working set, add every row the solution violates, repeat. Each
working-set problem is a relaxation of the full one, so once its solution satisfies every row
it is the full problem's solution (the problem is convex).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ConstrainedSolution", "InfeasibleError", "quadratic_min_inequality"]


class InfeasibleError(ValueError):
    """The constraints ``C x >= d`` admit no ``x`` (the NNLS residual of the LDP vanishes)."""


@dataclass(frozen=True, eq=False)
class ConstrainedSolution:
    """Result of :func:`quadratic_min_inequality`.

    Attributes
    ----------
    x : (p,) float64
    active : (a,) int64
        Rows of ``C`` that hold with equality (to ``tol`` relative) at ``x``.
    rounds : int
        Working-set solves (0: the unconstrained minimiser was feasible).
    max_violation : float
        ``max(d - C x, 0)`` over all rows, in the unit of ``d``.
    """

    x: np.ndarray
    active: np.ndarray
    rounds: int
    max_violation: float


def quadratic_min_inequality(H: np.ndarray, g: np.ndarray, C: np.ndarray, d: np.ndarray, *,
                             tol: float = 1e-10, max_rounds: int = 30) -> ConstrainedSolution:
    """Minimise ``1/2 x^T H x + g^T x`` subject to ``C x >= d`` (module docstring).

    Parameters
    ----------
    H : (p, p) float64
        Symmetric positive definite.
    g : (p,) float64
    C : (m, p) float64
    d : (m,) float64
    tol : float
        A row counts as violated when ``d - C x`` exceeds ``tol`` times the scale of the row
        (``|C_i| |x| + |d_i|``); the same tolerance marks the active rows.
    max_rounds : int
        Most working-set solves; each adds at least one row, and the problem's solution has at
        most ``p`` active rows, so a handful suffice.

    Returns
    -------
    ConstrainedSolution

    Raises
    ------
    numpy.linalg.LinAlgError
        ``H`` is not positive definite.
    InfeasibleError
        The constraints are contradictory.
    """
    from scipy.linalg import cho_factor, cho_solve, solve_triangular

    H = np.asarray(H, dtype=np.float64)
    g = np.asarray(g, dtype=np.float64)
    C = np.asarray(C, dtype=np.float64).reshape(-1, len(g))
    d = np.asarray(d, dtype=np.float64).ravel()
    factor = cho_factor(H, lower=True, check_finite=False)
    L = np.tril(factor[0])
    x_free = -cho_solve(factor, g, check_finite=False)
    row_norm = np.linalg.norm(C, axis=1)

    def violation(x):
        return d - C @ x, tol * (row_norm * np.linalg.norm(x) + np.abs(d) + 1e-300)

    x, rounds = x_free, 0
    work = np.zeros(len(d), dtype=bool)
    for rounds in range(1, max_rounds + 1):
        v, slack = violation(x)
        bad = (v > slack) & ~work
        if not bad.any():
            rounds -= 1
            break
        work |= bad
        idx = np.flatnonzero(work)
        # C x = (C L^-T) z - C H^-1 g with z = L^T x + L^-1 g
        Gz = solve_triangular(L, C[idx].T, lower=True, check_finite=False).T
        x = _least_distance(Gz, d[idx] - C[idx] @ x_free, L, x_free)
    v, slack = violation(x)
    return ConstrainedSolution(x=x, active=np.flatnonzero(np.abs(v) <= np.maximum(slack, 1e-12 * np.abs(d).max(
        initial=0.0))), rounds=rounds, max_violation=float(max(v.max(initial=0.0), 0.0)))


def _least_distance(G: np.ndarray, h: np.ndarray, L: np.ndarray, x_free: np.ndarray) -> np.ndarray:
    """``x`` of the least-distance program ``min |z|, G z >= h`` (Lawson & Hanson 23.4), mapped
    back by ``x = L^-T z + x_free``."""
    from scipy.linalg import solve_triangular
    from scipy.optimize import nnls

    p = G.shape[1]
    # scale the rows: NNLS's tolerance is absolute, the rows' units are not
    s = np.maximum(np.linalg.norm(G, axis=1), np.abs(h))
    s = np.where(s > 0, s, 1.0)
    Gs, hs = G / s[:, None], h / s
    E = np.vstack([Gs.T, hs[None, :]])
    f = np.zeros(p + 1)
    f[p] = 1.0
    u, _ = nnls(E, f, maxiter=50 * E.shape[1] + 100)
    r = E @ u - f
    if not abs(r[p]) > 1e-12:
        raise InfeasibleError("the inequality constraints admit no solution")
    z = -r[:p] / r[p]
    return solve_triangular(L.T, z, lower=False, check_finite=False) + x_free
