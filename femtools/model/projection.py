"""Projection of a mesh onto the bilinear model: best ``alpha, beta`` (optionally a rigid pose) by a
joint Levenberg-Marquardt with analytic Jacobians (:mod:`femtools.solvers.lm`).

Objective (the data and prior terms of paper eq. 4)::

    |S(alpha, beta) - x|^2 + lam_id |(alpha - mu_a) / sigma_a|^2 + lam_exp |(beta - mu_b) / sigma_b|^2

with ``x = V``: **the input must be in the model's vertex order and already rigidly aligned** to
the model. With ``rigid=True``, ``x = R^T (V - t)`` (so ``V ~ R S + t``) and the pose is estimated
jointly. Every term is a least-squares residual block: the data residual ``S - x`` with
``dS/dalpha = C x3 beta``, ``dS/dbeta = C x2 alpha`` (float32 contractions of the core: one per
trial step, two per accepted step), the priors as ``sqrt(lam) (p - mu) / sigma``.

Start: the prior means ``(mu_alpha, mu_beta)`` (with ``rigid=True`` and a Umeyama alignment of
the mean face to ``V``), then LM on all unknowns together. On faces drawn from the priors of the
synthetic default model, LM from the means reaches the float32 floor in a few steps on every
face, while a start by one linear solve for ``alpha`` (at ``mu_beta``) and then ``beta`` lands in
a spurious basin on many of them, where the old alternating scheme stalls too (BENCHMARKS.md,
"project").

Gauge: without priors the pair is defined only up to ``(s alpha, beta / s)``. The start is
rescaled so that ``u . beta = |mu_beta|`` (``u = mu_beta / |mu_beta|``), and a gauge residual
``w (u . beta - |mu_beta|)`` removes the flat direction during the solve; it is zero along the
solution's orbit, so it does not change the fitted shape. The result is then rescaled so that
``|beta| = |mu_beta|`` (the documented gauge). With a prior (either ``lambda > 0``) there is no
gauge term and no rescaling. The default prior weights stay 0 (a pure shape fit).
"""

from __future__ import annotations

import time
import warnings
import weakref
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..geometry.rotations import inverse_pose_jacobian, matrix_rotvec, retract_rotvec, rotvec_matrix
from ..model.bilinear import bilinear_jacobians
from ..solvers.lm import GramBlock, LMOptions, ResidualBlock, levenberg_marquardt, normal_equations, prior_block
from .bilinear import BilinearModel

__all__ = ["ProjectionResult", "ProjectionWarning", "ProjectionProblem", "project", "solve_tikhonov"]


class ProjectionWarning(UserWarning):
    """:func:`project` stopped before converging (the result is still returned)."""


@dataclass(frozen=True, eq=False)
class ProjectionResult:
    """Result of :func:`project`.

    Attributes
    ----------
    alpha : (K_id,) float64
    beta : (K_exp,) float64
    iterations : int
        Levenberg-Marquardt steps tried (1 for the linear fixed-``beta`` case).
    converged : bool
        False when the solver stopped on ``max_iter`` or without progress (a
        :class:`ProjectionWarning` was then issued).
    residual_history : tuple of float
        RMS vertex distance (mm) at the start and after each accepted step.
    per_vertex_error : (n,) float64, mm
        Distance of each fitted vertex (``R S + t``) to its target.
    rms_mm : float
        Final RMS vertex distance.
    objective_history : tuple of float
        Objective (mm^2, prior and gauge terms included) at the start and after each accepted step.
    reason : str
        Why the solver stopped (see :class:`~femtools.solvers.lm.LMResult`; ``"linear"``
        for the one-step fixed-``beta`` solve).
    seconds : float
        Wall time of the call.
    R : (3, 3) float64
        Rotation (identity unless ``rigid=True``).
    t : (3,) float64, mm
        Translation (zero unless ``rigid=True``).
    """

    alpha: np.ndarray
    beta: np.ndarray
    iterations: int
    converged: bool
    residual_history: tuple
    per_vertex_error: np.ndarray
    rms_mm: float
    objective_history: tuple = ()
    reason: str = ""
    seconds: float = 0.0
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))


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


