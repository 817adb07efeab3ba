"""The whole one-frame fit (paper III-A), coarse-to-fine over the resolution pyramid.

Stages, in the paper's order, at every level of the schedule:

1. landmarks + depth + priors, with the 17 contour landmarks as point-to-line residuals on the
   silhouette vertices (:func:`~.landmarks_depth.fit_landmarks_depth`: joint LM on pose,
   ``alpha``, ``beta``, analytic Jacobians);
2. the contours are part of stage 1's energy (its ``terms.use_contours``): they re-select their
   silhouette vertex each round, as the depth pairs are re-associated;
3. and 4. SH lighting and albedo, linear solves alternated (:func:`~.appearance.fit_appearance`);
5. photometric refinement of pose and shape against the colour with lighting and albedo fixed,
   keeping the landmark and depth terms (:func:`~.photometric.refine_photometric`).

Hierarchy
---------
The schedule pairs each mesh level with an image-pyramid level (:mod:`.frame_pyramid`), by
default 2K at 160x120, then 4K at 640x480: 8K and the full model, at 640x480 too, are left out by
``auto`` (:meth:`FitOptions.schedule`), as on the same image they cost up to twice the time for a
few hundredths of a millimetre of median error (BENCHMARKS.md, "fit: the whole one-frame fit",
"Schedule"); ``--level-schedule 2000,4000,full --image-widths 160,320,640``
runs them. The fitted parameters are the full model's whichever level fitted them last: the
levels' vertices are rows of the full model (the pyramid's ``level_to_full``), and the albedo levels hold rows of the
full albedo model, so **every parameter carries from level to level unchanged**: the pose (camera
axes), ``alpha`` and ``beta`` (weights of the same core), the albedo coefficients (of the same
components) and the SH coefficients (camera axes). A level starts where the previous one ended,
without conversion; only the first level starts from the rigid initialisation (Umeyama on the
depth-lifted landmarks, or PnP without depth), and only it runs the coarse rejection rounds.

Divergence
----------
A fit whose parameters are not finite, or whose final landmark RMS (in px of a 640-wide image)
or depth RMS exceeds ``max_landmark_rms_px`` / ``max_depth_rms_mm``, has ``status="diverged"``:
``femtools fit`` still writes its record (for inspection), marks it so, and exits with status 4.

Reliability
-----------
A fit whose data disagree (the depth far from where the landmarks put the face, few of the
face's pixels paired with the depth, colour without face texture) or that lost a term it was
asked for (no valid depth, no depth pair left, no contour landmarks, no lighting) has
``status="unreliable"`` and says why in ``warnings`` (:mod:`.checks`); ``femtools fit`` writes
it, marks it so, and exits with status 5. Depth evidently in 1/10 mm or centimetres is refused
before the fit.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, NoDataError, OptionsError
from ..rgbd.photos import has_depth
from .build import FULL, FitBuild
from .fit_options import FitOptions, _resolve, image_scale  # noqa: F401 (re-exported: fit.FitOptions, fit.image_scale)
from .landmarks_depth import LandmarksDepthOptions, StageFit

__all__ = ["FitOptions", "LevelFit", "FitResult", "fit_frame", "check_frame"]

STATUSES = ("converged", "not_converged", "unreliable", "diverged")


@dataclass(frozen=True, eq=False)
class LevelFit:
    """What one level of the schedule did.

    Attributes
    ----------
    level : str
    n_vertices : int
    image_size : (int, int)
        Width, height of the image-pyramid level.
    stage1 : StageFit
    appearance : AppearanceFit or None
    photometric : StageFit or None
    timings : dict
        Seconds of ``pyramid`` (image level), ``stage1``, ``appearance``, ``photometric``.
    """

    level: str
    n_vertices: int
    image_size: tuple
    stage1: StageFit
    appearance: object = None
    photometric: StageFit | None = None
    timings: dict = field(default_factory=dict)

    @property
    def last(self) -> StageFit:
        return self.photometric if self.photometric is not None else self.stage1

    def summary(self) -> dict:
        out = {"level": self.level, "n_vertices": self.n_vertices, "image_size": list(self.image_size),
               "timings_s": {k: round(v, 4) for k, v in self.timings.items()}, "stage1": self.stage1.summary()}
        if self.appearance is not None:
            a = self.appearance
            out["appearance"] = {"passes": a.passes, "converged": a.converged,
                                 "energy_history": [float(e) for e in a.energy_history],
                                 "n_pixels": int(a.lighting.n_pixels) if hasattr(a.lighting, "n_pixels") else None,
                                 "total_ms": round(a.timings.get("total_ms", float("nan")), 2)}
        if self.photometric is not None:
            out["photometric"] = self.photometric.summary()
        return out


@dataclass(frozen=True, eq=False)
class FitResult:
    """Result of :func:`fit_frame`.

    Attributes
    ----------
    R : (3, 3) float64
        Model-to-colour-camera rotation.
    t : (3,) float64, mm
    alpha : (K_id,) float64
    beta : (K_exp,) float64
    sh : (nb, 3) float64 or None
        SH lighting in camera axes (None without an appearance stage).
    albedo_coeffs : (M,) float64 or None
        In standard deviations of the transferred albedo model.
    levels : tuple of LevelFit
        In schedule order.
    status : str
        ``converged`` (the last stage of the last level converged: the coarser levels hand on
        their starts at their budgets), ``not_converged`` (that stage's budget ran out),
        ``unreliable`` (a term asked for dropped out, or the data disagree: ``warnings``) or
        ``diverged`` (module docstring).
    reason : str
        Why, in words (an unreliable fit's: its warnings).
    active_terms : tuple of str
        Every term that held residuals in some stage (``landmarks``, ``contours``, ``depth``,
        ``prior_id``, ``prior_exp``, ``lighting``, ``albedo``, ``photometric``).
    camera : Camera
        The full-size colour camera.
    seconds : float
    landmark_rms_px, depth_rms_mm : float
        At the end (landmarks in px of the full-size image).
    warnings : tuple of str
        Terms asked for that dropped out, data that disagree (:mod:`.checks`); each makes the
        status ``unreliable`` (unless ``diverged``).
    checks : dict
        The figures the checks measured (``depth_ratio``, ``depth_face_share``, ``color_std``, ...).
    focal : FocalEstimate or None
        With ``estimate_focal``: the estimated focal length, its uncertainty and whether the fit
        used it (:mod:`.focal`); ``camera`` is then the camera the fit ran in. Its note (the
        fall-back, or a frame with depth) is the last of ``warnings`` and leaves the status as
        it is: the fit is then that without the option.
    """

    R: np.ndarray
    t: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    sh: np.ndarray | None
    albedo_coeffs: np.ndarray | None
    levels: tuple
    status: str
    reason: str
    active_terms: tuple
    camera: object
    seconds: float
    landmark_rms_px: float = float("nan")
    depth_rms_mm: float = float("nan")
    warnings: tuple = ()
    checks: dict = field(default_factory=dict)
    focal: object = None

    @property
    def diverged(self) -> bool:
        return self.status == "diverged"

    @property
    def unreliable(self) -> bool:
        return self.status == "unreliable"

    def vertices(self, model) -> np.ndarray:
        """Posed vertices ``(n, 3)`` mm in the colour camera, of any level (or the full model)."""
        return model.synthesize(self.alpha, self.beta) @ self.R.T + self.t

    def albedo(self, albedo_model) -> np.ndarray | None:
        """Per-vertex albedo ``(n, 3)`` of any level's albedo model at the fitted coefficients."""
        if self.albedo_coeffs is None:
            return None
        from .appearance_linear import albedo_vertices

        return albedo_vertices(albedo_model, self.albedo_coeffs)

    def summary(self) -> dict:
        """JSON-ready headline figures."""
        out = {"status": self.status, "reason": self.reason, "active_terms": list(self.active_terms),
               "levels": [lv.level for lv in self.levels], "seconds": round(self.seconds, 4),
               "landmark_rms_px": self.landmark_rms_px, "depth_rms_mm": self.depth_rms_mm,
               "sh_order": None if self.sh is None else int(round(np.sqrt(len(self.sh)))) - 1,
               "checks": dict(self.checks)}
        if self.focal is not None:
            out["focal"] = self.focal.summary()
        return out


def check_frame(frame, *, min_landmarks: int = 6) -> None:
    """Refuse a frame that cannot be fitted, with the reason: no landmarks, too few valid inner
    landmarks, or a face outside the image (landmarks off the image)."""
    from .init import inner_landmarks

    if frame.landmarks is None:
        raise InputError(frame.source, "has no landmarks: give a landmark file (--landmarks FILE), or detect them "
                                       "with `femtools landmarks detect` (needs `pip install femtools[detect]`)")
    L = inner_landmarks(frame)
    ok = np.isfinite(L).all(axis=1)
    if ok.sum() < min_landmarks:
        raise InputError(frame.source, f"only {int(ok.sum())} valid inner landmarks; at least {min_landmarks} needed")
    inside = frame.color_camera.inside(L[ok])
    if inside.sum() < min_landmarks:
        raise InputError(frame.source, f"the face is outside the image: {int((~inside).sum())} of {int(ok.sum())} "
                                       f"landmarks lie off the {frame.color_camera.width}x{frame.color_camera.height} image")


def _appearance(level, frame, fit, o: FitOptions, prev_sh, prev_c, bound=None):
    from .appearance import fit_appearance
    from .appearance_pixels import face_samples

    samples = face_samples(level, frame, fit.R, fit.t, fit.alpha, fit.beta, o.appearance,
                           occlusion_mm=o.occlusion_mm, max_pixels=o.appearance_max_pixels)
    if prev_sh is not None and prev_sh.shape[0] != (o.appearance.order + 1) ** 2:
        prev_sh = None
    bound = level if bound is None or bound.albedo is None else bound
    return fit_appearance(samples, level.albedo, o.appearance, lighting=prev_sh, albedo_coeffs=prev_c,
                          bound_vertices=bound.face_region, bound_model=bound.albedo)


def _status(levels, o: FitOptions, camera) -> tuple[str, str, float, float]:
    last = levels[-1].last
    params = np.concatenate([last.R.ravel(), last.t, last.alpha, last.beta])
    # landmark RMS in px of the full-size image: the level's px times the image-pyramid factor
    scale = camera.width / max(levels[-1].image_size[0], 1)
    lm = float(last.landmark_rms_px) * scale
    lm640 = lm * 640.0 / camera.width
    d = float(last.depth_rms_mm)
    if not np.isfinite(params).all() or last.reason == "not_finite":
        return "diverged", "the parameters are not finite", lm, d
    if np.isfinite(lm640) and lm640 > o.max_landmark_rms_px:
        return "diverged", f"landmark RMS {lm640:.1f} px (640-wide) > {o.max_landmark_rms_px}", lm, d
    if np.isfinite(d) and d > o.max_depth_rms_mm:
        return "diverged", f"depth RMS {d:.2f} mm > {o.max_depth_rms_mm}", lm, d
    # the coarse levels stop at their budgets by design (each hands a start to the next): the
    # fit has converged when the last level's last stage has (a stage 1 followed by the
    # photometric refinement is only its start, and that stage keeps its depth and landmark terms)
    lv = levels[-1]
    final = ("photometric", lv.photometric) if lv.photometric is not None else ("stage1", lv.stage1)
    stuck = [f"{lv.level}:{final[0]}"] if not final[1].converged else []
    if stuck:
        return "not_converged", "out of iterations in " + ", ".join(stuck), lm, d
    return "converged", f"{lv.level}:{final[0]} converged", lm, d


def fit_frame(build: FitBuild, frame, options: FitOptions | None = None, *, progress=None) -> FitResult:
    """Fit pose, identity, expression, lighting and albedo to one frame, coarse to fine.

    Parameters
    ----------
    build : FitBuild
        :func:`~femtools.fitting.build.load_fit_build` of a ``femtools build`` folder.
    frame : Frame
        With landmarks (``inner49_contour17`` or ``ibug68``); depth may be missing (all NaN):
        the fit then uses landmarks, contours, priors and colour only, and says so in
        ``active_terms`` (and, unless ``use_depth`` is off, in a warning: the fit is
        ``unreliable``).
    options : FitOptions, optional
    progress : callable(done, total, label), optional

    Returns
    -------
    FitResult

    Raises
    ------
    InputError
        No landmarks, fewer than 6 valid ones, a face outside the image, a level the build lacks,
        depth evidently in another unit than mm (:func:`.checks.depth_scale`, naming the frame's
        source: the depth file of a folder frame).
    """
    from .checks import depth_scale

    t_start = time.perf_counter()
    o = options if options is not None else FitOptions()
    if not isinstance(o, FitOptions):
        raise OptionsError(f"options must be FitOptions, got {type(o).__name__}")
    check_frame(frame)
    from dataclasses import replace as _replace

    from .contours import with_contour_mode

    # contour_mode auto resolved once, from the frame's landmark file: every stage's problem sees it
    o = _replace(o, terms=with_contour_mode(o.terms, frame))
    if not o.use_depth and has_depth(frame):
        # every stage (the photometric one too) then sees a frame without depth
        from dataclasses import replace

        frame = replace(frame, depth=np.full(frame.depth.shape, np.nan))
    plan = _plan(build, frame, o)
    # before any work: depth in another unit is refused, depth far from the landmarks' face warned of
    checks, warnings = depth_scale(plan.levels[0].model, plan.levels[0].semantics, frame, o.checks)
    focal, focal_notes = None, []
    if o.estimate_focal:  # the whole fit then runs in the estimated camera (or falls back to the frame's)
        frame, focal, focal_notes = _focal(plan, frame, o)
    # the albedo bounds hold on the full level's face (its rows hold every level's): issue 20
    state = {"prev": None, "sh": None, "c": None, "bound": build.levels.get(FULL)}
    out, images, active, dropped = _fit_levels(plan, frame, o, state, progress)
    status, reason, lm, d = _status(out, o, frame.color_camera)
    figures, more = _checks(plan, frame, o, out, images, dropped)
    checks.update(figures)
    warnings += more
    if warnings and status != "diverged":
        status, reason = "unreliable", "; ".join(warnings)
    warnings += focal_notes
    last = out[-1].last
    order = ("landmarks", "contours", "depth", "prior_id", "prior_exp", "lighting", "albedo", "photometric")
    return FitResult(R=np.array(last.R), t=np.array(last.t), alpha=np.array(last.alpha), beta=np.array(last.beta),
                     sh=state["sh"], albedo_coeffs=state["c"], levels=tuple(out), status=status, reason=reason,
                     active_terms=tuple(n for n in order if n in active), camera=frame.color_camera,
                     seconds=time.perf_counter() - t_start, landmark_rms_px=lm, depth_rms_mm=d,
                     warnings=tuple(warnings), checks=checks, focal=focal)


@dataclass(frozen=True, eq=False)
class _Plan:
    """The levels :func:`fit_frame` fits, in order, and what each one runs.

    Attributes
    ----------
    names : list of str
        Level names, coarse to fine (:meth:`FitOptions.schedule`).
    scales : list of float
        Each level's image scale (``1 / 2^k`` of the frame).
    levels : list of FitLevel
        The build's levels of those names.
    appearance, photometric : set of str
        The levels followed by the lighting and albedo fit, and those ending with the
        photometric refinement (``first`` / ``last`` resolved).
    """

    names: list
    scales: list
    levels: list
    appearance: set
    photometric: set


def _plan(build: FitBuild, frame, o: FitOptions) -> _Plan:
    """The schedule of a fit of ``frame`` on ``build``, checked against the options.

    Raises
    ------
    OptionsError
        ``appearance_levels`` or ``photometric_levels`` names a level outside the schedule, or a
        photometric level comes before every appearance level.
    InputError
        An appearance or photometric stage on a build opened without albedo.
    """
    schedule = o.schedule(build, frame.color_camera.width)
    names = [n for n, _ in schedule]
    levels = [build.level(n) for n in names]
    app_at = set(_resolve(o.appearance_levels, names))
    photo_at = set(_resolve(o.photometric_levels, names))
    for what, at in (("appearance_levels", app_at), ("photometric_levels", photo_at)):
        if at - set(names):
            raise OptionsError(f"{what} names {', '.join(sorted(at - set(names)))}, not in the schedule "
                               f"{','.join(names)}")
    if (app_at or photo_at) and any(lv.albedo is None for lv in levels):
        raise InputError(build.directory, "was opened without albedo: load_fit_build(..., albedo=True)")
    first_app = min((names.index(n) for n in app_at), default=len(names))
    bad = [n for n in photo_at if names.index(n) < first_app]
    if bad:
        raise OptionsError(f"photometric_levels {', '.join(bad)} come before any appearance level")
    return _Plan(names=names, scales=[sc for _, sc in schedule], levels=levels, appearance=app_at,
                 photometric=photo_at)


def _fit_levels(plan: _Plan, frame, o: FitOptions, state: dict, progress) -> tuple[list, dict, set, list]:
    """Fit the levels of ``plan`` in turn, each starting where the previous one ended.

    Stops after a level whose parameters are not finite (the fit has diverged).

    Parameters
    ----------
    plan : _Plan
    frame : Frame
        The full-size frame (downsampled here to each level's image, once per scale).
    o : FitOptions
    state : dict
        ``prev``, ``sh``, ``c``, carried from level to level (:func:`_fit_level`); holds the
        last level's at the end.
    progress : callable(done, total, label) or None

    Returns
    -------
    out : list of LevelFit
        The levels fitted, in order.
    images : dict of float -> Frame
        The frame at each image scale used.
    active : set of str
        Every term that held residuals in some stage.
    dropped : list of str
        Terms asked for that dropped out, in words.
    """
    from .frame_pyramid import downsample_frame

    no_depth = not has_depth(frame)
    images, out, active, dropped = {}, [], set(), []
    finest = max(plan.scales)  # every other scale is a whole reduction of it (fit_options.image_scales)
    for i, (name, level, scale) in enumerate(zip(plan.names, plan.levels, plan.scales)):
        t0 = time.perf_counter()
        if finest not in images:
            images[finest] = downsample_frame(frame, finest)
        if scale not in images:
            images[scale] = downsample_frame(images[finest], scale / finest)
        lf = _fit_level(i, name, level, images[scale], o, state, appearance=name in plan.appearance,
                        photometric=name in plan.photometric and (o.photometric_without_depth or not no_depth),
                        active=active, dropped=dropped, t_pyramid=time.perf_counter() - t0)
        out.append(lf)
        if progress is not None:
            progress(i + 1, len(plan.names), f"level {name}")
        if not np.isfinite(np.concatenate([lf.last.t, lf.last.alpha, lf.last.beta])).all():
            break
    return out, images, active, dropped


def _checks(plan: _Plan, frame, o: FitOptions, out: list, images: dict, dropped: list) -> tuple[dict, list]:
    """The figures and warnings of the checks after the fit (:func:`.checks.fit_warnings`), on
    the last level fitted and its image; none for non-finite parameters, which pose no face to
    check (the fit is diverged, and written as such)."""
    from .checks import fit_warnings

    last = out[-1].last
    if not np.isfinite(np.concatenate([last.R.ravel(), last.t, last.alpha, last.beta])).all():
        return {}, []
    no_depth = not has_depth(frame)
    asked = {"depth": o.use_depth, "appearance": bool(plan.appearance),
             "photometric": bool(plan.photometric) and not no_depth}
    n = len(out)
    return fit_warnings(plan.levels[n - 1], images[plan.scales[n - 1]], out, o, asked=asked, dropped=dropped)


def _fit_level(i, name, level, fr, o: FitOptions, state: dict, *, appearance: bool, photometric: bool,
               active: set, dropped: list, t_pyramid: float) -> LevelFit:
    """One level of the schedule: stage 1, then the appearance and photometric stages it has.
    ``state`` carries ``prev`` (the last StageFit), ``sh`` and ``c`` from level to level."""
    from .appearance_linear import albedo_vertices

    timings = {"pyramid": t_pyramid}
    prev = state["prev"]
    s1 = _stage1_options(o, i, warm=prev is not None)
    t0 = time.perf_counter()
    lmc = _landmark_core(state.get("bound"), level) if o.landmarks_from_full else None
    st1 = _stage1(level, fr, s1, prev, lmc)
    timings["stage1"] = time.perf_counter() - t0
    active.update(st1.active_terms)
    app = photo = None
    if appearance:
        t0 = time.perf_counter()
        try:
            app = _appearance(level, fr, st1, o, state["sh"], state["c"], state.get("bound"))
        except NoDataError as exc:  # too few pixels, a black image: the term drops out, with a warning
            dropped.append(f"the lighting and albedo dropped out at level {name}: {exc.problem}")
        if app is not None:
            state["sh"], state["c"] = np.array(app.sh), np.array(app.albedo_coeffs)
            active.update(("lighting", "albedo"))
        timings["appearance"] = time.perf_counter() - t0
    if photometric and state["sh"] is not None:
        from .photometric import refine_photometric

        t0 = time.perf_counter()
        alb = albedo_vertices(level.albedo, state["c"])
        if o.photometric.albedo_smooth_mm > 0:
            from .photometric import smooth_albedo_correction

            alb = smooth_albedo_correction(level, fr, st1, alb, state["sh"], o.photometric.albedo_smooth_mm)
        photo = refine_photometric(level, fr, st1, alb, state["sh"], o.photometric, terms=s1.terms, landmark_core=lmc)
        active.update(photo.active_terms)
        timings["photometric"] = time.perf_counter() - t0
    elif photometric:
        dropped.append(f"the photometric refinement dropped out at level {name}: no lighting to refine against")
    lf = LevelFit(level=name, n_vertices=level.n_vertices, image_size=(fr.color_camera.width, fr.color_camera.height),
                  stage1=st1, appearance=app, photometric=photo, timings=timings)
    state["prev"] = lf.last
    return lf


def _stage1_options(o: FitOptions, i: int, *, warm: bool) -> LandmarksDepthOptions:
    """Stage 1's options at level ``i`` of the schedule."""
    return LandmarksDepthOptions(terms=o.terms, use_depth=o.use_depth, rounds=int(o.per_level("rounds", i)),
                                 iterations_per_round=int(o.per_level("iterations_per_round", i)),
                                 iterations_no_depth=o.iterations_no_depth,
                                 # a warm start is within a millimetre or two: no coarse rejection rounds
                                 coarse_distance_mm=() if warm else o.coarse_distance_mm)


def _focal(plan: _Plan, frame, o: FitOptions) -> tuple:
    """``(frame, FocalEstimate, notes)``: the frame in the estimated camera when the estimate is
    used, else the frame as it came, with a note saying why (a frame with depth, an estimate the
    images do not fix).

    The estimate (:func:`.focal.estimate_focal`) is a stage 1 on the schedule's finest level and
    its image: a coarse level's landmark vertices lie up to millimetres from the full model's,
    which the focal absorbs (BENCHMARKS.md, "fit: estimating the focal length"); without depth
    that stage touches only the landmarks' rows.
    """
    from dataclasses import replace

    from .focal import FocalEstimate, estimate_focal, focal_camera
    from .frame_pyramid import downsample_frame

    cam = frame.color_camera
    if np.isfinite(frame.depth).any():
        note = ("estimate_focal ignored: the frame's depth fixes the focal length (fit with use_depth off to "
                "estimate it)")
        return frame, FocalEstimate(start_px=cam.fx, estimate_px=float("nan"), std_log=float("nan"), used=False,
                                    note=note), [note]
    est = estimate_focal(plan.levels[-1], downsample_frame(frame, plan.scales[-1]),
                         _stage1_options(o, len(plan.levels) - 1, warm=False), max_rel_std=o.focal_max_rel_std,
                         full_camera=cam)
    if not est.used:
        return frame, est, [f"the focal length was not estimated ({est.note}): the fit keeps the frame's "
                            f"{est.start_px:.1f} px"]
    return replace(frame, color_camera=focal_camera(cam, np.log(est.estimate_px / est.start_px))), est, []


def _stage1(level, frame, options: LandmarksDepthOptions, prev: StageFit | None, landmark_core=None) -> StageFit:
    from .landmarks_depth import fit_landmarks_depth

    return fit_landmarks_depth(level.model, frame, level.semantics, options, init=prev, landmark_core=landmark_core)


#: per level model: the full model's core rows of the landmarks (:func:`_landmark_core`)
_LANDMARK_CORES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _landmark_core(full, level):
    """The full model's landmark rows for a pyramid ``level`` (``energies.landmark_core``), cached per
    level model; None on the full level, or when the build was opened without it. A coarse level's
    landmark vertex is the surviving vertex nearest the full model's, 1.5-2 mm away on the 4000 and
    2000 levels of an ICT build (issue 20): the landmarks then pull the face along its surface."""
    from .energies import landmark_core

    if full is None or level.model is full.model:
        return None
    if level.model not in _LANDMARK_CORES:
        _LANDMARK_CORES[level.model] = landmark_core(full.model, full.semantics.landmarks)
    return _LANDMARK_CORES[level.model]


