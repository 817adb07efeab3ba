"""Lighting and albedo refined together: Levenberg-Marquardt on the bilinear colour (stages 3-4).

The model colour of a pixel is bilinear in the SH lighting ``l (nb, 3)`` and the albedo
coefficients ``c (M,)`` (:mod:`.appearance_pixels`). :func:`~.appearance.fit_appearance`
alternates the two linear halves, which converges slowly along the directions the two share (a
darker albedo under a brighter light, an albedo gradient against a light direction): measured at
the true geometry of synth-frames frames (order 2), 4 alternations left the model colour 0.018 RMS
from the truth, 40 left 0.003 and 4 plus these joint steps 0.0018, in 100 ms where the 40 took
370 ms; in the whole fit the albedo RMS error fell from 0.054 to 0.008 (``benchmarks/bench_fit.py``,
``hierarchical-alternation-only`` against ``hierarchical``). A Gauss-Newton step on both at once
follows those directions, since the Jacobian of a bilinear map is exact in each half:

    d colour / d l[:, ch] = G(c)[:, ch]  (lighting design at the albedo c)
    d colour / d c        = A(l)          (albedo design at the lighting l)

The energy is the module energy of :mod:`.appearance` (robust, relative to the colour power, plus
``prior_weight |c|^2``) at the robust scale of the start, held fixed so that the energies of the
steps compare; the robust loss enters by IRLS weights ``rho'`` (the Gauss-Newton model of a
robust cost) and a step is kept only if it lowers the energy.
"""

from __future__ import annotations

import numpy as np

from ..solvers.losses import irls_weights
from .appearance_linear import _colour_power, _data_energy, _gram, _matvec, _rms, _scale

__all__ = ["refine_joint"]


def refine_joint(samples, y: np.ndarray, w0: np.ndarray, mean: np.ndarray, mean_local: np.ndarray,
                 B: np.ndarray, l: np.ndarray, c: np.ndarray, *, order: int, prior_weight: float, loss: str,
                 robust_scale: float, iterations: int, tol: float):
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
        Most accepted-or-rejected steps.
    tol : float
        Stop when a step lowers the energy by less than this fraction of it.

    Returns
    -------
    l : (nb, 3) float64
    c : (M,) float64
    info : dict
        ``energy_history`` (start and each accepted step), ``steps``, ``converged``, and the final
        ``weights (k,)``, ``residual_rms``, ``inlier_rms``, ``scale``, ``energy``, ``data_energy``.
    """
    from scipy.linalg import LinAlgError, cho_factor, cho_solve

    k, M = len(y), c.size
    nb = l.shape[0]
    power = _colour_power(y, w0)
    Bf = B.reshape(-1, M)

    def evaluate(l, c):
        G = samples.lighting_design(mean_local + _matvec(Bf, c).reshape(-1, 3), order, local=True)
        r = y - np.einsum("kcb,bc->kc", G, l)
        return G, r, np.linalg.norm(r, axis=1)

    G, r, rn = evaluate(l, c)
    s = _scale(rn, w0, robust_scale)  # held for the whole refinement (module docstring)

    def energy(rn, c):
        return _data_energy(rn, w0, loss, s, power) + prior_weight * float(c @ c)

    E = energy(rn, c)
    history, mu, steps, converged = [E], 1e-4, 0, False
    p = 3 * nb + M
    while steps < iterations:
        w = w0 * irls_weights(rn, loss, s)
        A = samples.albedo_design(l, mean, B)[1]                     # (3k, M)
        H = np.zeros((p, p))
        g = np.zeros(p)
        A3 = A.reshape(k, 3, M)
        for ch in range(3):
            Gc = np.ascontiguousarray(G[:, ch])
            sl = slice(ch * nb, (ch + 1) * nb)
            Hc, gc = _gram(Gc, w, r[:, ch])
            H[sl, sl] = Hc
            g[sl] = gc
            WG = Gc * w[:, None]
            H[sl, 3 * nb:] = WG.T @ A3[:, ch]
            H[3 * nb:, sl] = H[sl, 3 * nb:].T
        Hcc, gcc = _gram(A, np.repeat(w, 3), r.ravel())
        H[3 * nb:, 3 * nb:] = Hcc
        g[3 * nb:] = gcc
        # E = s^2 sum w0 rho / power + pw |c|^2: its Gauss-Newton model, halved
        H /= power
        g /= power
        H[3 * nb:, 3 * nb:] += prior_weight * np.eye(M)
        g[3 * nb:] -= prior_weight * c
        D = np.maximum(np.diag(H), 1e-12 * max(float(np.diag(H).max()), 1e-300))
        accepted = False
        while not accepted and steps < iterations:
            steps += 1
            try:
                dx = cho_solve(cho_factor(H + mu * np.diag(D), check_finite=False), g, check_finite=False)
            except LinAlgError:
                mu *= 10.0
                continue
            l_new = l + dx[:3 * nb].reshape(3, nb).T
            c_new = c + dx[3 * nb:]
            G_new, r_new, rn_new = evaluate(l_new, c_new)
            E_new = energy(rn_new, c_new)
            if np.isfinite(E_new) and E_new < E:
                accepted = True
                drop = (E - E_new) / max(E, 1e-300)
                l, c, G, r, rn, E = l_new, c_new, G_new, r_new, rn_new, E_new
                history.append(E)
                mu = max(mu / 3.0, 1e-9)
                if drop <= tol:
                    converged = True
            else:
                mu *= 10.0
        if not accepted:
            break
        if converged:
            break
    robust = irls_weights(rn, loss, s)
    data = _data_energy(rn, w0, loss, s, power)
    info = dict(energy_history=tuple(history), steps=steps, converged=converged, weights=robust,
                residual_rms=_rms(r, w0), inlier_rms=_rms(r, w0 * robust), scale=float(s),
                energy=data + prior_weight * float(c @ c), data_energy=data)
    return l, c, info
