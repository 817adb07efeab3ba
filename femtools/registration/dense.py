"""Step 2 of the registration (paper II-B): parametric fit on dense closest-point pairs.

The objective of eq. (4) with the landmark set replaced by dense pairs: every eligible model
vertex ``x_j(alpha, beta)`` (posed by ``s R x + t``) is paired with its closest point ``q_j`` on
the donor surface (Open3D BVH, :class:`SurfaceQuery`); pairs farther than a distance threshold
or whose normals differ by more than an angle are rejected (3 mm in the paper). Correspondences
and parameters are updated in turn, ICP-fashion, until the energy stops falling.

Per round, with the pairs fixed, a few block-coordinate sweeps:

* pose: point-to-point is the closed-form Umeyama rotation/translation; point-to-plane is one
  linearised (small-angle) Gauss-Newton step on ``sum (n_j . (s R x_j + t - q_j))^2``. The scale
  ``s`` stays at step 1's value (it fixes the units; the dense fit does not revisit it).
* identity (and expression if free): with the pose fixed the residual is linear in ``alpha``
  (``beta``); in the model frame ``|s R x + t - q|^2 = s^2 |x - R^T (q - t) / s|^2``, so one
  Tikhonov least-squares solve (point-to-plane rows are ``(R^T n_j)^T A_j``). As in step 1 the
  energy is measured in the model frame (data divided by ``s^2``), keeping ``lambda`` in mm^2.

Distance schedule: a coarse step 1 leaves many vertices beyond 3 mm, so the first rounds use a
looser threshold ``max(max_distance_mm, schedule_factor * median step-1 distance)``, multiplied
by ``schedule_shrink`` each round down to ``max_distance_mm``; convergence is only tested at
the final threshold. Boundary vertices of the model (outer rim, eye and mouth holes) and
``boundary_rings`` rings around them never form pairs: the donor is a disc without holes, so
they would pair with the closed lids and lips or the donor's rim.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, OptionsError
from ..geometry.masks import eligible_vertices
from ..geometry.stats import distance_stats
from ..geometry.surface import SurfaceQuery, reject_pairs, vertex_normals
from .landmarks import prior_energy
from .results import StepResult
from .rigid import RigidTransform, umeyama

__all__ = ["DenseFitOptions", "fit_dense"]


@dataclass(frozen=True, kw_only=True)
class DenseFitOptions:
    """Options of :func:`fit_dense` (registration step 2)."""

    max_distance_mm: float = field(default=3.0, metadata={
        "help": "final pair rejection distance in mm (paper: 3 mm)"})
    max_normal_angle_deg: float = field(default=45.0, metadata={
        "help": "reject pairs whose normals differ by more than this angle in degrees (<= 0: no test)"})
    lambda_id: float = field(default=1.0, metadata={
        "help": "identity prior weight lambda of eq. (4), mm^2 per squared standard deviation"})
    lambda_exp: float = field(default=1.0, metadata={
        "help": "expression prior weight (used with free_expression)"})
    point_to_plane: bool = field(default=True, metadata={
        "help": "minimise point-to-plane instead of point-to-point distances"})
    free_expression: bool = field(default=False, metadata={
        "help": "also fit the expression weights beta (else fixed at mu_beta as in eq. 4)"})
    max_iter: int = field(default=30, metadata={"help": "maximum correspondence rounds"})
    inner_iter: int = field(default=2, metadata={
        "help": "pose / shape sweeps per correspondence round"})
    tol: float = field(default=1e-3, metadata={
        "help": "stop when the energy falls by less than this fraction in one round"})
    min_pairs: int = field(default=100, metadata={
        "help": "fail when fewer pairs survive rejection (no overlap with the donor)"})
    stride: int = field(default=1, metadata={
        "help": "use every stride-th eligible model vertex (1: all)"})
    boundary_rings: int = field(default=1, metadata={
        "help": "also exclude this many vertex rings around the model's boundary loops"})
    schedule_factor: float = field(default=3.0, metadata={
        "help": "first-round threshold = max(max_distance_mm, factor x median step-1 distance)"})
    schedule_shrink: float = field(default=0.7, metadata={
        "help": "threshold multiplier per round until max_distance_mm is reached"})

    def __post_init__(self):
        positive = ("max_distance_mm", "schedule_factor")
        for name in positive:
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise OptionsError(f"{name} must be > 0, got {v}")
        for name in ("lambda_id", "lambda_exp", "tol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise OptionsError(f"{name} must be >= 0, got {v}")
        if not (0 < self.schedule_shrink < 1):
            raise OptionsError(f"schedule_shrink must be in (0, 1), got {self.schedule_shrink}")
        if self.max_normal_angle_deg > 180:
            raise OptionsError(f"max_normal_angle_deg must be <= 180, got {self.max_normal_angle_deg}")
        for name, lo in (("max_iter", 1), ("inner_iter", 1), ("min_pairs", 3), ("stride", 1),
                         ("boundary_rings", 0)):
            if int(getattr(self, name)) < lo:
                raise OptionsError(f"{name} must be >= {lo}, got {getattr(self, name)}")


def _rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: the rotation by angle ``|w|`` about ``w``."""
    theta = float(np.linalg.norm(w))
    if theta < 1e-15:
        return np.eye(3)
    k = w / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * (K @ K)


