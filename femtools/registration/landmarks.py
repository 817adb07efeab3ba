"""Step 1 of the registration (paper II-B, eq. 4-5): rigid pose and identity from landmarks.

Minimises over rotation ``R``, translation ``t``, (optionally) scale ``s`` and identity ``alpha``,
with the expression fixed at its mean ``mu_beta``::

    E = sum_i |s R x_i(alpha) + t - v_i|^2 + lambda (alpha - mu_alpha)^T Q (alpha - mu_alpha),
    x(alpha) = C_r x2 alpha x3 mu_beta,   Q = diag(1 / sigma_alpha^2)

by block-coordinate descent: at fixed ``alpha`` the pose is a closed-form Umeyama problem; at
fixed pose the targets are mapped into the model frame, ``y_i = R^T (v_i - t) / s``, and
``alpha`` is one Tikhonov least-squares solve. The energy is measured in the model frame (mm),

    E = sum_i |x_i(alpha) - y_i|^2 + lambda (alpha - mu)^T Q (alpha - mu)

which equals eq. (4) when ``s = 1`` and keeps ``lambda`` in mm^2 whatever the donor's units
(fitting in the donor frame would weigh the prior 10^6 times more for a donor in metres). The
pose block is then the Umeyama fit from the donor landmarks to the model's, inverted. Each
half-step minimises ``E`` exactly over its block, so ``E`` never increases (the paper used
gradient descent). With ``scale`` the valley along ``(s, |alpha|)`` is flat (the shape is linear
in ``alpha``), so convergence takes hundreds of cheap rounds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, OptionsError
from ..geometry.stats import distance_stats
from ..options import Range
from ..solvers.rigid import umeyama
from .results import StepResult

__all__ = ["LandmarkFitOptions", "fit_landmarks", "prior_energy"]


@dataclass(frozen=True, kw_only=True)
class LandmarkFitOptions:
    """Options of :func:`fit_landmarks` (registration step 1)."""

    lambda_id: float = field(default=1.0, metadata={
        "help": "prior weight lambda of eq. (4), mm^2 per squared standard deviation of alpha "
                "(the paper gives no value; 1.0 keeps 26 landmarks from over-fitting 50 identity weights)", "range": Range(min=0)})
    max_iter: int = field(default=1000, metadata={"help": "maximum alternating (pose, identity) rounds", "range": Range(min=1)})
    tol: float = field(default=1e-8, metadata={
        "help": "stop when the energy falls by less than this fraction in one round", "range": Range(min=0)})
    scale: bool = field(default=False, metadata={
        "help": "also estimate a uniform scale (a donor in other units, e.g. metres): scale and identity size "
                "trade off and the prior settles the split, so use it to bring units in, not to measure heads"})
    max_unit_ratio: float = field(default=3.0, metadata={
        "help": "without --scale, fail when the landmark sets differ in size by more than this "
                "factor (a donor in other units)", "range": Range(gt=1)})

    def __post_init__(self):
        if not (np.isfinite(self.lambda_id) and self.lambda_id >= 0):
            raise OptionsError(f"lambda_id must be a finite value >= 0, got {self.lambda_id}")
        if int(self.max_iter) < 1:
            raise OptionsError(f"max_iter must be >= 1, got {self.max_iter}")
        if not (self.tol >= 0):
            raise OptionsError(f"tol must be >= 0, got {self.tol}")
        if not (self.max_unit_ratio > 1):
            raise OptionsError(f"max_unit_ratio must be > 1, got {self.max_unit_ratio}")


def prior_energy(model, alpha: np.ndarray, lam: float) -> float:
    """``lam (alpha - mu)^T Q (alpha - mu)`` with ``Q = diag(1 / sigma_alpha^2)``, mm^2."""
    if lam == 0:
        return 0.0
    z = (np.asarray(alpha) - model.mu_alpha) / np.maximum(model.sigma_alpha, 1e-300)
    return float(lam * (z @ z))


def check_landmarks(model, model_idx, donor_points, *, model_name: str, donor_name: str):
    """Validate landmark indices and positions; returns ``(idx (k,) int64, points (k, 3) float64)``."""
    idx = np.asarray(model_idx)
    if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
        raise InputError(model_name, f"expected a non-empty (k,) integer array of vertex indices, got "
                                     f"{idx.dtype} shape {idx.shape}")
    idx = idx.astype(np.int64)
    bad = np.flatnonzero((idx < 0) | (idx >= model.n_vertices))
    if bad.size:
        raise InputError(model_name, f"{bad.size} landmark index(es) outside [0, {model.n_vertices}) "
                                     f"of the model, first: entry {bad[0]} = {idx[bad[0]]}")
    P = np.asarray(donor_points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(donor_name, f"expected (k, 3) landmark positions, got shape {P.shape}")
    if P.shape[0] != idx.size:
        raise InputError(donor_name, f"{P.shape[0]} donor landmarks but {idx.size} model landmarks "
                                     f"({model_name}); the two files must list the same landmarks")
    if not np.isfinite(P).all():
        raise InputError(donor_name, "landmark positions hold NaN or infinite values")
    if idx.size < 3:
        raise InputError(donor_name, f"need at least 3 landmarks for a rigid fit, got {idx.size}")
    return idx, P


def _unit_check(X: np.ndarray, P: np.ndarray, options: LandmarkFitOptions, donor_name: str):
    """Detect a donor in other units: the RMS radius of the landmark sets differs by a large factor."""
    rx = float(np.sqrt(((X - X.mean(0)) ** 2).sum(1).mean()))
    rp = float(np.sqrt(((P - P.mean(0)) ** 2).sum(1).mean()))
    ratio = rp / max(rx, 1e-300)
    if not options.scale and not (1 / options.max_unit_ratio <= ratio <= options.max_unit_ratio):
        raise InputError(donor_name, f"landmarks are {ratio:.4g} times the size of the model's: the donor "
                                     f"seems to be in other units (the model is in mm); convert it or "
                                     f"enable scale estimation")
    return ratio


def fit_landmarks(model, model_idx, donor_points, options: LandmarkFitOptions | None = None, *,
                  query=None, model_name: str = "model landmarks",
                  donor_name: str = "donor landmarks") -> StepResult:
    """Registration step 1: fit pose and identity to corresponding 3-D landmarks (eq. 4).

    Parameters
    ----------
    model : femtools.model.BilinearModel
    model_idx : (k,) int64
        Model vertex index of each landmark (any count ``k >= 3``; the paper uses 26).
    donor_points : (k, 3) float64, mm
        The donor's landmark positions, in the same order.
    options : LandmarkFitOptions or None
    query : SurfaceQuery or None
        The donor surface; when given, ``per_vertex_distance_mm`` is every posed vertex's
        distance to it (the Fig. 2 heat map), else the landmark residual at landmark vertices
        and NaN elsewhere.
    model_name, donor_name : str
        The landmark files (or arrays), named in error messages.

    Returns
    -------
    StepResult
        ``V`` is the whole model mesh at ``(alpha, mu_beta)`` posed by ``(R, t, s)``, the start
        of step 2. ``stats`` holds the landmark residual statistics (``landmark_*``), the unit
        ratio, the timing and, with ``query``, the surface-distance statistics.

    Raises
    ------
    InputError
        Index out of range, count mismatch, NaN, fewer than 3 landmarks, collinear landmarks, or
        a donor in other units without ``options.scale``.
    """
    options = options or LandmarkFitOptions()
    t0 = time.perf_counter()
    idx, P = check_landmarks(model, model_idx, donor_points, model_name=model_name, donor_name=donor_name)
    beta = np.array(model.mu_beta, dtype=np.float64)
    A = model.identity_basis(beta, vertices=idx)  # (3k, K_id)
    alpha = np.array(model.mu_alpha, dtype=np.float64)
    X = (A @ alpha).reshape(-1, 3)
    ratio = _unit_check(X, P, options, donor_name)

    from ..model.projection import solve_tikhonov

    def pose(X_):
        # Fitted from donor to model: the energy lives in the model frame (mm), see module doc.
        try:
            return umeyama(P, X_, scale=options.scale).inverse()
        except InputError as e:
            raise InputError(donor_name, f"landmark fit: {e.problem}") from None

    T = pose(X)
    energies: list[float] = []
    converged = False
    it = 0
    for it in range(1, options.max_iter + 1):
        Y = T.inverse().apply(P)  # targets in the model frame
        alpha = solve_tikhonov(A, Y.ravel(), options.lambda_id, model.sigma_alpha, model.mu_alpha)
        X = (A @ alpha).reshape(-1, 3)
        T = pose(X)
        r = X - T.inverse().apply(P)
        energies.append(float((r * r).sum()) + prior_energy(model, alpha, options.lambda_id))
        if len(energies) > 1 and energies[-2] - energies[-1] <= options.tol * max(energies[-2], 1e-300):
            converged = True
            break
    res = np.linalg.norm(T.apply(X) - P, axis=1)  # in donor units, for the report

    V = T.apply(model.synthesize(alpha, beta))
    stats = {f"landmark_{k}": v for k, v in distance_stats(res).items()}
    stats.update({"n_landmarks": int(idx.size), "unit_ratio": ratio, "lambda_id": float(options.lambda_id),
                  "seconds": time.perf_counter() - t0})
    if query is not None:
        d = query.closest_points(V).distance
        stats.update(distance_stats(d))
    else:
        d = np.full(model.n_vertices, np.nan)
        # Landmark indices may repeat; the last residual wins, which is as good as any.
        d[idx] = res
        stats.update(distance_stats(res))
    stats["seconds"] = time.perf_counter() - t0
    return StepResult(V=V, R=T.R, t=T.t, s=T.s, alpha=alpha, beta=beta, iterations=it,
                      converged=converged, energy_history=tuple(energies),
                      per_vertex_distance_mm=np.asarray(d, dtype=np.float64), stats=stats,
                      name="landmarks")
