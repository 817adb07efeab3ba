"""Lighting and albedo refined together: Levenberg-Marquardt on the bilinear colour (stages 3-4).

The model colour of a pixel is bilinear in the SH lighting ``l (nb, 3)`` and the albedo
coefficients ``c (M,)`` (:mod:`.appearance_pixels`). :func:`~.appearance.fit_appearance`
alternates the two linear halves, which converges slowly along the directions the two share (a
darker albedo under a brighter light, an albedo gradient against a light direction; measured in
BENCHMARKS.md, "fit: the whole one-frame fit", Joint appearance). A Gauss-Newton step on both at
once follows those directions, since the Jacobian of a bilinear map is exact in each half:

    d colour / d l[:, ch] = G(c)[:, ch]  (lighting design at the albedo c)
    d colour / d c        = A(l)          (albedo design at the lighting l)

The energy is the module energy of :mod:`.appearance` (robust, relative to the colour power, plus
``prior_weight |c|^2``) at the robust scale of the start, held fixed so that the energies of the
steps compare; the robust loss enters by IRLS weights ``rho'`` (the Gauss-Newton model of a
robust cost). The steps are :func:`femtools.solvers.lm.levenberg_marquardt`'s on the normal
equations of half that energy (its cost convention), over ``x = [l[:, 0], l[:, 1], l[:, 2], c]``.
"""

from __future__ import annotations

import numpy as np

from ..solvers.losses import irls_weights
from .appearance_linear import _colour_power, _data_energy, _gram, _matvec, _rms, _scale

__all__ = ["refine_joint"]


def refine_joint(samples, y: np.ndarray, w0: np.ndarray, mean: np.ndarray, mean_local: np.ndarray,
                 B: np.ndarray, l: np.ndarray, c: np.ndarray, *, order: int, prior_weight: float, loss: str,
                 robust_scale: float, iterations: int, tol: float, bounds=None):
    """Refine ``l`` and ``c`` together from a start (the alternation's end).

    Parameters
    ----------
    samples : PixelSamples
    y : (k, 3) float64
        Observed colours of the samples.
    w0 : (k,) float64
        Fixed per-pixel weights.
    mean : (n, 3) float64
        Albedo mean on the mesh's vertices.
    mean_local : (u, 3) float64
        The same on the samples' touched vertices.
    B : (u, 3, M) float64
        ``basis diag(std)`` on the touched vertices (:meth:`PixelSamples.local_basis`).
    l : (nb, 3) float64
        Start lighting.
    c : (M,) float64
        Start albedo coefficients (standard deviations).
    order, prior_weight, loss, robust_scale : as :class:`~.appearance.AppearanceOptions`
    iterations : int
        Most accepted-or-rejected steps (``LMOptions.max_iter``).
    tol : float
        Stop when a step lowers the energy, and is predicted to lower it, by less than this
        fraction of it (``LMOptions.ftol``).
    bounds : AppearanceBounds, optional
        Constraints every step keeps (:mod:`.appearance_bounds`): each damped step is then the
        minimiser of the step's quadratic model over the feasible steps, so the iterates stay
        feasible from a feasible start.

    Returns
    -------
    l : (nb, 3) float64
    c : (M,) float64
    info : dict
        ``energy_history`` (start and each accepted step), ``steps`` (tried), ``converged`` and
        ``reason`` (:class:`~femtools.solvers.lm.LMResult`'s), and the final
        ``weights (k,)``, ``residual_rms``, ``inlier_rms``, ``scale``, ``energy``, ``data_energy``.
    """
    from ..solvers.lm import LMOptions, levenberg_marquardt

    problem = _JointProblem(samples, y, w0, mean, mean_local, B, nb=l.shape[0], order=order,
                            prior_weight=prior_weight, loss=loss)
    x0 = np.concatenate([l.T.ravel(), c])
    s = problem.hold_scale(x0, robust_scale)
    solve = None if bounds is None or not (bounds.has_light or bounds.has_albedo) else problem.bounded_solve(bounds)
    res = levenberg_marquardt(problem, x0, options=LMOptions(max_iter=iterations, ftol=tol, mu0=1e-4),
                              linear_solve=solve)
    l, c, _, r, rn = problem.evaluate(res.x, "point")
    history = [2.0 * e for e in res.cost_history]
    steps, converged = res.iterations, res.converged
    robust = irls_weights(rn, loss, s)
    data = _data_energy(rn, w0, loss, s, problem.power)
    info = dict(energy_history=tuple(history), steps=steps, converged=converged, reason=res.reason, weights=robust,
                residual_rms=_rms(r, w0), inlier_rms=_rms(r, w0 * robust), scale=float(s),
                energy=data + prior_weight * float(c @ c), data_energy=data)
    return l, c, info


