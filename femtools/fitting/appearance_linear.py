"""The two linear halves of the appearance fit (paper III-A): SH lighting with the albedo fixed,
albedo PCA coefficients with the lighting fixed, each made robust by IRLS.

The energy, the robust losses, the scale and the meaning of the prior are described in
:mod:`.appearance` (which alternates :func:`fit_lighting` and :func:`fit_albedo`); the per-pixel
designs come from :mod:`.appearance_pixels`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..arrays import readonly_copy
from ..errors import InputError, NoDataError
from ..solvers.losses import LOSSES, irls_weights, robust_rho
from .appearance_bounds import AppearanceBounds
from .appearance_pixels import PixelSamples, albedo_model_arrays

__all__ = ["SCALE_FLOOR", "LightingFit", "AlbedoFit", "fit_lighting", "fit_albedo", "albedo_vertices",
           "bounded_solve_normal"]

#: Floor of the automatic robust scale: one 8-bit colour level.
SCALE_FLOOR = 1.0 / 255.0

#: Rows per block of a ``X^T W X`` product (see :func:`_gram`).
_GRAM_BLOCK = 256


@dataclass(frozen=True, eq=False)
class LightingFit:
    """Result of :func:`fit_lighting`.

    Attributes
    ----------
    coeffs : (nb, 3) float64
        SH irradiance coefficients, one column per RGB channel (:mod:`femtools.geometry.sh`).
    order : int
    weights : (k,) float64 in [0, 1]
        Robust weight ``rho'`` of each pixel at the end (the fixed weights not included): near 0
        on highlights, shadows and occluders.
    residual_rms : float
        RMS of the residual per colour channel over all pixels (fixed weights), colour units.
    inlier_rms : float
        The same, weighted by the robust weights.
    energy : float
        Data term of the module's energy at the end (no prior: the albedo is fixed).
    energy_history : tuple of float
        The energy of the start (``init`` or the plain solve) and after each reweighted solve.
    iterations : int
        Weighted solves done (1 for ``loss="linear"``).
    converged : bool
    loss : str
    scale : float
        Robust scale of the last reweighting, colour units.
    condition : float
        Largest condition number over the channels of the weighted design (``sqrt`` of its
        normal matrix's): large for narrow normal distributions (a face seen frontally at
        order 2).
    n_pixels : int
    seconds : float
    """

    coeffs: np.ndarray
    order: int
    weights: np.ndarray
    residual_rms: float
    inlier_rms: float
    energy: float
    energy_history: tuple
    iterations: int
    converged: bool
    loss: str
    scale: float
    condition: float
    n_pixels: int
    seconds: float = 0.0


@dataclass(frozen=True, eq=False)
class AlbedoFit:
    """Result of :func:`fit_albedo`.

    Attributes
    ----------
    coeffs : (M,) float64
        Albedo coefficients in standard deviations (``AlbedoModel.synthesize(coeffs)``).
    prior_weight : float
    weights : (k,) float64
        Robust weights at the end.
    residual_rms, inlier_rms : float
        As :class:`LightingFit`.
    energy : float
        Data term plus ``prior_weight |c|^2`` at the end.
    prior_energy : float
        ``prior_weight |c|^2``.
    energy_history : tuple of float
    iterations : int
    converged : bool
    loss : str
    scale : float
    n_pixels : int
    seconds : float
    """

    coeffs: np.ndarray
    prior_weight: float
    weights: np.ndarray
    residual_rms: float
    inlier_rms: float
    energy: float
    prior_energy: float
    energy_history: tuple
    iterations: int
    converged: bool
    loss: str
    scale: float
    n_pixels: int
    seconds: float = 0.0


def albedo_vertices(model, coeffs=None) -> np.ndarray:
    """Per-vertex albedo ``mean + basis diag(std) c`` as the fit models it (not clipped).

    Parameters
    ----------
    model : AlbedoModel or (mean, basis, std)
    coeffs : (M,) float or None
        In standard deviations; None is the mean.

    Returns
    -------
    (n, 3) float64
        ``AlbedoModel.synthesize`` without its clipping to [0, 1] (the fit stays linear).
    """
    mean, basis, std = albedo_model_arrays(model)
    if coeffs is None:
        return mean.copy()
    c = np.asarray(coeffs, dtype=np.float64)
    if c.shape != (basis.shape[1],) or not np.isfinite(c).all():
        raise InputError("coeffs", f"expected ({basis.shape[1]},) finite albedo coefficients, got {c.shape}")
    return mean + (basis @ (std * c)).reshape(-1, 3)


# ------------------------------------------------------------------------------------- helpers
def _gram(X: np.ndarray, w: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``X^T diag(w) X`` and ``X^T diag(w) y`` for tall ``X (r, p)``, summed over blocks of rows.

    One product of ~30K x 40 went through OpenBLAS's threaded path, which on the busy 2-core VM
    was erratic and many times slower than single-threaded; blocks of 256 rows stay
    single-threaded and are as fast with or without ``OPENBLAS_NUM_THREADS=1`` (see also
    ``raycast._mul``). A symmetric ``syrk`` on ``sqrt(w) X`` and einsum were both slower here.
    The timings: BENCHMARKS.md, "one-off measurements".
    """
    p = X.shape[1]
    H, g = np.zeros((p, p)), np.zeros(p)
    # about 2^16 multiply-adds per block: 256 rows at M = 40, ~800 for the 9 SH bands
    block = max(_GRAM_BLOCK, 65536 // (p * p))
    for s in range(0, X.shape[0], block):
        Xb, wb = X[s:s + block], w[s:s + block]
        WX = Xb * wb[:, None]
        H += WX.T @ Xb
        g += WX.T @ y[s:s + block]
    return 0.5 * (H + H.T), g


def _matvec(X: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``X @ x`` in blocks of rows (kept off threaded BLAS, as :func:`_gram`; so are the dot
    products over pixels here, by einsum: OpenBLAS threads even a ~15K-long ``ddot``, which on
    the busy VM then cost milliseconds instead of microseconds)."""
    out = np.empty(X.shape[0])
    for s in range(0, X.shape[0], 4 * _GRAM_BLOCK):
        out[s:s + 4 * _GRAM_BLOCK] = X[s:s + 4 * _GRAM_BLOCK] @ x
    return out


def _check_loss(loss: str, scale: float) -> None:
    if loss not in LOSSES:
        raise InputError("loss", f"{loss!r} is not one of {LOSSES}")
    if not (np.isfinite(scale) and scale >= 0):
        raise InputError("robust_scale", f"must be finite and >= 0 (0: automatic), got {scale!r}")


def _scale(rn: np.ndarray, w0: np.ndarray, robust_scale: float) -> float:
    if robust_scale > 0:
        return float(robust_scale)
    return max(2.0 * float(np.median(rn[w0 > 0])), SCALE_FLOOR)


def _colour_power(y: np.ndarray, w0: np.ndarray) -> float:
    """``sum w0 |y|^2``: the data term's normaliser (so a gain on the image changes no ``c``)."""
    p = float(np.einsum("i,ij,ij->", w0, y, y))
    if not p > 0:
        raise NoDataError("image", "the pixels to fit are black (or all weighted 0): nothing to fit")
    return p


def _data_energy(rn: np.ndarray, w0: np.ndarray, loss: str, s: float, power: float) -> float:
    rho = robust_rho((rn / s) ** 2, loss)[0]
    return float(s * s * np.einsum("i,i->", w0, rho) / power)


def _rms(r: np.ndarray, w: np.ndarray) -> float:
    return float(np.sqrt(np.einsum("i,ij,ij->", w, r, r) / (3.0 * max(w.sum(), 1e-300))))


def _fixed_weights(weights, k: int) -> np.ndarray:
    if weights is None:
        return np.ones(k)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (k,) or not np.isfinite(w).all() or (w < 0).any():
        raise InputError("weights", f"expected ({k},) finite weights >= 0, got shape {w.shape}")
    if not (w > 0).any():
        raise NoDataError("weights", "every pixel has weight 0: no visible pixels to fit")
    return w


def _irls(solve, predict, y: np.ndarray, w0: np.ndarray, x0, *, loss: str, robust_scale: float,
          iterations: int, tol: float, extra_energy=lambda x: 0.0):
    """The IRLS loop of both fits: ``solve(w) -> x`` (weighted linear solve), ``predict(x) -> (k, 3)``.

    Starts from ``x0`` or, without one, from the plain (``w0``-weighted) solve; then up to
    ``iterations`` reweighted solves. The energy of every iterate is recorded, each at the scale
    its own residuals give (a fixed scale when ``robust_scale > 0``).
    """
    history, power = [], _colour_power(y, w0)
    if x0 is None:
        x, n_solves = solve(w0), 1  # no residuals to weigh yet
    else:
        x, n_solves = np.asarray(x0, dtype=np.float64), 0
    converged = loss == "linear" and x0 is None
    if converged:
        n_reweight = 0
    elif loss == "linear":
        n_reweight = 1
    else:  # from a given start, at least one solve
        n_reweight = iterations if x0 is None else max(iterations, 1)
    for _ in range(n_reweight):
        rn = np.linalg.norm(y - predict(x), axis=1)
        s = _scale(rn, w0, robust_scale)
        history.append(_data_energy(rn, w0, loss, s, power) + extra_energy(x))
        x_new = solve(w0 * irls_weights(rn, loss, s))
        n_solves += 1
        step = np.abs(x_new - x).max() / max(np.abs(x_new).max(), 1e-300)
        x = x_new
        if step <= tol or loss == "linear":
            converged = True
            break
    r = y - predict(x)
    rn = np.linalg.norm(r, axis=1)
    s = _scale(rn, w0, robust_scale)
    robust = irls_weights(rn, loss, s)
    energy = _data_energy(rn, w0, loss, s, power) + extra_energy(x)
    history.append(energy)
    return x, dict(weights=readonly_copy(robust), residual_rms=_rms(r, w0), inlier_rms=_rms(r, w0 * robust),
                   energy=energy, energy_history=tuple(history), iterations=n_solves,
                   converged=bool(converged), loss=loss, scale=float(s), n_pixels=int(len(y)))


# ------------------------------------------------------------------------------------- lighting
def _lighting_from_design(y, G, w0, x0, *, order, loss, robust_scale, iterations, tol, t0, bounds=None) -> LightingFit:
    nb = G.shape[2]
    if (w0 > 0).sum() < nb:
        raise NoDataError("pixels", f"{int((w0 > 0).sum())} pixels cannot determine {nb} SH bands per channel")
    Gc = [np.ascontiguousarray(G[:, c]) for c in range(3)]
    cond = [0.0]

    def solve(w):
        out = np.empty((nb, 3))
        cond[0] = 0.0
        for c in range(3):
            H, g = _gram(Gc[c], w, y[:, c])
            sol, _, rank, sv = np.linalg.lstsq(H, g, rcond=1e-12)
            if rank < nb:
                raise InputError("normals", f"the pixels' normals determine only {rank} of the {nb} SH "
                                            f"bands (order {order}): too narrow a range of directions")
            if bounds is not None and bounds.has_light:
                sol = bounded_solve_normal(H, g, *bounds.light_rows())
            out[:, c] = sol
            cond[0] = max(cond[0], float(np.sqrt(sv[0] / sv[-1])))
        return out

    def predict(x):
        return np.einsum("kcb,bc->kc", G, x)

    x, info = _irls(solve, predict, y, w0, x0, loss=loss, robust_scale=robust_scale,
                    iterations=iterations, tol=tol)
    return LightingFit(coeffs=readonly_copy(x), order=order, condition=cond[0],
                       seconds=time.perf_counter() - t0, **info)


def fit_lighting(data, order: int = 1, *, albedo: np.ndarray | None = None, loss: str = "cauchy",
                 robust_scale: float = 0.0, iterations: int = 10, tol: float = 1e-6,
                 weights: np.ndarray | None = None, init: np.ndarray | None = None,
                 bounds: AppearanceBounds | None = None) -> LightingFit:
    """RGB spherical-harmonics lighting by (robust) linear least squares, the albedo fixed.

    Parameters
    ----------
    data : PixelSamples or tuple
        Either :class:`~.appearance_pixels.PixelSamples` (from a render and the image; then
        ``albedo`` is per vertex and the samples' ``shading`` model is used), or a tuple
        ``(colors (k, 3), normals (k, 3) camera axes, albedo (k, 3))`` of per-pixel arrays (the
        ``"pixel"`` model: ``colour = albedo * E(normal)``).
    order : {1, 2}
        1st order (the paper, 4 bands per channel) or 2nd (9).
    albedo : (n, 3) float64, optional
        Per-vertex albedo, with ``PixelSamples`` only (the model's mean in a first pass).
    loss : {"cauchy", "huber", "soft_l1", "linear"}
        Robust loss on the RGB residual norm (module docstring); ``"linear"`` is the plain fit.
    robust_scale : float
        Inlier scale, colour units; 0 chooses it from the residuals.
    iterations : int
        Most reweighted solves after the first.
    tol : float
        Stop when no coefficient moves by more than ``tol`` times the largest.
    weights : (k,) float >= 0, optional
        Fixed per-pixel weights (with ``PixelSamples``: multiplied with the samples' own).
    init : (nb, 3) float, optional
        Start from this lighting's residuals instead of a plain least-squares solve.
    bounds : AppearanceBounds, optional
        With its ``light`` rows, every solve keeps the irradiance >= 0 on the camera-facing
        hemisphere (:mod:`.appearance_bounds`); None: unconstrained.

    Returns
    -------
    LightingFit

    Raises
    ------
    InputError
        No pixels, mismatched shapes, non-finite values, or normals too narrow for the order.
    """
    from ..geometry import sh

    t0 = time.perf_counter()
    _check_loss(loss, robust_scale)
    nb = sh.n_bands(order)
    if isinstance(data, PixelSamples):
        if albedo is None:
            raise InputError("albedo", "fitting the lighting to PixelSamples needs the per-vertex albedo "
                                       "(the albedo model's mean in a first pass)")
        y, w0 = data.colors, _fixed_weights(weights, data.n_pixels) * data.weights
        G = data.lighting_design(albedo, order)
    else:
        if albedo is not None:
            raise InputError("albedo", "give the per-pixel albedo inside the (colors, normals, albedo) tuple")
        y, normals, a = _pixel_triple(data, "(colors, normals, albedo)")
        w0 = _fixed_weights(weights, len(y))
        G = a[:, :, None] * sh.sh_basis(normals, order)[:, None, :]
    if init is not None:
        init = np.asarray(init, dtype=np.float64)
        if init.shape != (nb, 3) or not np.isfinite(init).all():
            raise InputError("init", f"expected ({nb}, 3) finite SH coefficients, got {init.shape}")
    if bounds is not None and bounds.has_light and bounds.light.shape[1] != nb:
        raise InputError("bounds", f"light rows for {bounds.light.shape[1]} SH bands, the fit has {nb}")
    return _lighting_from_design(y, G, w0, init, order=order, loss=loss, robust_scale=robust_scale,
                                 iterations=iterations, tol=tol, t0=t0, bounds=bounds)


def _pixel_triple(data, what: str):
    if not isinstance(data, (tuple, list)) or len(data) != 3:
        raise InputError("data", f"expected PixelSamples or a tuple {what}, got {type(data).__name__}")
    arrays = [np.asarray(a, dtype=np.float64) for a in data]
    k = arrays[0].shape[0] if arrays[0].ndim == 2 else -1
    for name, a in zip(what.strip("()").split(", "), arrays):
        if a.ndim != 2 or a.shape != (k, 3):
            raise InputError(name, f"expected ({max(k, 0)}, 3) like the colours, got {a.shape}")
        if not np.isfinite(a).all():
            raise InputError(name, "contains NaN or infinite values")
    if k == 0:
        raise NoDataError("pixels", "no visible pixels to fit")
    return arrays


# ------------------------------------------------------------------------------------- albedo
def _albedo_from_design(y, offset, A, w0, x0, *, prior_weight, loss, robust_scale, iterations, tol, t0,
                        bounds=None) -> AlbedoFit:
    from scipy.linalg import LinAlgError, cho_factor, cho_solve

    M = A.shape[1]
    yo = (y - offset).ravel()
    eye = np.eye(M)
    W = _colour_power(y, w0)

    def solve(w):
        # the robust weights rescale the data term's pixels, not its normaliser: the surrogate
        # majorises the energy of the module docstring as it is
        H, g = _gram(A, np.repeat(w, 3), yo)
        try:
            if bounds is not None and bounds.has_albedo:
                return bounded_solve_normal(H / W + prior_weight * eye, g / W, *bounds.albedo_rows())
            return cho_solve(cho_factor(H / W + prior_weight * eye), g / W)
        except LinAlgError:
            raise InputError("prior_weight", f"the {M} albedo coefficients are not determined by these "
                                             f"pixels alone; use prior_weight > 0") from None

    def predict(x):
        return offset + _matvec(A, x).reshape(-1, 3)

    x, info = _irls(solve, predict, y, w0, x0, loss=loss, robust_scale=robust_scale, iterations=iterations,
                    tol=tol, extra_energy=lambda c: prior_weight * float(c @ c))
    return AlbedoFit(coeffs=readonly_copy(x), prior_weight=float(prior_weight),
                     prior_energy=prior_weight * float(x @ x), seconds=time.perf_counter() - t0, **info)


def fit_albedo(data, model=None, *, lighting: np.ndarray | None = None, prior_weight: float = 1e-6,
               loss: str = "cauchy", robust_scale: float = 0.0, iterations: int = 10, tol: float = 1e-6,
               weights: np.ndarray | None = None, init: np.ndarray | None = None,
               bounds: AppearanceBounds | None = None) -> AlbedoFit:
    """Albedo PCA coefficients by (robust) linear least squares with the lighting fixed and a prior.

    Minimises the module's energy ``mean_i rho(|r_i|) + prior_weight |c|^2`` over ``c`` (in
    standard deviations of the transferred BFM albedo).

    Parameters
    ----------
    data : PixelSamples or tuple
        Either :class:`~.appearance_pixels.PixelSamples` (then ``model`` and ``lighting`` are
        required), or per-pixel arrays ``(colors (k, 3), irradiance (k, 3), mean (k, 3),
        rows (3k, M))``: the irradiance ``E`` at each pixel, the interpolated mean albedo and the
        interpolated scaled basis rows (:func:`~.appearance_pixels.albedo_at_hits`), for the
        ``"pixel"`` model ``colour = E * (mean + rows c)``.
    model : AlbedoModel or (mean, basis, std)
        With ``PixelSamples``: the albedo model on the rendered mesh's vertices.
    lighting : (nb, 3) float64
        With ``PixelSamples``: the fixed SH lighting.
    prior_weight : float >= 0
    loss, robust_scale, iterations, tol, weights
        As :func:`fit_lighting`.
    init : (M,) float, optional
        Start from these coefficients' residuals instead of a plain solve.
    bounds : AppearanceBounds, optional
        With its albedo rows (built on the same model), every solve keeps the albedo within
        ``[bounds.lo, bounds.hi]`` at their vertices (:mod:`.appearance_bounds`); None: free.

    Returns
    -------
    AlbedoFit
    """
    t0 = time.perf_counter()
    _check_loss(loss, robust_scale)
    if not (np.isfinite(prior_weight) and prior_weight >= 0):
        raise InputError("prior_weight", f"must be finite and >= 0, got {prior_weight!r}")
    if isinstance(data, PixelSamples):
        if model is None or lighting is None:
            raise InputError("albedo model" if model is None else "lighting",
                             "fitting the albedo to PixelSamples needs the albedo model and the lighting")
        mean, basis, std = albedo_model_arrays(model)
        data._check_rows(mean, "albedo mean")
        offset, A = data.albedo_design(_lighting(lighting), mean, data.local_basis(basis, std))
        y, w0 = data.colors, _fixed_weights(weights, data.n_pixels) * data.weights
    else:
        if model is not None or lighting is not None:
            raise InputError("data", "with per-pixel arrays the irradiance and albedo rows are in the tuple")
        if not isinstance(data, (tuple, list)) or len(data) != 4:
            raise InputError("data", "expected PixelSamples or a tuple (colors, irradiance, mean, rows)")
        y, E, mean_px = _pixel_triple(tuple(data[:3]), "(colors, irradiance, mean)")
        rows = np.asarray(data[3], dtype=np.float64)
        if rows.ndim != 2 or rows.shape[0] != 3 * len(y) or not np.isfinite(rows).all():
            raise InputError("rows", f"expected finite (3k={3 * len(y)}, M) albedo rows, got {rows.shape}")
        offset, A = E * mean_px, rows * E.reshape(-1, 1)
        w0 = _fixed_weights(weights, len(y))
    if init is not None:
        init = np.asarray(init, dtype=np.float64)
        if init.shape != (A.shape[1],) or not np.isfinite(init).all():
            raise InputError("init", f"expected ({A.shape[1]},) finite coefficients, got {init.shape}")
    if bounds is not None and bounds.has_albedo and bounds.albedo_basis.shape[1] != A.shape[1]:
        raise InputError("bounds", f"albedo rows for {bounds.albedo_basis.shape[1]} coefficients, the model has "
                                   f"{A.shape[1]}")
    return _albedo_from_design(y, offset, A, w0, init, prior_weight=prior_weight, loss=loss,
                               robust_scale=robust_scale, iterations=iterations, tol=tol, t0=t0, bounds=bounds)


def bounded_solve_normal(H: np.ndarray, g: np.ndarray, C: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``argmin 1/2 x^T H x - g^T x`` subject to ``C x >= d`` (the normal equations ``H x = g``
    of a weighted solve, constrained)."""
    from scipy.linalg import cho_factor, cho_solve

    from ..solvers.constrained import quadratic_min_inequality

    # H is a Gram matrix: its scale is the pixels', so scale it to unit diagonal for the Cholesky
    s = 1.0 / np.sqrt(np.maximum(np.diag(H), 1e-300))
    Hs = H * s[:, None] * s[None, :]
    # Most solves of a fit touch no bound: the unconstrained point, computed as the constrained
    # solve computes it, is then its answer, and one product with C tells (scaling C and the
    # solver's row norms cost several times the solve itself, 100 times a frame).
    x = -cho_solve(cho_factor(Hs, lower=True, check_finite=False), -g * s, check_finite=False) * s
    if np.all(C @ x >= d):
        return x
    sol = quadratic_min_inequality(Hs, -g * s, C * s[None, :], d)
    return sol.x * s


def _lighting(coeffs) -> np.ndarray:
    from ..geometry import sh

    c = np.asarray(coeffs, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3 or not np.isfinite(c).all():
        raise InputError("lighting", f"expected finite (nb, 3) SH coefficients, got {c.shape}")
    sh.order_of(c.shape[0])
    return c
