"""Projection of a mesh onto the bilinear model: best ``alpha, beta`` by alternating least squares.

Objective (the data and prior terms of paper eq. 4, without the rigid pose)::

    |S(alpha, beta) - V|^2 + lam_id (alpha - mu_a)^T Q_a (alpha - mu_a)
                           + lam_exp (beta - mu_b)^T Q_b (beta - mu_b),   Q = diag(1 / sigma^2)

``S`` is linear in ``alpha`` at fixed ``beta`` (:meth:`BilinearModel.identity_basis`) and in
``beta`` at fixed ``alpha``, so each half-step is a Tikhonov least-squares solve and the
objective never increases. Without priors the pair is defined only up to ``(s alpha,
beta / s)``; the result is then rescaled so that ``|beta| = |mu_beta|`` (a fixed gauge).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .bilinear import BilinearModel

__all__ = ["ProjectionResult", "project", "solve_tikhonov"]


@dataclass(frozen=True, eq=False)
class ProjectionResult:
    """Result of :func:`project`.

    Attributes
    ----------
    alpha : (K_id,) float64
    beta : (K_exp,) float64
    iterations : int
        Alternating rounds performed.
    converged : bool
        True when the relative objective decrease fell below ``tol`` (or the fit is exact).
    residual_history : tuple of float
        RMS vertex distance (mm) after each round.
    per_vertex_error : (n,) float64, mm
        Distance of each (fitted) vertex to its target.
    rms_mm : float
        Final RMS vertex distance.
    objective_history : tuple of float
        Objective (mm^2, prior terms included) after each round.
    """

    alpha: np.ndarray
    beta: np.ndarray
    iterations: int
    converged: bool
    residual_history: tuple
    per_vertex_error: np.ndarray
    rms_mm: float
    objective_history: tuple = ()


def solve_tikhonov(A: np.ndarray, x: np.ndarray, lam: float, sigma: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """``argmin |A p - x|^2 + lam (p - mu)^T diag(1/sigma^2) (p - mu)``.

    Solved as one stacked least-squares problem (SVD-based ``lstsq``), which stays well posed
    when ``A`` is rank deficient and ``lam = 0`` (minimum-norm solution).

    Parameters
    ----------
    A : (r, K) float64
    x : (r,) float64
    lam : float, >= 0
    sigma : (K,) float64
        Prior standard deviations (floored at ``1e-12 * max(sigma)``).
    mu : (K,) float64

    Returns
    -------
    (K,) float64
    """
    if lam > 0:
        s = np.maximum(sigma, 1e-12 * max(float(sigma.max()), 1e-300))
        w = np.sqrt(lam) / s
        A = np.vstack([A, np.diag(w)])
        x = np.concatenate([x, w * mu])
    return np.linalg.lstsq(A, x, rcond=None)[0]


def _objective(r2: float, model, alpha, beta, lam_id, lam_exp) -> float:
    f = r2
    if lam_id > 0:
        f += lam_id * float(np.sum(((alpha - model.mu_alpha) / np.maximum(model.sigma_alpha, 1e-300)) ** 2))
    if lam_exp > 0:
        f += lam_exp * float(np.sum(((beta - model.mu_beta) / np.maximum(model.sigma_beta, 1e-300)) ** 2))
    return f


def project(
    model: BilinearModel,
    V: np.ndarray,
    *,
    lambda_id: float = 0.0,
    lambda_exp: float = 0.0,
    beta: np.ndarray | None = None,
    alpha0: np.ndarray | None = None,
    beta0: np.ndarray | None = None,
    vertices: np.ndarray | None = None,
    max_iter: int = 50,
    tol: float = 1e-10,
) -> ProjectionResult:
    """Fit ``alpha, beta`` to a mesh in model correspondence (no rigid pose).

    Parameters
    ----------
    model : BilinearModel
    V : (n, 3) float, mm
        Target vertices (``(k, 3)`` when ``vertices`` is given).
    lambda_id, lambda_exp : float, >= 0
        Prior weights of paper eq. 4 (0: no prior).
    beta : (K_exp,) float or None
        Fixed expression (then only ``alpha`` is solved, in one step).
    alpha0, beta0 : initial values (default ``mu_alpha``, ``mu_beta``).
    vertices : (k,) int64 or None
        Fit only these vertices (landmarks).
    max_iter : int
        Maximum alternating rounds.
    tol : float
        Stop when the objective decreases by less than ``tol`` relative.

    Returns
    -------
    ProjectionResult
    """
    V = np.asarray(V, dtype=np.float64)
    k = model.n_vertices if vertices is None else len(np.asarray(vertices).ravel())
    if V.shape != (k, 3):
        raise InputError("V", f"expected ({k}, 3) target vertices, got {V.shape}")
    if not np.isfinite(V).all():
        raise InputError("V", "target vertices hold NaN or infinite values")
    if lambda_id < 0 or lambda_exp < 0:
        raise InputError("lambda", "prior weights must be >= 0")
    x = V.ravel()
    fixed = beta is not None
    b0 = beta if fixed else (model.mu_beta if beta0 is None else beta0)
    b = np.array(b0, dtype=np.float64)
    a = np.array(model.mu_alpha if alpha0 is None else alpha0, dtype=np.float64)
    if b.shape != (model.exp_dims,) or a.shape != (model.id_dims,):
        raise InputError("alpha/beta", f"expected ({model.id_dims},) and ({model.exp_dims},) parameters")
    core_v = model.core_rows(vertices) if vertices is not None else None

    def basis_id(beta_):
        if core_v is None:
            return model.identity_basis(beta_)
        return np.matmul(beta_, core_v).T

    def basis_exp(alpha_):
        if core_v is None:
            return model.expression_basis(alpha_)
        return (alpha_ @ core_v.reshape(model.id_dims, -1)).reshape(model.exp_dims, -1).T

    res_hist, obj_hist = [], []
    converged = False
    it = 0
    scale_x = max(float(x @ x), 1e-300)
    for it in range(1, max_iter + 1):
        a = solve_tikhonov(basis_id(b), x, lambda_id, model.sigma_alpha, model.mu_alpha)
        if not fixed:
            Bm = basis_exp(a)
            b = solve_tikhonov(Bm, x, lambda_exp, model.sigma_beta, model.mu_beta)
            r = Bm @ b - x
        else:
            r = basis_id(b) @ a - x
        r2 = float(r @ r)
        obj = _objective(r2, model, a, b, lambda_id, 0.0 if fixed else lambda_exp)
        res_hist.append(float(np.sqrt(r2 / k)))
        obj_hist.append(obj)
        if fixed or r2 <= 1e-24 * scale_x:
            converged = True
            break
        if len(obj_hist) > 1 and obj_hist[-2] - obj <= tol * max(obj_hist[-2], 1e-300):
            converged = True
            break
    if not fixed and lambda_id == 0 and lambda_exp == 0:
        nb, nm = np.linalg.norm(b), np.linalg.norm(model.mu_beta)
        if nb > 0 and nm > 0:
            a, b = a * (nb / nm), b * (nm / nb)
    S = model.synthesize(a, b, vertices=vertices)
    err = np.linalg.norm(S - V, axis=1)
    return ProjectionResult(alpha=a, beta=b, iterations=it, converged=converged,
                            residual_history=tuple(res_hist), per_vertex_error=err,
                            rms_mm=float(np.sqrt(np.mean(err ** 2))), objective_history=tuple(obj_hist))
