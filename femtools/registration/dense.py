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
they would pair with the closed lids and lips or the donor's rim. Symmetrically, a model vertex
whose closest donor point lies on the donor's boundary (beyond a donor that covers less than the
model, or over a donor's hole) is rejected (``reject_boundary``), not pulled into the rim.

Landmarks (``landmark_weight``): the step-1 landmark pairs stay in the objective as
``w sum_i |s R x_i + t - v_i|^2`` beside the dense pairs, so the dense fit cannot slide the
face off its features (the closest-point pairs only see the distance to the surface).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, OptionsError
from ..geometry.masks import eligible_vertices
from ..geometry.stats import distance_stats
from ..geometry.surface import SurfaceQuery, reject_pairs, vertex_normals
from ..options import Range
from ..solvers.rigid import RigidTransform, umeyama
from .landmarks import prior_energy
from .results import StepResult

__all__ = ["DenseFitOptions", "fit_dense"]


@dataclass(frozen=True, kw_only=True)
class DenseFitOptions:
    """Options of :func:`fit_dense` (registration step 2)."""

    max_distance_mm: float = field(default=3.0, metadata={
        "help": "final pair rejection distance in mm (paper: 3 mm)", "range": Range(gt=0)})
    max_normal_angle_deg: float = field(default=45.0, metadata={
        "help": "reject pairs whose normals differ by more than this angle in degrees (<= 0: no test)", "range": Range(max=180)})
    lambda_id: float = field(default=1.0, metadata={
        "help": "identity prior weight lambda of eq. (4), mm^2 per squared standard deviation", "range": Range(min=0)})
    lambda_exp: float = field(default=1.0, metadata={
        "help": "expression prior weight (used with free_expression)", "range": Range(min=0)})
    point_to_plane: bool = field(default=True, metadata={
        "help": "minimise point-to-plane instead of point-to-point distances"})
    free_expression: bool = field(default=False, metadata={
        "help": "also fit the expression weights beta (else fixed at mu_beta as in eq. 4)"})
    max_iter: int = field(default=30, metadata={"help": "maximum correspondence rounds", "range": Range(min=1)})
    inner_iter: int = field(default=2, metadata={
        "help": "pose / shape sweeps per correspondence round", "range": Range(min=1)})
    tol: float = field(default=1e-3, metadata={
        "help": "stop when the energy falls by less than this fraction in one round", "range": Range(min=0)})
    min_pairs: int = field(default=100, metadata={
        "help": "fail when fewer pairs survive rejection (no overlap with the donor)", "range": Range(min=3)})
    stride: int = field(default=1, metadata={
        "help": "use every stride-th eligible model vertex (1: all)", "range": Range(min=1)})
    boundary_rings: int = field(default=1, metadata={
        "help": "also exclude this many vertex rings around the model's boundary loops", "range": Range(min=0)})
    schedule_factor: float = field(default=3.0, metadata={
        "help": "first-round threshold = max(max_distance_mm, factor x median step-1 distance)", "range": Range(gt=0)})
    schedule_shrink: float = field(default=0.7, metadata={
        "help": "threshold multiplier per round until max_distance_mm is reached", "range": Range(gt=0, lt=1)})
    landmark_weight: float = field(default=10.0, metadata={
        "help": "weight of each landmark pair relative to one dense pair (0: dense pairs only, as in the paper)", "range": Range(min=0)})
    reject_boundary: bool = field(default=True, metadata={
        "help": "reject pairs whose closest donor point lies on the donor's boundary (rim, holes)"})

    def __post_init__(self):
        positive = ("max_distance_mm", "schedule_factor")
        for name in positive:
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise OptionsError(f"{name} must be > 0, got {v}")
        for name in ("lambda_id", "lambda_exp", "tol", "landmark_weight"):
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


def _plane_pose_step(T: RigidTransform, X: np.ndarray, Q: np.ndarray, N: np.ndarray,
                     weights: np.ndarray | None = None) -> RigidTransform:
    """One linearised point-to-plane step: minimise ``sum w (n . (exp(w) y + dt - q))^2``, ``y = T(x)``."""
    Y = T.apply(X)
    c = Y.mean(axis=0)  # rotate about the centroid: better conditioned than about the origin
    Yc = Y - c
    J = np.hstack([np.cross(Yc, N), N])  # d/dw (n . (w x y)) = (y x n) . w
    r = np.einsum("ij,ij->i", N, Y - Q)
    if weights is not None:
        sw = np.sqrt(weights)
        J, r = J * sw[:, None], r * sw
    delta = _least_squares(J, -r)
    dR = _rotation_from_vector(delta[:3])
    step = RigidTransform(dR, c - dR @ c + delta[3:], 1.0)
    return step.compose(T)


def _least_squares(J: np.ndarray, r: np.ndarray, G_extra=None, r_extra=None) -> np.ndarray:
    """``argmin |J x - r|^2`` (+ ``x^T G_extra x - 2 x^T r_extra``) by the normal equations.

    A tall, thin system (10K pairs x 6 pose or 25 shape unknowns): LAPACK's SVD least squares
    (``numpy.linalg.lstsq``) was far slower than the Cholesky factor of the small normal matrix
    (BENCHMARKS.md, "register on known truth"). Falls back to ``lstsq`` when that matrix is singular.
    """
    import scipy.linalg

    G = J.T @ J
    b = J.T @ r
    if G_extra is not None:
        G = G + G_extra
        b = b + r_extra
    try:
        return scipy.linalg.cho_solve(scipy.linalg.cho_factor(G), b)
    except np.linalg.LinAlgError:
        if G_extra is not None:
            return np.linalg.lstsq(G, b, rcond=None)[0]
        return np.linalg.lstsq(J, r, rcond=None)[0]