def _solve_psd(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``H^+ g`` for a small symmetric PSD ``H``: Cholesky with a 1e-12 relative ridge, else lstsq."""
    from scipy.linalg import LinAlgError, cho_factor, cho_solve

    ridge = 1e-12 * max(float(np.trace(H)) / max(len(H), 1), 1e-300)
    try:
        return cho_solve(cho_factor(H + ridge * np.eye(len(H)), check_finite=False), g, check_finite=False)
    except LinAlgError:
        return np.linalg.lstsq(H, g, rcond=None)[0]


_START: "weakref.WeakKeyDictionary[BilinearModel, dict]" = weakref.WeakKeyDictionary()


def _start_pieces(model: BilinearModel, rows_key, core: np.ndarray, cols: np.ndarray | None):
    """``C x3 mu_beta``, ``C x2 mu_alpha`` and their Gram, computed once per model and vertex set.

    Every projection from the prior means starts with the same linearisation; caching it (on the
    read-only model, at most 4 vertex sets) saves two passes over the core and one Gram per call.
    """
    per = _START.setdefault(model, {})
    if rows_key not in per:
        if len(per) >= 4:
            per.pop(next(iter(per)))
        _, dA, dB = bilinear_jacobians(core, model.mu_alpha, model.mu_beta)
        A0, B0 = (dA.T, dB.T) if cols is None else (dA.T[:, cols], dB.T[:, cols])
        X = np.concatenate([A0, B0], axis=0)
        H0 = (X @ X.T).astype(np.float64)
        for arr in (A0, B0, H0):
            arr.setflags(write=False)  # shared by every later call
        per[rows_key] = (A0, B0, H0)
    return per[rows_key]


class ProjectionProblem:
    """The least-squares problem :func:`project` solves, exposed for baselines and tests.

    The parameter vector is ``x = [alpha (K_id), beta (K_exp, unless fixed), rotation vector (3),
    t (3, mm)]`` (the last two with ``rigid=True``). Steps are applied by :meth:`retract`
    (``R <- expm([w]x) R``), so :meth:`jacobian` is the derivative in the step ``dx`` at ``x``.
    Calling the problem, ``problem(x, jacobian)``, gives the
    :class:`~femtools.solvers.lm.NormalEquations` that
    :func:`~femtools.solvers.lm.levenberg_marquardt` expects; the data term's
    ``J^T J`` is formed from the contracted pieces ``[C x3 beta | C x2 alpha | pose]`` without a
    float64 ``J``.

    Parameters
    ----------
    model : BilinearModel
    V : (k, 3) float, mm
        Target vertices, in the model's vertex order (rows ``vertices`` when given).
    lambda_id, lambda_exp : float, >= 0
        Prior weights.
    beta : (K_exp,) float or None
        Fixed expression (not a parameter then).
    vertices : (k,) int64 or None
        Fit only these model vertices (their core rows are widened to float64 up to 1000
        vertices; above, the float32 core is contracted whole and the rows taken from it).
    rigid : bool
        Estimate ``R, t`` with ``V ~ R S + t``.
    """

    def __init__(self, model: BilinearModel, V: np.ndarray, *, lambda_id: float = 0.0, lambda_exp: float = 0.0,
                 beta: np.ndarray | None = None, vertices: np.ndarray | None = None, rigid: bool = False):
        V = np.asarray(V, dtype=np.float64)
        k = model.n_vertices if vertices is None else len(np.asarray(vertices).ravel())
        if V.shape != (k, 3):
            raise InputError("V", f"expected ({k}, 3) target vertices, got {V.shape}")
        if not np.isfinite(V).all():
            raise InputError("V", "target vertices hold NaN or infinite values")
        if not (lambda_id >= 0 and lambda_exp >= 0):
            raise InputError("lambda", "prior weights must be >= 0")
        K1, K2 = model.id_dims, model.exp_dims
        if beta is not None and np.shape(beta) != (K2,):
            raise InputError("beta", f"expected ({K2},) expression weights, got {np.shape(beta)}")
        self.model, self.V, self.rigid = model, V, bool(rigid)
        self.core, self._cols = model.core, None
        if vertices is not None and k <= 1000:
            self.core = model.core_rows(vertices)  # landmark-sized: widened, exact arithmetic
        elif vertices is not None:
            # many rows (a pyramid level's): contract the whole float32 core and keep the rows'
            # columns, cheaper than gathering a copy of the core's rows on every call
            v = np.asarray(vertices, dtype=np.int64).ravel()
            if v.min() < 0 or v.max() >= model.n_vertices:
                raise InputError("vertices", f"indices outside [0, {model.n_vertices})")
            self._cols = (3 * v[:, None] + np.arange(3)).ravel()
        self.lambda_id, self.lambda_exp = float(lambda_id), float(lambda_exp)
        self.fixed_beta = None if beta is None else np.array(beta, dtype=np.float64)
        self.sl_a = slice(0, K1)
        n = K1
        self.sl_b = None if beta is not None else slice(n, n + K2)
        n += 0 if beta is not None else K2
        self.sl_pose = slice(n, n + 6) if rigid else None
        self.n_params = n + (6 if rigid else 0)
        self.gauge: tuple[np.ndarray, float, float] | None = None  # (u, c, weight): w (u . beta - c)
        self.cost_atol = 0.0
        self._cache: dict[str, tuple[bytes, np.ndarray]] = {}
        self._gram: tuple | None = None
        self._rows_key = None if vertices is None else np.asarray(vertices, dtype=np.int64).tobytes()

    # -------------------------------------------------------------- parameters
    def pack(self, alpha, beta=None, R=None, t=None) -> np.ndarray:
        """The parameter vector of ``alpha, beta, R, t`` (``beta`` ignored when fixed)."""
        parts = [np.asarray(alpha, dtype=np.float64).ravel()]
        if self.sl_b is not None:
            parts.append(np.asarray(beta, dtype=np.float64).ravel())
        if self.rigid:
            parts += [matrix_rotvec(np.eye(3) if R is None else R),
                      np.zeros(3) if t is None else np.asarray(t, dtype=np.float64)]
        return np.concatenate(parts)

    def unpack(self, x: np.ndarray):
        """``alpha, beta, R, t`` of a parameter vector (``R, t = I, 0`` unless rigid)."""
        alpha = x[self.sl_a]
        beta = self.fixed_beta if self.sl_b is None else x[self.sl_b]
        if not self.rigid:
            return alpha, beta, np.eye(3), np.zeros(3)
        p = x[self.sl_pose]
        return alpha, beta, rotvec_matrix(p[:3]), p[3:]

    def retract(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """Apply a step: ``x + dx``, the rotation composed as ``expm([w]x) R``."""
        return retract_rotvec(x, dx, self.sl_pose.start) if self.rigid else x + dx

    def start(self, alpha0: np.ndarray | None = None, beta0: np.ndarray | None = None) -> np.ndarray:
        """The start of :func:`project` (sets the rounding floor ``cost_atol`` and the gauge term).

        ``alpha0, beta0`` (default the prior means); with ``rigid=True`` the pose of a Umeyama
        alignment of that face to ``V``; with ``beta`` fixed and not rigid, ``alpha`` solved
        exactly. Without priors the start is moved along ``(s alpha, beta / s)`` onto the gauge
        ``u . beta = |mu_beta|`` and the gauge residual is switched on.
        """
        m, (K1, K2) = self.model, (self.model.id_dims, self.model.exp_dims)
        a = np.array(m.mu_alpha if alpha0 is None else alpha0, dtype=np.float64)
        b = np.array(self.fixed_beta if self.fixed_beta is not None else (m.mu_beta if beta0 is None else beta0),
                     dtype=np.float64)
        if a.shape != (K1,) or b.shape != (K2,) or not (np.isfinite(a).all() and np.isfinite(b).all()):
            raise InputError("alpha/beta", f"expected finite ({K1},) and ({K2},) parameters")
        if alpha0 is None and beta0 is None and self.fixed_beta is None:
            A0, B0, H0 = _start_pieces(m, self._rows_key, self.core, self._cols)
            self._cache["A"] = (m.mu_beta.tobytes(), A0)
            self._cache["B"] = (m.mu_alpha.tobytes(), B0)
            self._gram = ((m.mu_beta.tobytes(), m.mu_alpha.tobytes()), H0)
        S0 = self.shape(a, b).reshape(-1, 3)
        # a float32 contraction rounds at ~1e-7 of the coordinates: 4x that, per coordinate, is
        # the floor below which costs cannot be compared
        eps = float(np.finfo(self.core.dtype).eps)
        self.cost_atol = 0.5 * S0.size * (4.0 * eps * float(np.sqrt(np.mean(S0 ** 2)))) ** 2
        R, t = np.eye(3), np.zeros(3)
        if self.rigid:
            from ..solvers.rigid import umeyama

            tr = umeyama(S0, self.V)
            R, t = tr.R, tr.t
        x = self.pack(a, b, R, t)
        if self.sl_b is None and not self.rigid:
            return self.solve_group(x, "alpha")
        c = float(np.linalg.norm(m.mu_beta))
        if self.sl_b is not None and self.lambda_id == 0 and self.lambda_exp == 0 and c > 0:
            u = m.mu_beta / c
            ub = float(u @ x[self.sl_b])
            if ub != 0.0:
                if abs(ub / c - 1.0) > 1e-12:  # (s alpha, beta / s): the same S, the start on the gauge
                    x = self.rescale(x, ub / c)
                Bm = self._contract("B", x[self.sl_a])
                # the weight on the scale of the data's beta block, trace(J_b^T J_b) / K_exp
                w = float(np.sqrt(max(np.einsum("ij,ij->", Bm, Bm, dtype=np.float64) / K2, 1e-300)))
                self.gauge = (u, c, w)
        return x

    # -------------------------------------------------------------- terms
    def _contract(self, which: str, w: np.ndarray) -> np.ndarray:
        """``C x3 beta (K_id, 3k)`` or ``C x2 alpha (K_exp, 3k)``, cached for the last weights."""
        key = np.asarray(w, dtype=np.float64).tobytes()
        hit = self._cache.get(which)
        if hit is None or hit[0] != key:
            if which == "A":
                M = bilinear_jacobians(self.core, None, w)[1].T
            else:
                M = bilinear_jacobians(self.core, w, None)[2].T
            if self._cols is not None:
                M = M[:, self._cols]
            hit = self._cache[which] = (key, M)
        return hit[1]

    def rescale(self, x: np.ndarray, s: float) -> np.ndarray:
        """``x`` with ``(s alpha, beta / s)`` (the same shape); cached contractions rescaled, not redone."""
        y = x.copy()
        y[self.sl_a] *= s
        y[self.sl_b] /= s
        for which, f, sl in (("A", 1.0 / s, self.sl_b), ("B", s, self.sl_a)):
            hit = self._cache.get(which)
            if hit is not None and hit[0] == np.asarray(x[sl]).tobytes():
                self._cache[which] = (np.asarray(y[sl]).tobytes(), hit[1] * hit[1].dtype.type(f))
        return y

    def shape(self, alpha, beta) -> np.ndarray:
        """``S (3k,)`` float64 in the model frame (float32 contraction for the full core)."""
        return self._synth(alpha, self._contract("A", beta))

    @staticmethod
    def _synth(alpha, A: np.ndarray) -> np.ndarray:
        # ``alpha @ (C x3 beta)`` in the rows' precision: float32 adds ~3e-6 mm RMS to the ~5e-6 mm
        # of the contraction, under the 4 eps floor, for a tenth of the time of widening ``A``
        return (np.asarray(alpha, dtype=A.dtype) @ A).astype(np.float64)

    def _target(self, R, t) -> np.ndarray:
        return (self.V if not self.rigid else (self.V - t) @ R).ravel()

    def blocks(self, x: np.ndarray, jacobian: bool = True, which=("alpha", "beta", "pose")) -> list:
        """Residual / Gram blocks at ``x``: ``data`` (Gram form), ``prior_id``, ``prior_exp``, ``gauge``.

        ``which`` restricts the data Jacobian to some parameter groups (the others' columns are
        then absent, used by the linear start solves).
        """
        alpha, beta, R, t = self.unpack(x)
        A = self._contract("A", beta)
        r = self._synth(alpha, A) - self._target(R, t)
        out = []
        if not jacobian:
            out.append(GramBlock("data", 0.5 * float(r @ r)))
        else:
            rows, cols = [], []
            if "alpha" in which:
                rows.append(A)
                cols.append(np.arange(self.sl_a.start, self.sl_a.stop))
            if self.sl_b is not None and "beta" in which:
                rows.append(self._contract("B", alpha))
                cols.append(np.arange(self.sl_b.start, self.sl_b.stop))
            if self.rigid and "pose" in which:
                rows.append(-inverse_pose_jacobian(R, t, self.V).reshape(-1, 6).T.astype(A.dtype))
                cols.append(np.arange(self.sl_pose.start, self.sl_pose.stop))
            # J^T J and J^T r from the contracted rows by two GEMMs in the core's precision, no
            # float64 J: H only preconditions the step (float64 sums gave the same 3-4 steps on the
            # synthetic default, at 2.5x the time), and the rounding of g is relative to |r|, so
            # it does not move the fixed point
            X = np.concatenate(rows, axis=0) if rows else np.zeros((0, r.size), self.core.dtype)
            key = (self._cache["A"][0], self._cache["B"][0]) if len(rows) == 2 and not self.rigid else None
            if key is not None and self._gram is not None and self._gram[0] == key:
                H = self._gram[1]  # the start's Gram, computed once per model
            else:
                H = (X @ X.T).astype(np.float64)
            g = (X @ r.astype(X.dtype)).astype(np.float64)
            out.append(GramBlock("data", 0.5 * float(r @ r), g, H, np.concatenate(cols) if cols else cols))
        m = self.model
        if self.lambda_id > 0:
            out.append(prior_block("prior_id", alpha, m.mu_alpha, m.sigma_alpha, self.lambda_id, self.sl_a,
                                   jacobian=jacobian))
        if self.sl_b is not None and self.lambda_exp > 0:
            out.append(prior_block("prior_exp", beta, m.mu_beta, m.sigma_beta, self.lambda_exp, self.sl_b,
                                   jacobian=jacobian))
        if self.sl_b is not None and self.gauge is not None:
            u, c, w = self.gauge
            out.append(ResidualBlock("gauge", np.array([w * (u @ beta - c)]), (w * u)[None] if jacobian else None,
                                     self.sl_b))
        return out

    def __call__(self, x: np.ndarray, jacobian: bool = True):
        return normal_equations(self.blocks(x, jacobian), self.n_params)

    def residual(self, x: np.ndarray) -> np.ndarray:
        """All residuals stacked ``(m,)`` float64: data (mm), priors, gauge (for ``least_squares``)."""
        alpha, beta, R, t = self.unpack(x)
        parts = [self.shape(alpha, beta) - self._target(R, t)]
        parts += [b.r for b in self.blocks(x, jacobian=False)[1:]]
        return np.concatenate(parts)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Dense ``d residual / d dx (m, p)`` float64 at ``x`` (for ``least_squares`` and tests)."""
        alpha, beta, R, t = self.unpack(x)
        bl = self.blocks(x, jacobian=True, which=())
        J = np.zeros((self.V.size, self.n_params))
        J[:, self.sl_a] = self._contract("A", beta).T
        if self.sl_b is not None:
            J[:, self.sl_b] = self._contract("B", alpha).T
        if self.rigid:
            J[:, self.sl_pose] = -inverse_pose_jacobian(R, t, self.V).reshape(-1, 6)
        rows = [J]
        for b in bl[1:]:
            Jb = np.zeros((len(b.r), self.n_params))
            Jb[:, b.cols] = b.J
            rows.append(Jb)
        return np.vstack(rows)

    def solve_group(self, x: np.ndarray, group: str) -> np.ndarray:
        """``x`` with one linear group (``"alpha"`` or ``"beta"``) replaced by its exact minimiser."""
        sl = self.sl_a if group == "alpha" else self.sl_b
        ne = normal_equations(self.blocks(x, True, which=(group,)), self.n_params)
        y = x.copy()
        y[sl] -= _solve_psd(ne.H[sl, sl], ne.g[sl])
        return y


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
    rigid: bool = False,
) -> ProjectionResult:
    """Fit ``alpha, beta`` (and with ``rigid=True`` a pose ``R, t``) to a mesh in model correspondence.

    The input must be in the model's vertex order (row ``i`` is model vertex ``i``, or
    ``vertices[i]``) and, unless ``rigid=True``, already rigidly aligned to the model (the model
    frame, mm). Joint Levenberg-Marquardt on all unknowns, priors as residuals, analytic
    Jacobians; see the module docstring for the start and the gauge.

    Parameters
    ----------
    model : BilinearModel
    V : (n, 3) float, mm
        Target vertices (``(k, 3)`` when ``vertices`` is given).
    lambda_id, lambda_exp : float, >= 0
        Prior weights of paper eq. 4 (0: no prior, the default). A whole noisy mesh is fitted
        as well without a prior as with a weak one (a strong one pulls the shape off the data),
        while a few vertices, such as the 26 landmarks, need one: without it the face away
        from them is unconstrained and the solver does not converge (BENCHMARKS.md, "project").
    beta : (K_exp,) float or None
        Fixed expression; then only ``alpha`` (and the pose) is solved, in one linear step when
        not rigid.
    alpha0, beta0 : (K_id,), (K_exp,) float or None
        Start values (default ``mu_alpha``, ``mu_beta``).
    vertices : (k,) int64 or None
        Fit only these vertices (landmarks, or a pyramid level's rows).
    max_iter : int
        Maximum Levenberg-Marquardt steps.
    tol : float
        Relative tolerance of the cost decrease, step and gradient tests; the solver also stops
        when the RMS residual reaches the float32 rounding level of the model (~4e-7 relative).
    rigid : bool
        Estimate ``R, t`` jointly (``V ~ R S + t``), started from a Umeyama alignment of the
        start face to ``V``.

    Returns
    -------
    ProjectionResult

    Warns
    -----
    ProjectionWarning
        When the solver stops without converging (``converged`` is then False).
    """
    t0 = time.perf_counter()
    P = ProjectionProblem(model, V, lambda_id=lambda_id, lambda_exp=lambda_exp, beta=beta,
                          vertices=vertices, rigid=rigid)
    x, iterations, converged, reason, hist, bhist = _solve(P, P.start(alpha0, beta0), max_iter, tol)
    a, b, R, t = P.unpack(x)
    err = np.linalg.norm(P.shape(a, b).reshape(-1, 3) - P._target(R, t).reshape(-1, 3), axis=1)
    a, b = _documented_gauge(P, a.copy(), b.copy())
    k = len(err)
    rms = float(np.sqrt(np.mean(err ** 2)))
    if not converged:
        warnings.warn(f"project: not converged after {iterations} iterations ({reason}), RMS {rms:.3g} mm; "
                      "raise max_iter, or check that V is in the model's vertex order and rigidly aligned "
                      "(or pass rigid=True)", ProjectionWarning, stacklevel=2)
    return ProjectionResult(
        alpha=a, beta=np.array(b), iterations=int(iterations), converged=bool(converged),
        residual_history=tuple(float(np.sqrt(2.0 * h.get("data", 0.0) / k)) for h in bhist),
        per_vertex_error=err, rms_mm=rms, objective_history=tuple(2.0 * float(h) for h in hist),
        reason=reason, seconds=time.perf_counter() - t0, R=np.array(R), t=np.array(t))


