"""Many projections onto one model: the core reduced once to its own span (a solver object).

:func:`~femtools.model.projection.project` passes over the 172 MB float32 core two or three times
per Levenberg-Marquardt step. For many meshes of one model, :class:`Projector` pays once for an
exact reduction instead. The ``K = K_id K_exp`` columns ``C_ij`` of the flattened core span an
``r <= K`` dimensional subspace of the ``3n`` coordinates; with the eigen-decomposition of their
float64 Gram matrix ``C C^T = U diag(w) U^T``, ``Q = C^T U diag(w)^(-1/2)`` is an orthonormal
basis of that span and every ``C_ij`` has the coordinates ``G = U diag(w)^(1/2)`` in it. Since a
synthesis ``S`` lies in the span,

    |S(alpha, beta) - x|^2 = |G x2 alpha x3 beta - Q^T x|^2 + (|x|^2 - |Q^T x|^2),

the same objective up to a constant, with an ``r``-dimensional core (6 MB for 50 x 25). ``Q`` is
never formed: ``Q^T x = diag(w)^(-1/2) U^T (C x)`` is one pass over the core per target. The fit
then runs the unchanged :func:`project` machinery on ``G``; errors are measured on the full
model. Directions with ``w < rtol * max(w)`` are dropped (they cannot be fitted to float32
precision anyway).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..errors import InputError
from .bilinear import BilinearModel

__all__ = ["Projector"]


class _ReducedModel:
    """The attributes :class:`~femtools.model.projection.ProjectionProblem` reads, on ``G``."""

    def __init__(self, model: BilinearModel, G: np.ndarray):
        self.core = G
        self.id_dims, self.exp_dims = model.id_dims, model.exp_dims
        self.n_vertices = G.shape[2] // 3
        self.mu_alpha, self.sigma_alpha = model.mu_alpha, model.sigma_alpha
        self.mu_beta, self.sigma_beta = model.mu_beta, model.sigma_beta


class Projector:
    """Project many meshes onto one model: set-up once (about a second), then fast fits.

    Parameters
    ----------
    model : BilinearModel
    rtol : float
        Eigenvalues of the core's Gram matrix below ``rtol * max`` are dropped.

    Notes
    -----
    Fits the whole mesh without a rigid pose (``vertices`` and ``rigid`` are
    :func:`~femtools.model.projection.project`'s). The input must be in the model's vertex order
    and already rigidly aligned to the model, as for ``project``.
    """

    def __init__(self, model: BilinearModel, *, rtol: float = 1e-10):
        t0 = time.perf_counter()
        K1, K2, m = model.core.shape
        self.model = model
        self._C = np.asarray(model.core).reshape(K1 * K2, m)
        Cd = self._C.astype(np.float64)
        w, U = np.linalg.eigh(Cd @ Cd.T)
        del Cd
        keep = w > rtol * float(w.max())
        w, U = w[keep], U[:, keep]
        r = int(keep.sum())
        pad = (-r) % 3  # the problem keeps coordinates as (k, 3) rows
        G = np.zeros((K1 * K2, r + pad))
        G[:, :r] = U * np.sqrt(w)
        self._to_span = (U / np.sqrt(w)).T  # (r, K): Q^T x = to_span @ (C x)
        self._reduced = _ReducedModel(model, G.reshape(K1, K2, r + pad))
        self.rank = r
        self.setup_seconds = time.perf_counter() - t0

    def project(self, V: np.ndarray, *, lambda_id: float = 0.0, lambda_exp: float = 0.0, beta=None, alpha0=None,
                beta0=None, max_iter: int = 50, tol: float = 1e-10):
        """Best ``alpha, beta`` for ``V (n, 3)`` mm; the optimum of ``project(model, V, ...)``, up to
        rounding and the solvers' tolerance (the reduced core sums its products in another order).

        Returns
        -------
        ProjectionResult
            ``per_vertex_error`` and ``rms_mm`` measured on the full model; the histories are
            of the full objective (the constant out-of-span part added).

        Warns
        -----
        ProjectionWarning
            When the solver stops without converging.
        """
        from .projection import project

        t0 = time.perf_counter()
        V = np.asarray(V, dtype=np.float64)
        n = self.model.n_vertices
        if V.shape != (n, 3):
            raise InputError("V", f"expected ({n}, 3) target vertices, got {V.shape}")
        if not np.isfinite(V).all():
            raise InputError("V", "target vertices hold NaN or infinite values")
        x = V.ravel()
        y = np.zeros(3 * self._reduced.n_vertices)
        y[:self.rank] = self._to_span @ (self._C @ x.astype(self._C.dtype)).astype(np.float64)
        res = project(self._reduced, y.reshape(-1, 3), lambda_id=lambda_id, lambda_exp=lambda_exp, beta=beta,
                      alpha0=alpha0, beta0=beta0, max_iter=max_iter, tol=tol)
        err = np.linalg.norm(self.model.synthesize(res.alpha, res.beta) - V, axis=1)
        k = self._reduced.n_vertices
        # the out-of-span constant |x|^2 - |Q^T x|^2, from the full residual at the solution: in
        # float32 the difference of the two large norms would lose it to cancellation
        perp2 = max(float(err @ err) - res.residual_history[-1] ** 2 * k, 0.0) if res.residual_history else 0.0
        hist = tuple(float(np.sqrt((h * h * k + perp2) / n)) for h in res.residual_history)
        return dataclasses.replace(res, per_vertex_error=err, rms_mm=float(np.sqrt(np.mean(err ** 2))),
                                   residual_history=hist,
                                   objective_history=tuple(o + perp2 for o in res.objective_history),
                                   seconds=time.perf_counter() - t0)
