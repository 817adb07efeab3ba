"""The identity and albedo a sequence is tracked with (paper III-B): from its first frame.

"The identity and texture parameters are determined in the first input frame using the face
reconstruction algorithm" (III-A): landmarks + depth for pose, ``alpha`` and ``beta``
(:func:`femtools.fitting.landmarks_depth.fit_landmarks_depth`), then the SH lighting and the
albedo by linear fits on the pixels of the fitted mesh (:func:`femtools.fitting.appearance.fit_appearance`).
:func:`fit_identity_first` is that, behind one function so the tracker does not care how the
single-frame fit is made. The joint fit over K keyframes (the paper's future work) is in
:mod:`.keyframes`; both return an :class:`Identity`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Identity", "fit_identity_first", "fit_frame_appearance", "frame_samples"]


@dataclass(frozen=True, eq=False)
class Identity:
    """What a sequence is tracked with.

    Attributes
    ----------
    alpha : (K_id,) float64
    albedo_coeffs : (M,) float64 or None
        In albedo standard deviations (None without an albedo model).
    method : str
        ``"first"`` or ``"keyframes"``.
    frames : tuple of int
        Frame numbers it was fitted on.
    R, t, beta, sh : tuple of arrays
        Each identity frame's pose (colour camera), expression and SH lighting ``(nb, 3)``.
    seconds : float
    info : dict
        JSON-ready figures of the fit (iterations, energies, RMS).
    """

    alpha: np.ndarray
    albedo_coeffs: np.ndarray | None
    method: str
    frames: tuple
    R: tuple
    t: tuple
    beta: tuple
    sh: tuple
    seconds: float = 0.0
    info: dict = field(default_factory=dict)

    def summary(self) -> dict:
        return {"method": self.method, "frames": [int(f) for f in self.frames], "seconds": round(self.seconds, 3),
                **self.info}


def frame_samples(level, frame, R, t, alpha, beta, options):
    """The pixels of an identity frame's lighting and albedo fit, taken as ``femtools fit`` takes them
    (:func:`~femtools.fitting.appearance_pixels.face_samples`), with its occlusion test and pixel budget
    (``occlusion_mm`` and ``appearance_max_pixels`` of :class:`~femtools.fitting.fit.FitOptions`).

    Parameters
    ----------
    level : FitLevel
    frame : Frame
    R, t, alpha, beta : arrays
        The frame's fitted pose (colour camera, mm), identity and expression.
    options : AppearanceOptions
        Its ``shading``, and its ``order`` for the occlusion test's fallback.

    Returns
    -------
    PixelSamples
    """
    from ..fitting.appearance_pixels import face_samples
    from ..fitting.fit import FitOptions

    fit = FitOptions()
    return face_samples(level, frame, R, t, alpha, beta, options, occlusion_mm=fit.occlusion_mm,
                        max_pixels=fit.appearance_max_pixels)


def _contour_mode(options):
    """``options.identity_fit`` with the track's ``terms.contour_mode`` when that is not ``auto``."""
    from dataclasses import replace

    mode, fit = options.terms.contour_mode, options.identity_fit
    return fit if mode == "auto" else replace(fit, terms=replace(fit.terms, contour_mode=mode))


def fit_frame_appearance(level, frame, R, t, alpha, beta, options, *, albedo_coeffs=None, lighting=None):
    """Lighting and albedo of one frame with the geometry fixed, on the pixels of :func:`frame_samples`.

    Returns
    -------
    AppearanceFit
    """
    from ..fitting.appearance import fit_appearance

    samples = frame_samples(level, frame, R, t, alpha, beta, options)
    return fit_appearance(samples, level.albedo, options, albedo_coeffs=albedo_coeffs, lighting=lighting,
                          bound_vertices=level.face_region)


def fit_identity_first(level, frame, options, *, build=None) -> Identity:
    """Identity and albedo from one frame (paper III-A on the first frame; module docstring).

    Parameters
    ----------
    level : FitLevel
        The level tracked (the identity is fitted on it: its parameters carry to every level).
    frame : Frame
        With at least 6 valid inner landmarks.
    options : TrackOptions
        ``identity_source``; ``identity_fit`` (landmarks + depth) and ``appearance`` are used at the level.
    build : FitBuild, optional
        Needed for ``identity_source="fit"``: the whole one-frame fit
        (:func:`femtools.fitting.fit.fit_frame`, coarse to fine over the build's levels, with the
        photometric refinement), whose alpha, albedo coefficients and pose carry to the tracked
        level unchanged (level vertices are rows of the full model).

    Returns
    -------
    Identity
    """
    from ..fitting.landmarks_depth import fit_landmarks_depth

    t0 = time.perf_counter()
    if options.identity_source == "fit" and build is not None:
        from dataclasses import replace as _replace

        from ..fitting.fit import FitOptions, fit_frame

        # a colour-only source (photo, video) has no depth to lose: its fit is not unreliable for that
        fo = FitOptions(appearance=_replace(FitOptions().appearance, order=options.appearance.order),
                        use_depth=not getattr(frame, "color_only", False),
                        terms=_replace(FitOptions().terms, contour_mode=options.terms.contour_mode))
        r = fit_frame(build, frame, fo)
        info = {"landmark_rms_px": r.landmark_rms_px, "depth_rms_mm": r.depth_rms_mm, "status": r.status,
                "reason": r.reason, "warnings": list(r.warnings), "levels": [lv.level for lv in r.levels]}
        return Identity(alpha=np.array(r.alpha), albedo_coeffs=None if r.albedo_coeffs is None else np.array(r.albedo_coeffs),
                        method="first", frames=(frame.index,), R=(np.array(r.R),), t=(np.array(r.t),),
                        beta=(np.array(r.beta),), sh=(None if r.sh is None else np.array(r.sh),),
                        seconds=time.perf_counter() - t0, info=info)
    fit = fit_landmarks_depth(level.model, frame, level.semantics, _contour_mode(options))
    coeffs, sh, app_info = None, None, {}
    if level.albedo is not None:
        app = fit_frame_appearance(level, frame, fit.R, fit.t, fit.alpha, fit.beta, options.appearance)
        coeffs, sh = np.array(app.albedo_coeffs), np.array(app.sh)
        app_info = {"appearance_passes": app.passes, "color_rms": app.albedo.residual_rms}
    info = {"landmark_rms_px": fit.landmark_rms_px, "depth_rms_mm": fit.depth_rms_mm, "iterations": fit.iterations,
            "converged": fit.converged, **app_info}
    return Identity(alpha=np.array(fit.alpha), albedo_coeffs=coeffs, method="first", frames=(frame.index,),
                    R=(np.array(fit.R),), t=(np.array(fit.t),), beta=(np.array(fit.beta),), sh=(sh,),
                    seconds=time.perf_counter() - t0, info=info)