def _plane_pose_step(T: RigidTransform, X: np.ndarray, Q: np.ndarray, N: np.ndarray) -> RigidTransform:
    """One linearised point-to-plane step: minimise ``sum (n . (exp(w) y + dt - q))^2``, ``y = T(x)``."""
    Y = T.apply(X)
    c = Y.mean(axis=0)  # rotate about the centroid: better conditioned than about the origin
    Yc = Y - c
    J = np.hstack([np.cross(Yc, N), N])  # d/dw (n . (w x y)) = (y x n) . w
    r = np.einsum("ij,ij->i", N, Y - Q)
    delta, *_ = np.linalg.lstsq(J, -r, rcond=None)
    dR = _rotation_from_vector(delta[:3])
    step = RigidTransform(dR, c - dR @ c + delta[3:], 1.0)
    return step.compose(T)


def _energy(T, X, Q, N, point_to_plane: bool) -> float:
    r = T.apply(X) - Q
    if point_to_plane:
        return float(np.sum(np.einsum("ij,ij->i", N, r) ** 2))
    return float(np.sum(r * r))


def fit_dense(model, query: SurfaceQuery, init: StepResult, options: DenseFitOptions | None = None) -> StepResult:
    """Registration step 2: dense parametric fit of pose and identity (and expression).

    Parameters
    ----------
    model : femtools.model.BilinearModel
    query : SurfaceQuery
        The donor surface; its ``name`` is used in error messages.
    init : StepResult
        Step 1's result (``R, t, s, alpha, beta`` are used as the start).
    options : DenseFitOptions or None

    Returns
    -------
    StepResult
        ``V`` the posed model mesh at the fitted parameters; ``per_vertex_distance_mm`` every
        vertex's distance to the donor surface; ``stats`` adds ``n_pairs``, ``threshold_mm``
        and per-round ``rounds`` (threshold, pairs, RMS of the kept pairs).

    Raises
    ------
    InputError
        Naming the donor, when fewer than ``min_pairs`` pairs survive rejection ("empty overlap
        after rejection"), or when ``init`` lacks the parametric fields.
    """
    options = options or DenseFitOptions()
    t0 = time.perf_counter()
    if any(getattr(init, k) is None for k in ("R", "t", "alpha", "beta")):
        raise InputError("init", "step 2 needs a parametric start (R, t, alpha, beta), e.g. step 1's result")
    from ..model.projection import solve_tikhonov

    F = model.faces
    n = model.n_vertices
    cand = eligible_vertices(F, n, boundary_rings=options.boundary_rings, stride=options.stride)
    if cand.size < options.min_pairs:
        raise InputError(query.name, f"empty overlap after rejection: the model has only {cand.size} "
                                     f"eligible (non-boundary) vertices, need {options.min_pairs}")
    T = RigidTransform(init.R, init.t, 1.0 if init.s is None else init.s)
    alpha = np.array(init.alpha, dtype=np.float64)
    beta = np.array(init.beta, dtype=np.float64)
    A_full = model.identity_basis(beta)  # (3n, K_id), reused while beta is fixed
    angle = options.max_normal_angle_deg if options.max_normal_angle_deg > 0 else None

    X = (A_full @ alpha).reshape(n, 3)
    d0 = query.closest_points(T.apply(X[cand])).distance
    threshold = max(options.max_distance_mm, options.schedule_factor * float(np.median(d0)))

    energies, rounds = [], []
    converged = False
    best = None
    it = 0
    for it in range(1, options.max_iter + 1):
        Vp = T.apply(X)
        cp = query.closest_points(Vp[cand])
        n_model = vertex_normals(Vp, F)[cand]
        keep = reject_pairs(cp.distance, n_model, cp.normal, max_distance_mm=threshold,
                            max_normal_angle_deg=angle)
        k = int(keep.sum())
        if k < options.min_pairs:
            raise InputError(query.name, f"empty overlap after rejection: {k} of {cand.size} model vertices "
                                         f"have a donor point within {threshold:.3g} mm"
                                         + (f" and {angle:g} degrees" if angle else "")
                                         + f" (need {options.min_pairs}); is the donor aligned and in mm?")
        J = cand[keep]
        Q = np.array(cp.points[keep])
        N = np.array(cp.normal[keep])
        rows = (3 * J[:, None] + np.arange(3)).ravel()
        for _ in range(options.inner_iter):
            # pose at fixed shape
            XJ = X[J]
            if options.point_to_plane:
                T = _plane_pose_step(T, XJ, Q, N)
            else:
                Rt = umeyama(T.s * XJ, Q)
                T = RigidTransform(Rt.R, Rt.t, T.s)
            # shape at fixed pose, in the model frame
            Y = T.inverse().apply(Q)
            for block in (("alpha", "beta") if options.free_expression else ("alpha",)):
                if block == "alpha":
                    B = A_full[rows]
                    lam, sigma, mu = options.lambda_id, model.sigma_alpha, model.mu_alpha
                else:
                    B = model.expression_basis(alpha)[rows]
                    lam, sigma, mu = options.lambda_exp, model.sigma_beta, model.mu_beta
                if options.point_to_plane:
                    Nm = T.inverse().apply_vectors(N)  # R^T n
                    M = np.einsum("kd,kdp->kp", Nm, B.reshape(len(J), 3, -1))
                    p = solve_tikhonov(M, np.einsum("kd,kd->k", Nm, Y), lam, sigma, mu)
                else:
                    p = solve_tikhonov(B, Y.ravel(), lam, sigma, mu)
                if block == "alpha":
                    alpha = p
                else:
                    beta = p
                    A_full = model.identity_basis(beta)
            X = (A_full @ alpha).reshape(n, 3)
        e = _energy(T, X[J], Q, N, options.point_to_plane) / T.s ** 2 + prior_energy(model, alpha, options.lambda_id)
        if options.free_expression and options.lambda_exp > 0:
            z = (beta - model.mu_beta) / np.maximum(model.sigma_beta, 1e-300)
            e += options.lambda_exp * float(z @ z)
        energies.append(e)
        rms = float(np.sqrt(np.mean(np.sum((T.apply(X[J]) - Q) ** 2, axis=1))))
        rounds.append({"threshold_mm": threshold, "n_pairs": k, "rms_mm": rms, "energy": e})
        final = threshold <= options.max_distance_mm
        if final:
            if best is None or e < best[0]:
                best = (e, T, alpha.copy(), beta.copy(), k)
            prev = rounds[-2]["energy"] if len(rounds) > 1 and rounds[-2]["threshold_mm"] <= options.max_distance_mm else None
            if prev is not None and prev - e <= options.tol * max(prev, 1e-300):
                converged = True
                break
        threshold = max(options.max_distance_mm, threshold * options.schedule_shrink)
    if best is not None:
        # Energies at the final threshold are comparable; return the lowest (ICP may creep up).
        _, T, alpha, beta, k = best
    V = T.apply(model.synthesize(alpha, beta))
    d = query.closest_points(V).distance
    stats = distance_stats(d)
    stats.update({"n_pairs": k, "n_candidates": int(cand.size), "threshold_mm": float(options.max_distance_mm),
                  "point_to_plane": bool(options.point_to_plane),
                  "free_expression": bool(options.free_expression),
                  "eligible_mean": float(np.mean(d[cand])), "rounds": rounds,
                  "seconds": time.perf_counter() - t0})
    return StepResult(V=V, R=T.R, t=T.t, s=T.s, alpha=alpha, beta=beta, iterations=it,
                      converged=converged, energy_history=tuple(energies),
                      per_vertex_distance_mm=d, stats=stats, name="dense")