def _tikhonov(M: np.ndarray, y: np.ndarray, lam: float, sigma: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """``femtools.model.projection.solve_tikhonov`` (same objective) through :func:`_least_squares`."""
    if lam <= 0:
        return _least_squares(M, y)
    s = np.maximum(sigma, 1e-12 * max(float(sigma.max()), 1e-300))
    w = lam / s ** 2
    return _least_squares(M, y, np.diag(w), w * mu)


def _energy(T, X, Q, N, point_to_plane: bool) -> float:
    r = T.apply(X) - Q
    if point_to_plane:
        return float(np.sum(np.einsum("ij,ij->i", N, r) ** 2))
    return float(np.sum(r * r))


def _with_landmarks(XJ, Q, N, X_lm, P_lm, w: float):
    """Dense pairs plus each landmark as three point-to-plane rows (the axes) of weight ``w``."""
    k = len(X_lm)
    axes = np.tile(np.eye(3), (k, 1))
    weights = np.concatenate([np.ones(len(XJ)), np.full(3 * k, w)])
    return (np.vstack([XJ, np.repeat(X_lm, 3, axis=0)]), np.vstack([Q, np.repeat(P_lm, 3, axis=0)]),
            np.vstack([N, axes]), weights)


def fit_dense(model, query: SurfaceQuery, init: StepResult, options: DenseFitOptions | None = None, *,
              landmarks: tuple | None = None) -> StepResult:
    """Registration step 2: dense parametric fit of pose and identity (and expression).

    Parameters
    ----------
    model : femtools.model.BilinearModel
    query : SurfaceQuery
        The donor surface; its ``name`` is used in error messages.
    init : StepResult
        Step 1's result (``R, t, s, alpha, beta`` are used as the start).
    options : DenseFitOptions or None
    landmarks : (model_idx (k,) int64, donor_points (k, 3) float64 mm) or None
        The landmark pairs, kept in the objective with ``options.landmark_weight``.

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
    w_lm = float(options.landmark_weight) if landmarks is not None else 0.0
    if w_lm:
        lm_idx = np.asarray(landmarks[0], dtype=np.int64)
        lm_pts = np.asarray(landmarks[1], dtype=np.float64)
        lm_rows = (3 * lm_idx[:, None] + np.arange(3)).ravel()
    rim = None
    if options.reject_boundary:
        from ..geometry.boundary import BoundaryTest

        rim = BoundaryTest(query.F, query.n_vertices)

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
        if rim is not None:
            keep &= ~rim.on_boundary(cp.face, cp.bary)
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
                T = _plane_pose_step(T, *(_with_landmarks(XJ, Q, N, X[lm_idx], lm_pts, w_lm) if w_lm
                                          else (XJ, Q, N)))
            else:
                Xp, Qp = (np.vstack([XJ, X[lm_idx]]), np.vstack([Q, lm_pts])) if w_lm else (XJ, Q)
                wp = np.concatenate([np.ones(len(XJ)), np.full(len(lm_idx), w_lm)]) if w_lm else None
                Rt = umeyama(T.s * Xp, Qp, weights=wp)
                T = RigidTransform(Rt.R, Rt.t, T.s)
            # shape at fixed pose, in the model frame
            Y = T.inverse().apply(Q)
            for block in (("alpha", "beta") if options.free_expression else ("alpha",)):
                if block == "alpha":
                    basis = A_full
                    lam, sigma, mu = options.lambda_id, model.sigma_alpha, model.mu_alpha
                else:
                    basis = model.expression_basis(alpha)
                    lam, sigma, mu = options.lambda_exp, model.sigma_beta, model.mu_beta
                B = basis[rows]
                if options.point_to_plane:
                    Nm = T.inverse().apply_vectors(N)  # R^T n
                    M = np.einsum("kd,kdp->kp", Nm, B.reshape(len(J), 3, -1))
                    y = np.einsum("kd,kd->k", Nm, Y)
                else:
                    M, y = B, Y.ravel()
                if w_lm:
                    # landmark rows in the model frame: |x_i - R^T (v_i - t) / s|^2, weight w
                    sw = np.sqrt(w_lm)
                    M = np.vstack([M, sw * basis[lm_rows]])
                    y = np.concatenate([y, sw * T.inverse().apply(lm_pts).ravel()])
                p = _tikhonov(M, y, lam, sigma, mu)
                if block == "alpha":
                    alpha = p
                else:
                    beta = p
                    A_full = model.identity_basis(beta)
            X = (A_full @ alpha).reshape(n, 3)
        e = _energy(T, X[J], Q, N, options.point_to_plane) / T.s ** 2 + prior_energy(model, alpha, options.lambda_id)
        if w_lm:
            e += w_lm * float(np.sum((T.apply(X[lm_idx]) - lm_pts) ** 2)) / T.s ** 2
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
                  "landmark_weight": w_lm, "reject_boundary": bool(options.reject_boundary),
                  "eligible_mean": float(np.mean(d[cand])), "rounds": rounds,
                  "seconds": time.perf_counter() - t0})
    return StepResult(V=V, R=T.R, t=T.t, s=T.s, alpha=alpha, beta=beta, iterations=it,
                      converged=converged, energy_history=tuple(energies),
                      per_vertex_distance_mm=d, stats=stats, name="dense")