class _JointProblem:
    """Half the joint energy of :func:`refine_joint` as the problem of
    :func:`~femtools.solvers.lm.levenberg_marquardt`: ``problem(x, jacobian)`` gives its
    :class:`~femtools.solvers.lm.NormalEquations` (the solver's cost convention) over
    ``x = [l[:, 0], l[:, 1], l[:, 2], c]``.

    Parameters
    ----------
    samples, y, w0, mean, mean_local, B
        As :func:`refine_joint`'s.
    nb : int
        SH bands per channel.
    order, prior_weight, loss
        As :class:`~.appearance.AppearanceOptions`.

    Attributes
    ----------
    power : float
        The colour power the data term is relative to (:mod:`.appearance`).
    s : float or None
        The robust scale, held for the whole refinement (:meth:`hold_scale`; module docstring).
    """

    def __init__(self, samples, y: np.ndarray, w0: np.ndarray, mean: np.ndarray, mean_local: np.ndarray,
                 B: np.ndarray, *, nb: int, order: int, prior_weight: float, loss: str):
        self.samples, self.y, self.w0, self.mean, self.mean_local, self.B = samples, y, w0, mean, mean_local, B
        self.nb, self.M, self.order, self.prior_weight, self.loss = nb, B.shape[2], order, prior_weight, loss
        self.power = _colour_power(y, w0)
        self.Bf = B.reshape(-1, self.M)
        self.s = None
        # LM asks for the Jacobian where it has just evaluated the cost: keep the point it stands on
        # ("point") and the last trial
        self._kept = {}

    def evaluate(self, x: np.ndarray, slot: str = "trial") -> tuple:
        """``(l (nb, 3), c (M,), G (k, 3, nb), r (k, 3), |r| (k,))`` at ``x``: the lighting design
        at the albedo ``c`` and the colour residual; kept as ``slot`` (``"point"`` or ``"trial"``)."""
        key = x.tobytes()
        hit = next((v for k, v in self._kept.values() if k == key), None)
        if hit is None:
            nb = self.nb
            lx, cx = np.ascontiguousarray(x[:3 * nb].reshape(3, nb).T), x[3 * nb:]
            G = self.samples.lighting_design(self.mean_local + _matvec(self.Bf, cx).reshape(-1, 3), self.order,
                                             local=True)
            r = self.y - np.einsum("kcb,bc->kc", G, lx)
            hit = (lx, cx, G, r, np.linalg.norm(r, axis=1))
        self._kept[slot] = (key, hit)
        return hit

    def bounded_solve(self, bounds):
        """The ``linear_solve`` of :func:`~femtools.solvers.lm.levenberg_marquardt` keeping
        ``bounds`` from the point the solver stands on (the last Jacobian's)."""
        from .appearance_linear import bounded_solve_normal

        def solve(ne, damping):
            lx, cx = self._kept["point"][1][:2]
            return bounded_solve_normal(ne.H + np.diag(damping), -ne.g, *bounds.joint_rows(lx, cx))

        return solve

    def hold_scale(self, x0: np.ndarray, robust_scale: float) -> float:
        """Fix the robust scale ``s`` at the start ``x0`` (``robust_scale``, or chosen from the
        residuals when 0) and return it."""
        self.s = _scale(self.evaluate(x0, "point")[4], self.w0, robust_scale)
        return self.s

    def energy(self, rn: np.ndarray, c: np.ndarray) -> float:
        """The module energy of :mod:`.appearance` at the held scale: data plus ``prior_weight |c|^2``."""
        return _data_energy(rn, self.w0, self.loss, self.s, self.power) + self.prior_weight * float(c @ c)

    def __call__(self, x: np.ndarray, jacobian: bool):
        from ..solvers.lm import NormalEquations

        l, c, G, r, rn = self.evaluate(x, "point" if jacobian else "trial")
        if not jacobian:
            return NormalEquations(0.5 * self.energy(rn, c), None, None)
        H, g = _gauss_newton(G, self.samples.albedo_design(l, self.mean, self.B)[1], r,
                             self.w0 * irls_weights(rn, self.loss, self.s))
        # the Gauss-Newton model of E / 2 (the solver's cost convention)
        H /= self.power
        g /= self.power
        nb = self.nb
        H[3 * nb:, 3 * nb:] += self.prior_weight * np.eye(self.M)
        g[3 * nb:] += self.prior_weight * c
        return NormalEquations(0.5 * self.energy(rn, c), g, H)


def _gauss_newton(G: np.ndarray, A: np.ndarray, r: np.ndarray, w: np.ndarray):
    """``J^T W J`` and the gradient of ``1/2 sum w |y - colour|^2`` over ``x = [l[:, 0], l[:, 1],
    l[:, 2], c]`` (the Jacobian of the model colour is exact in each half, module docstring).

    Parameters
    ----------
    G : (k, 3, nb) float64
        Lighting design per channel (``d colour / d l[:, ch]``).
    A : (3k, M) float64
        Albedo design (``d colour / d c``).
    r : (k, 3) float64
        ``y - colour``.
    w : (k,) float64
        Per-pixel weights (fixed times IRLS).

    Returns
    -------
    H : (3 nb + M, 3 nb + M) float64
    g : (3 nb + M,) float64
        ``-J^T W r``, ``J`` the Jacobian of the colour (``r`` is the data minus the model).
    """
    k, nb, M = G.shape[0], G.shape[2], A.shape[1]
    p = 3 * nb + M
    H = np.zeros((p, p))
    g = np.zeros(p)
    A3 = A.reshape(k, 3, M)
    for ch in range(3):
        Gc = np.ascontiguousarray(G[:, ch])
        sl = slice(ch * nb, (ch + 1) * nb)
        Hc, gc = _gram(Gc, w, r[:, ch])
        H[sl, sl] = Hc
        g[sl] = -gc
        WG = Gc * w[:, None]
        H[sl, 3 * nb:] = WG.T @ A3[:, ch]
        H[3 * nb:, sl] = H[sl, 3 * nb:].T
    Hcc, gcc = _gram(A, np.repeat(w, 3), r.ravel())
    H[3 * nb:, 3 * nb:] = Hcc
    g[3 * nb:] = -gcc
    return H, g
