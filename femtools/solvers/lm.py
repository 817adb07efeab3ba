"""Dense Gauss-Newton / Levenberg-Marquardt on stacked residual blocks (the one LM every fit uses).

The problem is a callable returning residual blocks: :class:`ResidualBlock` ``(r, J, weights,
robust loss)``, or a :class:`GramBlock` whose ``J^T W J``, ``J^T W r`` the caller formed more
cheaply than ``J``; or the :class:`NormalEquations` themselves. Each step solves
``(J^T W J + mu D) dx = -J^T W r`` by Cholesky (``scipy.linalg.cho_factor``),
``D = diag(J^T W J)`` (Marquardt's scaling) or ``I``; ``mu`` follows the gain ratio (Nielsen's
update). Robust losses (:mod:`.losses`) are applied by iteratively reweighted least squares, so
``J^T W r`` is the exact gradient.

A problem whose ``J^T W J`` has a structure that a dense Cholesky would waste (the block-arrow
matrix of a joint fit of several frames, :mod:`femtools.tracking.schur`) returns
:class:`NormalEquations` whose ``H`` is a :class:`StructuredMatrix` and passes its own
``linear_solve``: the damping, the gain ratio, the stopping tests and the histories stay this
loop's, and the matrix is never formed.

Cost convention (as ``scipy.optimize.least_squares``): ``cost = 1/2 sum_i w_i s^2 rho(r_i^2 / s^2)``,
``rho(z) = z`` for the plain least-squares loss.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence, Union

import numpy as np

from .losses import robust_rho

__all__ = [
    "ResidualBlock", "GramBlock", "NormalEquations", "StructuredMatrix", "LMOptions", "LMResult",
    "normal_equations", "levenberg_marquardt", "prior_block",
]

Cols = Union[slice, np.ndarray, None]


@dataclass(frozen=True, eq=False)
class ResidualBlock:
    """One term of the objective: residuals and their Jacobian in some of the parameters.

    Attributes
    ----------
    name : str
    r : (m,) float
        Residuals (unit of the term, e.g. mm).
    J : (m, q) float or None
        ``dr / dx[cols]``; None for a cost-only evaluation.
    cols : slice, (q,) int array or None
        Parameters the columns of ``J`` refer to (all when None).
    weights : (m,) float >= 0 or None
        Fixed per-residual weights ``w_i`` (e.g. ``1 / sigma_i^2``, confidences).
    loss : str
        ``"linear"``, ``"huber"``, ``"soft_l1"`` or ``"cauchy"`` (scipy's definitions).
    scale : float
        Soft inlier threshold of the robust loss (unit of ``r``).
    """

    name: str
    r: np.ndarray
    J: np.ndarray | None = None
    cols: Cols = None
    weights: np.ndarray | None = None
    loss: str = "linear"
    scale: float = 1.0

    def contribution(self) -> tuple[float, np.ndarray | None, np.ndarray | None]:
        """``(cost, J^T W r, J^T W J)``, ``W = weights * rho'``; gradient terms None without ``J``."""
        r = np.asarray(self.r, dtype=np.float64).ravel()
        w = np.ones_like(r) if self.weights is None else np.asarray(self.weights, dtype=np.float64).ravel()
        rho, drho = robust_rho((r / self.scale) ** 2, self.loss)
        cost = 0.5 * self.scale ** 2 * float(w @ rho)
        if self.J is None:
            return cost, None, None
        J = np.asarray(self.J, dtype=np.float64).reshape(len(r), -1)
        WJ = J * (w * drho)[:, None]
        return cost, WJ.T @ r, J.T @ WJ


@dataclass(frozen=True, eq=False)
class GramBlock:
    """A term given by its normal-equation contributions (when ``J`` itself is never formed).

    Attributes
    ----------
    name : str
    cost : float
        ``1/2 r^T W r`` of the term.
    g : (q,) float or None
        ``J^T W r``; None for a cost-only evaluation.
    H : (q, q) float or None
        ``J^T W J`` (symmetric, positive semi-definite).
    cols : slice, (q,) int array or None
    """

    name: str
    cost: float
    g: np.ndarray | None = None
    H: np.ndarray | None = None
    cols: Cols = None

    def contribution(self):
        return float(self.cost), self.g, self.H


Block = Union[ResidualBlock, GramBlock]


class StructuredMatrix(Protocol):
    """What :func:`levenberg_marquardt` asks of a ``J^T W J (p, p)`` it never forms densely
    (given with a ``linear_solve``): its diagonal (Marquardt's scaling, the gradient and step
    tests), its product with a vector (the predicted decrease) and whether it is finite."""

    def diagonal(self) -> np.ndarray:
        """``(p,)`` float64."""

    def __matmul__(self, v: np.ndarray) -> np.ndarray:
        """``H v``, ``(p,) -> (p,)``."""

    def all_finite(self) -> bool:
        """Every entry finite."""


@dataclass(frozen=True, eq=False)
class NormalEquations:
    """The summed blocks at one point: ``cost``, gradient ``g = J^T W r (p,)``, ``H = J^T W J``
    (``(p, p)`` float64, or a :class:`StructuredMatrix` for a solver with a ``linear_solve``;
    ``g, H`` None for a cost-only evaluation), and each block's cost by name."""

    cost: float
    g: np.ndarray | None
    H: np.ndarray | None
    block_costs: dict = field(default_factory=dict)


def normal_equations(blocks: Sequence[Block], n_params: int) -> NormalEquations:
    """Sum residual / Gram blocks into :class:`NormalEquations` over ``n_params`` parameters."""
    cost, costs = 0.0, {}
    g = np.zeros(n_params)
    H = np.zeros((n_params, n_params))
    full = True
    for b in blocks:
        c, gb, Hb = b.contribution()
        cost += c
        costs[b.name] = costs.get(b.name, 0.0) + c
        if gb is None or Hb is None:
            full = False
            continue
        if b.cols is None:
            g += gb
            H += Hb
        elif isinstance(b.cols, slice):
            g[b.cols] += gb
            H[b.cols, b.cols] += Hb
        else:
            idx = np.asarray(b.cols, dtype=np.int64)
            np.add.at(g, idx, gb)
            H[np.ix_(idx, idx)] += Hb
    return NormalEquations(cost, g if full else None, 0.5 * (H + H.T) if full else None, costs)


def prior_block(name: str, p: np.ndarray, mu: np.ndarray, sigma: np.ndarray, lam: float,
                cols: Cols, *, jacobian: bool = True) -> ResidualBlock:
    """Gaussian prior as residuals ``sqrt(lam) (p - mu) / sigma`` (sigma floored at ``1e-12 max``)."""
    s = np.maximum(np.asarray(sigma, dtype=np.float64), 1e-12 * max(float(np.max(sigma)), 1e-300))
    w = np.sqrt(lam) / s
    return ResidualBlock(name, w * (np.asarray(p, dtype=np.float64) - mu), np.diag(w) if jacobian else None, cols)


# ---------------------------------------------------------------------------------------- solver
@dataclass(frozen=True, kw_only=True)
class LMOptions:
    """Stopping and damping settings of :func:`levenberg_marquardt`.

    Attributes
    ----------
    max_iter : int
        Maximum steps (each step evaluates the problem once at a trial point).
    ftol : float
        Stop when the predicted (and the actual) cost decrease of an undamped-enough step is
        below ``ftol * cost``.
    xtol : float
        Stop when an accepted step is small: ``|D dx| <= xtol |D x|``, ``D = sqrt(diag H)``.
    gtol : float
        Stop when every gradient entry is small against its column and the residual,
        ``|g_j| <= gtol sqrt(H_jj) sqrt(2 cost)`` (the cosine test of MINPACK).
    cost_atol : float
        Cost of the rounding error of the residuals, ``1/2 |e|^2`` (e.g. of a float32
        synthesis); 0 for exact arithmetic. Stop when ``cost <= cost_atol``; a cost is then
        only known to ``+-(cost_atol + 2 sqrt(cost cost_atol))``, and decreases below that
        stop the solver too (reason ``"noise_floor"``).
    mu0 : float
        Initial damping (relative to ``D`` for Marquardt's scaling).
    damping : str
        ``"marquardt"`` (``D = diag H``, floored) or ``"levenberg"`` (``D = max(diag H) I``).
    """

    max_iter: int = 50
    ftol: float = 1e-10
    xtol: float = 1e-10
    gtol: float = 1e-10
    cost_atol: float = 0.0
    mu0: float = 1e-6
    damping: str = "marquardt"

    def __post_init__(self):
        if self.max_iter < 0 or min(self.ftol, self.xtol, self.gtol, self.cost_atol) < 0 or self.mu0 < 0:
            raise ValueError("LMOptions: max_iter, tolerances and mu0 must be >= 0")
        if self.damping not in ("marquardt", "levenberg"):
            raise ValueError(f"LMOptions.damping must be 'marquardt' or 'levenberg', got {self.damping!r}")


@dataclass(frozen=True, eq=False)
class LMResult:
    """Result of :func:`levenberg_marquardt`.

    Attributes
    ----------
    x : (p,) float64
        Final parameters.
    cost : float
        Final cost (``1/2 sum w rho``).
    cost_history : tuple of float
        Cost at the start and after each accepted step.
    iterations : int
        Steps tried (problem evaluations at trial points).
    accepted : int
        Steps accepted.
    converged : bool
    reason : str
        ``"cost_atol"``, ``"noise_floor"``, ``"ftol"``, ``"xtol"``, ``"gtol"`` (converged), or
        ``"max_iter"``, ``"not_finite"``, ``"no_progress"`` (not converged).
    mu : float
        Damping at the end.
    block_history : tuple of dict
        Each block's cost (by name) at the start and after each accepted step.
    normal : NormalEquations
        The last full linearisation (for covariances, ``inv(H)``); at ``x`` unless the solver
        stopped on an accepted step (then at the point before it).
    """

    x: np.ndarray
    cost: float
    cost_history: tuple
    iterations: int
    accepted: int
    converged: bool
    reason: str
    mu: float
    block_history: tuple
    normal: NormalEquations


Evaluation = Union[NormalEquations, Sequence[Block]]


def _as_normal(ev: Evaluation, p: int) -> NormalEquations:
    return ev if isinstance(ev, NormalEquations) else normal_equations(ev, p)


def _finite(ne: NormalEquations) -> bool:
    H = ne.H
    finite_H = bool(np.isfinite(H).all()) if isinstance(H, np.ndarray) else H.all_finite()
    return bool(np.isfinite(ne.g).all()) and finite_H


def levenberg_marquardt(fun: Callable[[np.ndarray, bool], Evaluation], x0: np.ndarray, *,
                        retract: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                        options: LMOptions | None = None,
                        linear_solve: Callable[[NormalEquations, np.ndarray], np.ndarray] | None = None) -> LMResult:
    """Minimise ``sum of blocks`` by Levenberg-Marquardt with analytic Jacobians.

    One loop: test the point (:func:`_stop_at_point`), solve a damped step
    (:func:`_damped_step`), test its predicted decrease (:func:`_small_decrease`), evaluate the
    trial point, then accept it (less damping, :func:`_stop_after_accept`) or reject it (more).

    Parameters
    ----------
    fun : callable ``fun(x, jacobian) -> NormalEquations or sequence of blocks``
        With ``jacobian=False`` only the cost is needed (blocks may have ``J=None``); the
        solver asks for the Jacobian only at accepted points, so ``fun`` may cache work shared
        by the two calls at one ``x``.
    x0 : (p,) float
        Start.
    retract : callable ``(x, dx) -> x`` or None
        How a step is applied (a rotation is composed, not added); ``x + dx`` when None.
    options : LMOptions or None
    linear_solve : callable ``(normal, damping) -> dx`` or None
        Solves ``(H + diag(damping)) dx = -g`` at the current point (``normal.H`` may then be a
        :class:`StructuredMatrix`) for this step's damping ``mu D (p,)``, raising
        ``numpy.linalg.LinAlgError`` when the damped matrix is not positive definite (the step
        is retried with more damping). None: a dense Cholesky of ``H + mu diag(D)``.

    Returns
    -------
    LMResult
    """
    opt = options or LMOptions()
    retract = retract or (lambda x, dx: x + dx)
    x = np.array(x0, dtype=np.float64).ravel()
    p = x.size
    ne = _as_normal(fun(x, True), p)
    hist, bhist = [ne.cost], [dict(ne.block_costs)]
    mu, nu, it, acc = opt.mu0, 2.0, 0, 0
    if not (np.isfinite(ne.cost) and _finite(ne)):
        return LMResult(x, ne.cost, tuple(hist), 0, 0, False, "not_finite", mu, tuple(bhist), ne)
    while True:
        cost, d = ne.cost, np.clip(ne.H.diagonal(), 0.0, None)
        col = np.sqrt(d)
        reason = _stop_at_point(ne, col, it, opt)
        if reason is not None:
            break
        it += 1
        try:
            dx, prered = _damped_step(ne, mu, _damping_diagonal(d, opt.damping), linear_solve)
        except np.linalg.LinAlgError:
            mu, nu = mu * nu if mu > 0 else 1e-12, nu * 2.0
            continue
        small_damping = mu <= 1.0
        noise = opt.cost_atol + 2.0 * np.sqrt(max(cost, 0.0) * opt.cost_atol)
        reason = _small_decrease(prered, cost, noise, opt) if small_damping else None
        if reason is not None:
            break
        xn = retract(x, dx)
        nen = _as_normal(fun(xn, False), p)
        actred = cost - nen.cost
        rho = actred / prered if prered > 0 else -1.0
        if np.isfinite(nen.cost) and rho > 0:
            acc += 1
            reason = _stop_after_accept(nen.cost, max(actred, prered) if small_damping else None, cost, noise, opt,
                                        step_small=np.linalg.norm(col * dx) <= opt.xtol * np.linalg.norm(col * x))
            x, mu, nu = xn, mu * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 2.0
            hist.append(nen.cost)
            bhist.append(dict(nen.block_costs))
            if reason is None:
                ne = _as_normal(fun(x, True), p)
                reason = None if _finite(ne) else "not_finite"
        else:
            reason = _stop_after_reject(actred, prered, noise, mu)
            if reason is None:
                mu, nu = (mu if mu > 0 else 1e-12) * nu, nu * 2.0
        if reason is not None:
            break
    converged = reason in ("cost_atol", "noise_floor", "ftol", "xtol", "gtol")
    return LMResult(x, hist[-1], tuple(hist), it, acc, converged, reason, mu, tuple(bhist), ne)


def _stop_at_point(ne: NormalEquations, col: np.ndarray, it: int, opt: LMOptions) -> str | None:
    """Why the solver stops at the current point before trying a step, or None.

    Parameters
    ----------
    ne : NormalEquations
        At the current point (with ``g`` and ``H``).
    col : (p,) float
        ``sqrt(diag H)`` (0 for a column without curvature), the scale of each parameter.
    it : int
        Steps tried so far.
    opt : LMOptions

    Returns
    -------
    str or None
        ``"cost_atol"`` (the cost is down to the rounding of the residuals), ``"gtol"`` (every
        gradient entry small against its column and the residual, and exactly 0 where the
        column is), ``"max_iter"`` (the budget is spent); None to go on.
    """
    cost, g = ne.cost, ne.g
    if cost <= opt.cost_atol:
        return "cost_atol"
    live = col > 0
    if np.all(np.abs(g[live]) <= opt.gtol * col[live] * np.sqrt(2.0 * cost)) and np.all(g[~live] == 0):
        return "gtol"
    if it >= opt.max_iter:
        return "max_iter"
    return None


def _damping_diagonal(d: np.ndarray, damping: str) -> np.ndarray:
    """The damping's scale ``D (p,)`` from ``d = diag H`` (clipped at 0).

    ``"marquardt"``: ``d`` itself, floored at ``1e-12 max(d)`` so that a column without
    curvature is still damped; ``"levenberg"``: ``max(d)`` for every parameter.
    """
    dmax = float(d.max()) if d.size else 0.0
    return np.maximum(d, 1e-12 * dmax + 1e-300) if damping == "marquardt" else np.full(d.size, dmax + 1e-300)


def _damped_step(ne: NormalEquations, mu: float, D: np.ndarray,
                 linear_solve: Callable[[NormalEquations, np.ndarray], np.ndarray] | None) -> tuple[np.ndarray, float]:
    """The step solving ``(H + mu diag(D)) dx = -g``, and the decrease the model predicts for it.

    Parameters
    ----------
    ne : NormalEquations
        At the current point.
    mu : float
        Damping.
    D : (p,) float
        Its scale (:func:`_damping_diagonal`).
    linear_solve : callable or None
        As :func:`levenberg_marquardt`'s; None: a dense Cholesky of the damped ``H``.

    Returns
    -------
    dx : (p,) float64
    predicted : float
        ``-(g . dx + 1/2 dx . H dx)``, the decrease of the quadratic model (cost units).

    Raises
    ------
    numpy.linalg.LinAlgError
        The damped matrix is not positive definite.
    """
    if linear_solve is not None:
        dx = linear_solve(ne, mu * D)
    else:
        from scipy.linalg import cho_factor, cho_solve

        dx = -cho_solve(cho_factor(ne.H + mu * np.diag(D), check_finite=False), ne.g, check_finite=False)
    return dx, -float(ne.g @ dx + 0.5 * dx @ (ne.H @ dx))


def _small_decrease(decrease: float, cost: float, noise: float, opt: LMOptions) -> str | None:
    """``"ftol"`` when a cost decrease is below ``ftol * cost``, ``"noise_floor"`` when it is below
    that only by the noise of the cost (``LMOptions.cost_atol``), else None.

    Asked only of steps with little damping (``mu <= 1``): a heavily damped step is short
    because of the damping, and says nothing about the minimum.
    """
    if decrease <= opt.ftol * cost + noise:
        return "ftol" if decrease <= opt.ftol * cost else "noise_floor"
    return None


def _stop_after_accept(new_cost: float, decrease: float | None, cost: float, noise: float, opt: LMOptions, *,
                       step_small: bool) -> str | None:
    """Why the solver stops after accepting a step, or None.

    Parameters
    ----------
    new_cost : float
        Cost at the accepted point.
    decrease : float or None
        The larger of the actual and the predicted decrease (None for a step with much damping,
        which the decrease test skips, :func:`_small_decrease`).
    cost, noise : float
        Cost before the step and its noise (``LMOptions.cost_atol``).
    opt : LMOptions
    step_small : bool
        The step passed the ``xtol`` test.

    Returns
    -------
    str or None
        ``"cost_atol"``, ``"ftol"`` / ``"noise_floor"``, ``"xtol"``, in this order; None to go on.
    """
    if new_cost <= opt.cost_atol:
        return "cost_atol"
    reason = None if decrease is None else _small_decrease(decrease, cost, noise, opt)
    if reason is not None:
        return reason
    return "xtol" if step_small else None


def _stop_after_reject(actred: float, prered: float, noise: float, mu: float) -> str | None:
    """Why the solver stops after rejecting a step, or None (then the damping grows).

    ``"noise_floor"`` when the step's actual and predicted effects are below what the cost can
    resolve (``noise``, from ``LMOptions.cost_atol``); ``"no_progress"`` when the damping has
    grown past ``1e30`` without an accepted step.
    """
    if abs(actred) <= noise and prered <= 4.0 * noise:
        return "noise_floor"
    if mu > 1e30:
        return "no_progress"
    return None
