"""Lighting and albedo of one frame (paper III-A, the fit's stages 3 and 4): linear solves.

With the geometry fixed (pose and shape from the landmark + depth stages), the colour of a
pixel is bilinear in the lighting ``l`` (RGB spherical harmonics, :mod:`femtools.geometry.sh`)
and the albedo coefficients ``c`` (the transferred BFM PCA, ``a = mean + basis diag(std) c``):
linear in each for the other fixed (:mod:`.appearance_pixels`). So

1. :func:`fit_lighting`: ``l`` by linear least squares with the albedo fixed (the mean albedo in
   the first pass, as the paper), 1st order (4 bands per channel, the paper) or 2nd (9);
2. :func:`fit_albedo`: ``c`` by linear least squares with the lighting fixed and the prior;
3. :func:`fit_appearance`: the two alternated a few times.

Energy
------
Per pixel ``i`` with fixed weight ``w0_i`` (a mask or confidence), observed colour ``y_i`` and
RGB residual ``r_i = y_i - model_i``::

    E(l, c) = s^2 sum_i w0_i rho(|r_i|^2 / s^2) / sum_i w0_i |y_i|^2  +  prior_weight |c|^2

``rho`` is a robust loss of :mod:`femtools.solvers.lm` (scipy's ``huber``, ``soft_l1``,
``cauchy``, or ``linear`` for plain least squares) on the *RGB norm* of the residual: a specular
highlight or a cast shadow spoils all three channels of a pixel at once. It is minimised by
iteratively reweighted least squares (IRLS): weights ``w0_i rho'(|r_i|^2 / s^2)``, then the
weighted linear solve, repeated. ``rho(z)`` is concave in ``z`` for these losses, so each
reweighted solve does not increase ``E`` (a majorise-minimise step) at a fixed scale ``s``.

The data term is the squared residual *relative to the colour's own power*: it does not grow
with the number of pixels, so ``prior_weight`` means the same at every image size of the
pyramid, and it does not change when the whole image is ``g`` times brighter, so neither do the
fitted albedo coefficients (below). For the linear loss, one standard deviation of an albedo
coefficient costs as much as an RMS residual of ``sqrt(prior_weight)`` times the RMS colour.
``s`` is in colour units; ``robust_scale=0`` chooses it from the data: ``2 x`` the median RGB
residual norm of the current fit, floored at 1/255 (one 8-bit level), re-estimated at every
IRLS iteration.

The scale ambiguity between albedo and lighting
-----------------------------------------------
An albedo ``s a`` under the lighting ``l / s`` renders the same image as ``a`` under ``l``. It is
pinned by the albedo model and its prior, not by a constraint on the lighting:

- the albedo is always ``mean + basis diag(std) c``: the model's mean enters with the fixed
  factor 1, and ``c ~ N(0, I)`` has the prior ``prior_weight |c|^2``. Scaling the albedo by ``s``
  needs ``(s - 1) mean`` from the components; the mean lies mostly outside their span (89 % of
  its norm for the default build's model), and its in-span part costs ``|c| ~ 97`` per unit of
  ``s`` there, so the prior fixes the albedo's overall level at the mean's;
- the lighting has no prior: an overall brightness (exposure, light intensity) goes into all
  the bands alike, and the ``l = 0`` band carries it, ``l_0 Y_0`` being the irradiance averaged
  over all directions. Its ratio to the other bands (the light's direction and shape) does not
  depend on the brightness.

So an image ``g`` times brighter is fitted by the same ``c`` and ``g l`` (tested; exactly so at
any ``prior_weight``, the data term being relative to the colour), and of several
(albedo, lighting) pairs that render the image, the fit returns the one with the smallest
``|c|``. Where the components *can* scale the albedo (a model whose span holds the mean), those
pairs form a valley of equal data cost with the prior as its only slope; alternation moves along
such a valley slowly and stops short of the prior's minimum (seen on a sphere whose model
has the mean as a component, at small ``prior_weight``: BENCHMARKS.md, "one-off measurements").
The transferred BFM model is not like that (above).

Levels
------
The SH coefficients are in camera axes and the albedo coefficients index the same components at
every pyramid level (a level's albedo model holds rows of the full one), so ``l`` and ``c`` carry
from level to level unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from ..arrays import readonly_copy
from ..errors import InputError, OptionsError
from ..options import opt
from ..solvers.losses import LOSSES, Loss
from .appearance_bounds import AppearanceBounds, appearance_bounds
from .appearance_linear import (
    AlbedoFit,
    LightingFit,
    _albedo_from_design,
    _lighting_from_design,
    _matvec,
)
from .appearance_pixels import SHADINGS, PixelSamples, albedo_model_arrays

__all__ = ["AppearanceOptions", "AppearanceFit", "fit_appearance"]


@dataclass(frozen=True, kw_only=True)
class AppearanceOptions:
    """Lighting and albedo fit (stages 3 and 4 of ``femtools fit``)."""

    order: int = opt(1, "SH order of the lighting: 1 (the paper's, 4 coefficients per channel) or 2 (9)", min=1, max=2)
    loss: Loss = opt(
        "cauchy", "robust loss on each pixel's RGB residual norm (IRLS), against highlights and shadows")
    robust_scale: float = opt(0.0, "inlier scale of the robust loss, colour units; 0: 2 x the median "
                                   "residual norm of the current fit, at least 1/255", min=0)
    irls_iterations: int = opt(10, "most reweighted solves of the first lighting step, which rejects the "
                                   "outliers starting from the plain least-squares fit", min=1)
    step_irls_iterations: int = opt(2, "most reweighted solves of every later lighting or albedo step: each "
                                       "starts from the current fit and each solve lowers the energy, so the "
                                       "passes need only a few", min=1)
    irls_tol: float = opt(1e-6, "a solve's reweighting stops when no coefficient moves by more than this, "
                                "relative to the largest", min=0)
    prior_weight: float = opt(1e-6, "weight of the albedo prior |c|^2 (c in standard deviations) against "
                                    "the squared RGB residual relative to the squared colour", min=0)
    alternations: int = opt(4, "most lighting-then-albedo passes", min=1)
    tol: float = opt(5e-4, "the passes stop when the model colour changes by less than this RMS "
                           "fraction of the colour", min=0)
    shading: Literal["vertex", "pixel"] = opt(
        "vertex", "image formation: vertex (shade the vertices, interpolate: the renderer's) or pixel "
                  "(shade the interpolated albedo with the hit normal)")
    joint_iterations: int = opt(
        8, "most Gauss-Newton steps on lighting and albedo together after the alternation, which crawls along the "
           "directions the two share; 0: the alternation alone", min=0)
    joint_tol: float = opt(1e-4, "the joint steps stop when the energy falls by less than this fraction", min=0)
    light_normals: int = opt(
        4096, "camera-facing normals (an even sample of the hemisphere towards the camera) at which every "
             "channel's irradiance is kept >= 0 in every solve; 0: the light is unconstrained", min=0)
    albedo_in_range: bool = opt(
        True, "keep the albedo within [0, 1] in every channel at the face's vertices in every solve; false: "
              "the albedo coefficients are bounded by their prior alone")

    def __post_init__(self):
        if self.order not in (1, 2):
            raise OptionsError(f"order must be 1 or 2, got {self.order!r}")
        if self.loss not in LOSSES:
            raise OptionsError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if self.shading not in SHADINGS:
            raise OptionsError(f"shading must be one of {SHADINGS}, got {self.shading!r}")
        if not (self.robust_scale >= 0 and self.prior_weight >= 0 and self.irls_tol >= 0 and self.tol >= 0):
            raise OptionsError("robust_scale, prior_weight, irls_tol and tol must be >= 0")
        if min(self.irls_iterations, self.step_irls_iterations, self.alternations) < 1:
            raise OptionsError("irls_iterations, step_irls_iterations and alternations must be >= 1")
        if not isinstance(self.joint_iterations, (int, np.integer)) or self.joint_iterations < 0 \
                or not self.joint_tol >= 0:
            raise OptionsError("joint_iterations must be an integer >= 0 and joint_tol >= 0")
        if not isinstance(self.light_normals, (int, np.integer)) or not (self.light_normals == 0
                                                                          or self.light_normals >= 16):
            raise OptionsError(f"light_normals must be 0 (no constraint) or an integer >= 16, got {self.light_normals!r}")


@dataclass(frozen=True, eq=False)
class AppearanceFit:
    """Result of :func:`fit_appearance`: the last lighting and albedo solves, and the passes.

    Attributes
    ----------
    lighting : LightingFit
    albedo : AlbedoFit
        After joint steps (``options.joint_iterations > 0``) their ``coeffs``, ``energy``,
        ``weights``, ``residual_rms``, ``inlier_rms`` and ``scale`` are the joint fit's; the
        other fields (``iterations``, ``energy_history``, ``condition``, ``converged``) describe
        the alternation's last solve.
    energy_history : tuple of float
        The module's energy (data + prior) after each solve, lighting and albedo alternately
        (at each solve's robust scale; comparable from solve to solve when ``robust_scale > 0``),
        then after each accepted joint step (at the robust scale of the joint steps' start).
    color_change : tuple of float
        RMS change of the model colour over each pass of the alternation, as a fraction of the
        RMS colour.
    passes : int
        Passes of the alternation.
    converged : bool
        The last pass changed the colour by less than ``options.tol``, or a joint step lowered
        the energy by less than ``options.joint_tol``.
    options : AppearanceOptions
    timings : dict
        ``lighting_ms`` and ``albedo_ms`` (lists, one per pass), ``joint_ms`` (0 without joint
        steps), ``total_ms``.
    """

    lighting: LightingFit
    albedo: AlbedoFit
    energy_history: tuple
    color_change: tuple
    passes: int
    converged: bool
    options: AppearanceOptions
    timings: dict = field(default_factory=dict)

    @property
    def sh(self) -> np.ndarray:
        """(nb, 3) float64: the fitted SH lighting."""
        return self.lighting.coeffs

    @property
    def albedo_coeffs(self) -> np.ndarray:
        """(M,) float64: the fitted albedo coefficients, in standard deviations."""
        return self.albedo.coeffs


def fit_appearance(samples: PixelSamples, model, options: AppearanceOptions | None = None, *,
                   lighting: np.ndarray | None = None, albedo_coeffs: np.ndarray | None = None,
                   bound_vertices: np.ndarray | None = None, bound_model=None) -> AppearanceFit:
    """Lighting and albedo of one frame: :func:`fit_lighting` and :func:`fit_albedo` alternated.

    Each pass fits the lighting with the current albedo (the mean in the first pass, as the
    paper), then the albedo coefficients under that lighting, each step starting from the
    current values (so at a fixed robust scale no pass increases the energy). Only the first
    lighting step starts from a plain least-squares fit and reweights up to
    ``options.irls_iterations`` times; every other step does ``options.step_irls_iterations``
    reweighted solves at most. It stops after
    ``options.alternations`` passes, or when a pass changes the model colour by less than
    ``options.tol`` (RMS, relative). The scale ambiguity is pinned as the module docstring says.

    Parameters
    ----------
    samples : PixelSamples
        The frame's pixels and the geometry of the fitted mesh (:func:`~.appearance_pixels.face_samples`); their
        ``shading`` is replaced by ``options.shading`` if it differs.
    model : AlbedoModel or (mean, basis, std)
        On the rendered mesh's vertices (a pyramid level's model at that level).
    options : AppearanceOptions, optional
    lighting : (nb, 3) float, optional
        Start of the first lighting solve (e.g. the previous level's or frame's fit); its order
        must be ``options.order``.
    albedo_coeffs : (M,) float, optional
        Albedo of the first pass instead of the mean (e.g. the previous level's fit).
    bound_vertices : (n,) bool or (v,) int, optional
        The vertices whose albedo ``options.albedo_in_range`` keeps in [0, 1] (the level's
        ``face_region``); None: the vertices the pixels touch.
    bound_model : AlbedoModel or (mean, basis, std), optional
        The model ``bound_vertices`` index, with the same components as ``model`` (the full
        level's, whose rows a pyramid level's model holds: the coefficients mean the same);
        None: ``model``.

    Returns
    -------
    AppearanceFit

    Raises
    ------
    InputError
        Besides bad inputs: the albedo mean lies outside [0, 1] at a bounded vertex (no albedo
        of the model is then in range to start from).
    """
    t_start = time.perf_counter()
    o = options if options is not None else AppearanceOptions()
    samples, (mean, basis, std), l, c = _checked_inputs(samples, model, o, lighting, albedo_coeffs)
    B = samples.local_basis(basis, std)  # (u, 3, M): the only part of the model the passes read
    mean_local = mean[samples.barycentric.vertices]
    if bound_model is None:
        bm = (mean, basis, std)
    else:
        bm = albedo_model_arrays(bound_model)
        if bm[1].shape[1] != basis.shape[1]:
            raise InputError("bound_model", f"{bm[1].shape[1]} albedo components, the fitted model has {basis.shape[1]}")
    bounds = appearance_bounds(o, *bm, samples.barycentric.vertices if bound_vertices is None else bound_vertices)
    alt = _alternate(samples, mean, mean_local, B, l, c, o, bounds)
    lf, af, energies, converged, t_joint = alt.lighting, alt.albedo, list(alt.energies), alt.converged, 0.0
    if o.joint_iterations > 0:
        t0 = time.perf_counter()
        lf, af, joint_energies, joint_converged = _joint(samples, mean, mean_local, B, alt, o, bounds)
        energies.extend(joint_energies)
        converged = converged or joint_converged
        t_joint = (time.perf_counter() - t0) * 1e3
    timings = {"lighting_ms": alt.t_light, "albedo_ms": alt.t_albedo, "joint_ms": t_joint,
               "total_ms": (time.perf_counter() - t_start) * 1e3}
    return AppearanceFit(lighting=lf, albedo=af, energy_history=tuple(energies), color_change=tuple(alt.changes),
                         passes=len(alt.changes), converged=converged, options=o, timings=timings)


def _checked_inputs(samples, model, o: AppearanceOptions, lighting, albedo_coeffs):
    """:func:`fit_appearance`'s inputs checked: ``samples`` (with ``o.shading``), the albedo
    model's ``(mean, basis, std)``, the start lighting ``l (nb, 3)`` or None and the start albedo
    ``c (M,)`` (zeros: the mean), both float64.

    Raises
    ------
    InputError
        ``samples`` is not :class:`PixelSamples`, the model's rows are not the samples' mesh's,
        or a start has the wrong shape or is not finite.
    """
    from ..geometry import sh

    if not isinstance(samples, PixelSamples):
        raise InputError("samples", f"expected PixelSamples (pixel_samples(render, F, image)), "
                                    f"got {type(samples).__name__}")
    if samples.shading != o.shading:
        samples = replace(samples, shading=o.shading)
    mean, basis, std = albedo_model_arrays(model)
    samples._check_rows(mean, "albedo mean")
    M, nb = basis.shape[1], sh.n_bands(o.order)
    c = np.zeros(M) if albedo_coeffs is None else np.asarray(albedo_coeffs, dtype=np.float64)
    if c.shape != (M,) or not np.isfinite(c).all():
        raise InputError("albedo_coeffs", f"expected ({M},) finite coefficients, got {c.shape}")
    l = None if lighting is None else np.asarray(lighting, dtype=np.float64)
    if l is not None and (l.shape != (nb, 3) or not np.isfinite(l).all()):
        raise InputError("lighting", f"expected ({nb}, 3) finite SH coefficients (order {o.order}), got {l.shape}")
    return samples, (mean, basis, std), l, c


@dataclass(frozen=True, eq=False)
class _Alternation:
    """What the alternation of :func:`fit_appearance` ended with.

    Attributes
    ----------
    lighting : LightingFit
    albedo : AlbedoFit
        The last solves.
    l : (nb, 3) float64
    c : (M,) float64
        Their coefficients.
    energies : list of float
        The energy after each solve, lighting and albedo alternately.
    changes : list of float
        RMS change of the model colour over each pass, relative to the RMS colour.
    converged : bool
        The last pass changed the colour by less than ``options.tol``.
    t_light, t_albedo : list of float
        Milliseconds of each pass's lighting and albedo solves.
    """

    lighting: LightingFit
    albedo: AlbedoFit
    l: np.ndarray
    c: np.ndarray
    energies: list
    changes: list
    converged: bool
    t_light: list
    t_albedo: list


def _alternate(samples: PixelSamples, mean: np.ndarray, mean_local: np.ndarray, B: np.ndarray,
               l: np.ndarray | None, c: np.ndarray, o: AppearanceOptions,
               bounds: AppearanceBounds | None = None) -> _Alternation:
    """The lighting and albedo solves alternated (:func:`fit_appearance`'s passes).

    Parameters
    ----------
    samples : PixelSamples
    mean : (n, 3) float64
        Albedo mean on the mesh's vertices.
    mean_local : (u, 3) float64
        The same on the samples' touched vertices.
    B : (u, 3, M) float64
        ``basis diag(std)`` on the touched vertices.
    l : (nb, 3) float64 or None
        Start lighting (None: the first solve starts from plain least squares).
    c : (M,) float64
        Start albedo coefficients.
    o : AppearanceOptions
    bounds : AppearanceBounds or None
        The constraints every solve keeps.

    Returns
    -------
    _Alternation
    """
    y, w0, M = samples.colors, samples.weights, B.shape[2]
    robust = dict(loss=o.loss, robust_scale=o.robust_scale, tol=o.irls_tol, bounds=bounds)
    energies, changes, t_light, t_albedo = [], [], [], []
    previous, converged = None, False
    for _ in range(o.alternations):
        t0 = time.perf_counter()
        G = samples.lighting_design(mean_local + _matvec(B.reshape(-1, M), c).reshape(-1, 3), o.order,
                                     local=True)
        first = l is None
        lf = _lighting_from_design(y, G, w0, l, order=o.order, t0=t0, **robust,
                                   iterations=o.irls_iterations if first else o.step_irls_iterations)
        l = lf.coeffs
        energies.append(lf.energy + o.prior_weight * float(c @ c))
        t1 = time.perf_counter()
        t_light.append((t1 - t0) * 1e3)
        offset, A = samples.albedo_design(l, mean, B)
        if previous is None:
            previous = offset + _matvec(A, c).reshape(-1, 3)
        af = _albedo_from_design(y, offset, A, w0, c, prior_weight=o.prior_weight,
                                 iterations=o.step_irls_iterations, t0=t1, **robust)
        c = np.array(af.coeffs)
        energies.append(af.energy)
        t_albedo.append((time.perf_counter() - t1) * 1e3)
        color = offset + _matvec(A, c).reshape(-1, 3)
        changes.append(float(np.sqrt(np.mean((color - previous) ** 2) / max(np.mean(color ** 2), 1e-300))))
        previous = color
        if changes[-1] <= o.tol:
            converged = True
            break
    return _Alternation(lighting=lf, albedo=af, l=l, c=c, energies=energies, changes=changes, converged=converged,
                        t_light=t_light, t_albedo=t_albedo)


def _joint(samples: PixelSamples, mean: np.ndarray, mean_local: np.ndarray, B: np.ndarray, alt: _Alternation,
           o: AppearanceOptions, bounds: AppearanceBounds | None = None) -> tuple[LightingFit, AlbedoFit, tuple, bool]:
    """The joint steps on lighting and albedo from the alternation's end (:mod:`.appearance_joint`).

    Returns
    -------
    lighting : LightingFit
    albedo : AlbedoFit
        The alternation's last solves with the joint fit's coefficients, energies, weights and
        residual figures (:class:`AppearanceFit`).
    energies : tuple of float
        The energy after each accepted joint step.
    converged : bool
        A joint step lowered the energy by less than ``options.joint_tol``.
    """
    from .appearance_joint import refine_joint

    l, c, info = refine_joint(samples, samples.colors, samples.weights, mean, mean_local, B, np.array(alt.l), alt.c,
                              order=o.order, prior_weight=o.prior_weight, loss=o.loss, robust_scale=o.robust_scale,
                              iterations=o.joint_iterations, tol=o.joint_tol, bounds=bounds)
    common = {k: info[k] for k in ("residual_rms", "inlier_rms", "scale")}
    common["weights"] = readonly_copy(info["weights"])
    lf = replace(alt.lighting, coeffs=readonly_copy(l), energy=info["data_energy"], **common)
    af = replace(alt.albedo, coeffs=readonly_copy(c), energy=info["energy"],
                 prior_energy=o.prior_weight * float(c @ c), **common)
    return lf, af, info["energy_history"][1:], info["converged"]
