"""One identity and albedo from several photos of one person (issue 19), as eos's multi-image fit.

The photos are the keyframes of the joint keyframe fit
(:func:`femtools.tracking.keyframes.fit_identity_keyframes`, K = every photo): one ``alpha`` and one
albedo shared by all, a pose, an expression ``beta`` and an SH lighting per photo, each photo in its
own camera (photos differ in size and focal length). The one Levenberg-Marquardt with the Schur
``linear_solve`` does the solve; this module only chooses its options, and gathers the result with
each photo's landmark RMS.

Photos have no depth: each photo's terms are then its landmarks (the 49 inner points, and the 17
contour points on the silhouette when the photo has them), the expression prior, and the identity
prior once for the shared ``alpha``. A photo that has depth (an RGB-D frame given as a photo) keeps
its depth term, as a keyframe of ``femtools track --identity keyframes`` does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, OptionsError
from ..fitting.appearance import AppearanceOptions
from ..fitting.landmarks_depth import LandmarksDepthOptions
from ..options import check_fields, opt
from ..rgbd.detect import DetectOptions

__all__ = ["PhotosOptions", "PhotoFit", "PhotosResult", "fit_photos", "photos_options_from_fit"]


@dataclass(frozen=True, kw_only=True)
class PhotosOptions:
    """Options of the multi-photo fit (``femtools fit BUILD PHOTOS_DIR OUT`` without ``--frame-index``)."""

    level: str = opt("full", "pyramid level the photos are fitted at: a vertex count (2000, 4000, 8000) or full; "
                             "the identity and albedo carry to every level unchanged")
    rounds: int = opt(4, "rounds of the joint fit: each re-makes every photo's contour picks (and depth pairs, "
                         "when a photo has depth), then runs the joint Levenberg-Marquardt steps", min=1)
    iterations: int = opt(8, "most Levenberg-Marquardt steps of the joint fit per round", min=1)
    identity_fit: LandmarksDepthOptions = opt(LandmarksDepthOptions(), "each photo's terms, and the fit of each "
                                                                       "photo alone that starts the joint fit")
    appearance: AppearanceOptions = opt(AppearanceOptions(order=2), "SH lighting per photo and the one albedo "
                                                                    "(order 2, as femtools fit's)")
    detect: DetectOptions = opt(DetectOptions(), "landmarks found on the way: dlib's detector for each photo that "
                                                 "has none when none are given")
    max_landmark_rms_px: float = opt(12.0, "the joint fit is diverged when a photo's final landmark RMS exceeds "
                                           "this, px of that photo scaled to 640 wide (as femtools fit's)", gt=0)

    def __post_init__(self):
        from ..fitting.build import level_key

        try:
            level_key(self.level)
        except Exception as exc:  # InputError -> options error, with its message
            raise OptionsError(f"level: {getattr(exc, 'problem', exc)}") from None
        check_fields(self)


def photos_options_from_fit(fit_options) -> PhotosOptions:
    """The multi-photo fit's options from ``femtools fit``'s (:class:`~femtools.fitting.fit.FitOptions`):
    its terms, ``use_depth``, ``iterations_no_depth``, ``coarse_distance_mm``, appearance and detect; the level
    is the last of its ``level_schedule`` (``auto``: :class:`PhotosOptions`' default)."""
    from dataclasses import replace

    lf = LandmarksDepthOptions()
    fit_o = replace(lf, terms=fit_options.terms, use_depth=fit_options.use_depth,
                    iterations_no_depth=fit_options.iterations_no_depth,
                    coarse_distance_mm=tuple(fit_options.coarse_distance_mm))
    last = fit_options.level_schedule[-1] if fit_options.level_schedule else "auto"
    kw = {} if last == "auto" else {"level": last}
    return PhotosOptions(identity_fit=fit_o, appearance=fit_options.appearance, detect=fit_options.detect,
                         max_landmark_rms_px=fit_options.max_landmark_rms_px, **kw)


@dataclass(frozen=True, eq=False)
class PhotoFit:
    """One photo's part of the joint fit.

    Attributes
    ----------
    index : int
        The photo's frame number in its folder.
    source : str
        The photo's file (or the frame's source).
    camera : Camera
        Its colour camera.
    R : (3, 3) float64
        Model-to-camera rotation.
    t : (3,) float64, mm
    beta : (K_exp,) float64
    sh : (nb, 3) float64 or None
        SH lighting (None without an albedo model).
    landmark_rms_px : float
        RMS reprojection error of the photo's valid inner landmarks at the joint fit, px.
    n_landmarks : int
        Valid inner landmarks of the photo.
    start_landmark_rms_px : float
        The same of the photo's fit alone (the joint fit's start), px.
    """

    index: int
    source: str
    camera: object
    R: np.ndarray
    t: np.ndarray
    beta: np.ndarray
    sh: np.ndarray | None
    landmark_rms_px: float
    n_landmarks: int
    start_landmark_rms_px: float = float("nan")

    def vertices(self, model, alpha) -> np.ndarray:
        """The photo's posed mesh ``(n, 3)`` mm in its camera, for any level of the model."""
        return model.synthesize(alpha, self.beta) @ self.R.T + self.t

    def record(self) -> dict:
        """JSON-ready figures (photos.json)."""
        from ..geometry.rotations import matrix_rotvec

        return {"index": int(self.index), "source": self.source, "camera": self.camera.to_json(),
                "landmark_rms_px": self.landmark_rms_px, "start_landmark_rms_px": self.start_landmark_rms_px,
                "n_landmarks": int(self.n_landmarks), "R": self.R.tolist(), "rotvec": matrix_rotvec(self.R).tolist(),
                "t_mm": self.t.tolist(), "beta": self.beta.tolist(),
                "sh": None if self.sh is None else np.asarray(self.sh).tolist()}


@dataclass(frozen=True, eq=False)
class PhotosResult:
    """Result of :func:`fit_photos`.

    Attributes
    ----------
    alpha : (K_id,) float64
        The identity shared by the photos.
    albedo_coeffs : (M,) float64 or None
        The shared albedo, in albedo standard deviations (None without an albedo model).
    photos : tuple of PhotoFit
    level : str
        The level fitted.
    seconds : float
    convergence : dict
        The joint solve's figures: ``lm_steps``, ``cost_start`` and ``cost_end`` (chi^2 / 2), ``rounds``,
        ``reason`` (why its rounds stopped), ``schur_solve_ms``.
    """

    alpha: np.ndarray
    albedo_coeffs: np.ndarray | None
    photos: tuple
    level: str
    seconds: float
    convergence: dict = field(default_factory=dict)

    @property
    def landmark_rms_px(self) -> float:
        """RMS over every photo's valid inner landmarks, px."""
        n = np.array([p.n_landmarks for p in self.photos], float)
        e = np.array([p.landmark_rms_px for p in self.photos], float)
        return float(np.sqrt((n * e ** 2).sum() / max(n.sum(), 1.0)))

    def neutral_vertices(self, model) -> np.ndarray:
        """The identity at the neutral expression (``beta = U_exp[0]``), ``(n, 3)`` mm, model frame."""
        return model.synthesize(self.alpha, model.U_exp[0])

    def albedo(self, albedo_model) -> np.ndarray | None:
        """Per-vertex albedo ``(n, 3)`` RGB in [0, 1] units of ``albedo_model`` (None without one)."""
        if self.albedo_coeffs is None or albedo_model is None:
            return None
        from ..fitting.appearance_linear import albedo_vertices

        return albedo_vertices(albedo_model, self.albedo_coeffs)

    def summary(self) -> dict:
        """JSON-ready figures (no arrays)."""
        return {"photos": len(self.photos), "level": self.level, "landmark_rms_px": self.landmark_rms_px,
                "worst_landmark_rms_px": max(p.landmark_rms_px for p in self.photos),
                "seconds": round(self.seconds, 3), **self.convergence}


def _landmark_rms(level, frame, R, t, alpha, beta) -> tuple[float, int]:
    """RMS reprojection error of the frame's valid inner landmarks at a fit, px, and their count."""
    from ..fitting.init import inner_landmarks

    L = inner_landmarks(frame)
    ok = np.isfinite(L).all(axis=1)
    lv = np.asarray(level.semantics.landmarks, np.int64)
    X = level.model.synthesize(alpha, beta)[lv[ok]] @ np.asarray(R).T + np.asarray(t)
    d = frame.color_camera.project(X) - L[ok]
    return float(np.sqrt((d ** 2).sum(axis=1).mean())) if ok.any() else float("nan"), int(ok.sum())


def fit_photos(build, frames, options: PhotosOptions | None = None) -> PhotosResult:
    """One identity and albedo from several photos of one person (module docstring).

    Parameters
    ----------
    build : FitBuild
        An opened build (:func:`femtools.fitting.build.load_fit_build`) with ``options.level``.
    frames : sequence of Frame
        The photos, each with its own colour camera and at least 6 valid inner landmarks (depth
        all NaN for a photo).
    options : PhotosOptions, optional

    Returns
    -------
    PhotosResult

    Raises
    ------
    InputError
        No photos; a photo without landmarks or with fewer than 6 valid inner ones (naming it).
    """
    from .keyframes import fit_identity_keyframes
    from .options import TrackOptions

    t0 = time.perf_counter()
    o = options or PhotosOptions()
    if not isinstance(o, PhotosOptions):
        raise OptionsError(f"options must be PhotosOptions, got {type(o).__name__}")
    frames = list(frames)
    if not frames:
        raise InputError("photos", "no photos to fit")
    level = build.level(o.level)
    to = TrackOptions(level=o.level, identity="keyframes", keyframes=len(frames), identity_rounds=o.rounds,
                      identity_iterations=o.iterations, identity_fit=o.identity_fit, appearance=o.appearance)
    ident = fit_identity_keyframes(level, frames, to)
    photos = []
    for i, fr in enumerate(frames):
        rms, n = _landmark_rms(level, fr, ident.R[i], ident.t[i], ident.alpha, ident.beta[i])
        start = ident.info.get("start_landmark_rms_px", [None] * len(frames))[i]
        photos.append(PhotoFit(index=int(fr.index), source=str(fr.source), camera=fr.color_camera,
                               R=np.array(ident.R[i]), t=np.array(ident.t[i]), beta=np.array(ident.beta[i]),
                               sh=None if ident.sh[i] is None else np.array(ident.sh[i]), landmark_rms_px=rms,
                               n_landmarks=n, start_landmark_rms_px=float("nan") if start is None else start))
    conv = {k: ident.info[k] for k in ("lm_steps", "cost_start", "cost_end", "rounds", "reason", "converged",
                                        "schur_solve_ms")
            if k in ident.info}
    return PhotosResult(alpha=np.array(ident.alpha), albedo_coeffs=None if ident.albedo_coeffs is None else
                        np.array(ident.albedo_coeffs), photos=tuple(photos), level=level.name,
                        seconds=time.perf_counter() - t0, convergence=conv)