def _solve(P: ProjectionProblem, x: np.ndarray, max_iter: int, tol: float) -> tuple:
    """Solve :func:`project`'s problem ``P`` from its start ``x``.

    With ``beta`` fixed and no pose the start is already the exact linear solve (one step);
    otherwise :func:`~femtools.solvers.lm.levenberg_marquardt` with ``tol`` for its decrease,
    step and gradient tests and ``P.cost_atol`` as the rounding floor.

    Returns
    -------
    x : (p,) float64
    iterations : int
    converged : bool
    reason : str
        ``"linear"`` for the one-step solve, else :class:`~femtools.solvers.lm.LMResult`'s.
    cost_history : tuple of float
    block_history : tuple of dict
    """
    if P.sl_b is None and not P.rigid:
        ne = P(x, False)
        return x, 1, bool(np.isfinite(ne.cost)), "linear", (ne.cost,), (ne.block_costs,)
    lm = levenberg_marquardt(P, x, retract=P.retract,
                             options=LMOptions(max_iter=max_iter, ftol=tol, xtol=tol, gtol=tol, cost_atol=P.cost_atol))
    return lm.x, lm.iterations, lm.converged, lm.reason, lm.cost_history, lm.block_history


def _documented_gauge(P: ProjectionProblem, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(alpha, beta)`` moved along ``(s alpha, beta / s)`` (the same shape) onto the documented
    gauge ``|beta| = |mu_beta|`` when the solve had a gauge term (no prior; module docstring),
    else unchanged."""
    if P.gauge is not None:
        nb, c = np.linalg.norm(b), P.gauge[1]
        if nb > 0:
            a, b = a * (nb / c), b * (c / nb)
    return a, b
