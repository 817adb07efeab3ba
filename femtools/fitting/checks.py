"""Whether a fit can be trusted: checks of the data against each other, before and after the fit.

A fit that minimised its energy is not necessarily a fit of the face. Two ways it is not
(issue 17 item 4), both once reported as ``converged``:

- the data disagree: a hand or a wall covers the face (the depth lies far in front of where
  the landmarks put the face, few of the face's pixels find a depth pair, the colour has no
  face texture), or the landmarks are not this frame's;
- a term the user asked for drops out: no valid depth, no depth pair left after the
  association, no contour landmarks, no lighting (too few face pixels), no photometric samples.

:func:`depth_scale` runs before the fit: it compares the measured depth at the landmarks with
the distance at which the landmarks' spread puts the mean face (perspective-n-point), which
also tells a depth image in 1/10 mm or centimetres from one in millimetres, where the values
alone cannot (:func:`femtools.rgbd.frame.check_depth_units` catches metres and far 1/10 mm).
:func:`fit_warnings` runs after it, on the last level. Each warning makes the fit's status
``unreliable`` (:mod:`.fit`); the figures behind them go to ``fit.json`` as ``checks``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, OptionsError
from ..options import check_fields, opt
from ..rgbd.photos import has_depth

__all__ = ["FitChecksOptions", "depth_scale", "fit_warnings", "UNIT_FACTORS"]

#: other units a depth image is found in, as (name, factor of the file's values over mm, what to do);
#: metres need no landmarks and are refused by the frame itself (rgbd.frame.check_depth_units)
UNIT_FACTORS = (("1/10 mm", 10.0, "divide it by 10"), ("centimetres", 0.1, "multiply it by 10"))


@dataclass(frozen=True, kw_only=True)
class FitChecksOptions:
    """When a fit's data disagree (the fit is then ``unreliable``, with a warning)."""

    depth_scale_tolerance: float = opt(
        1.3, "factor either way by which the depth at the landmarks may differ from where their spread puts the "
             "mean face (figures: docs/fitting.md, when a fit is unreliable)", gt=1, lt=10)
    unit_tolerance: float = opt(
        1.5, "a depth-to-landmark ratio within this factor of 10 (1/10 mm) or 0.1 (cm) is refused as a depth "
             "image in that unit", gt=1, lt=10 ** 0.5)
    min_depth_face_share: float = opt(
        0.25, "least share (0-1) of the fitted face's pixels with a measured depth that pair with it at the end",
        min=0, max=1)
    min_color_std: float = opt(
        0.01, "least standard deviation of the colour (0-1) over the fitted face's pixels when the lighting and "
              "albedo are fitted", min=0, lt=1)

    def __post_init__(self):
        check_fields(self)  # the declared ranges, one message per field naming it
        # no products: a huge tolerance must fail here, not overflow
        if self.unit_tolerance >= 10 ** 0.5 or self.depth_scale_tolerance >= 10 / self.unit_tolerance:
            raise OptionsError(f"depth_scale_tolerance x unit_tolerance must stay below 10 (the 1/10 mm band), got "
                               f"{self.depth_scale_tolerance} x {self.unit_tolerance}")


def depth_scale(model, semantics, frame, options: FitChecksOptions) -> tuple[dict, list[str]]:
    """The measured depth at the landmarks against the landmarks' own scale (module docstring).

    Parameters
    ----------
    model, semantics
        A level's model and semantics (its ``landmarks``: the 49 inner landmark vertices).
    frame : Frame
        With landmarks and depth.
    options : FitChecksOptions

    Returns
    -------
    figures : dict
        ``landmark_depth_mm`` (median measured depth at the valid landmarks), ``landmark_scale_mm``
        (where the landmarks' spread puts the mean face), ``depth_ratio`` (the first over the
        second), ``n_landmarks_with_depth``; empty without depth.
    warnings : list of str

    Raises
    ------
    InputError
        Naming the depth (``frame.source``): the ratio says the depth is in another unit.
    """
    from .init import MIN_LANDMARKS, inner_landmarks, landmark_points_3d, pnp

    if not has_depth(frame):
        return {}, []
    cam = frame.color_camera
    L = inner_landmarks(frame)
    ok = np.isfinite(L).all(axis=1) & cam.inside(np.nan_to_num(L, nan=-1e9))
    M = model.synthesize(model.mu_alpha, model.mu_beta, vertices=np.asarray(semantics.landmarks, np.int64))
    # facing the camera first (5-15 ms): the turned starts (3x the time) only when that one does not fit
    R, t, rms = pnp(M[ok], L[ok], cam, yaw_starts_deg=(0.0,))
    if not rms < 5.0 * cam.width / 640:
        R, t, rms = pnp(M[ok], L[ok], cam)
    # read the depth where the landmarks' points project in the depth camera, not through the depth
    # registered to colour: depth in another unit is registered to the wrong pixels (a 25 mm baseline
    # at a tenth of the distance moves them off the face), where its pixel layout is still right
    Xd = frame.depth_to_color.inverse().apply(M[ok] @ R.T + t)
    z_lm = Xd[:, 2]
    dcam = frame.depth_camera
    z_d = landmark_points_3d(frame.depth, dcam, dcam.project(Xd))[:, 2]
    good = np.isfinite(z_d)
    fig = {"n_landmarks_with_depth": int(good.sum()), "landmark_scale_mm": round(float(np.median(z_lm)), 1)}
    if good.sum() < MIN_LANDMARKS:
        # the fit starts by PnP then (rigid_init); the depth term's share below says the rest
        return fig, [f"only {int(good.sum())} of {int(ok.sum())} landmarks have a measured depth: the depth does "
                     "not cover the face the landmarks mark"]
    ratio = float(np.median(z_d[good] / z_lm[good]))
    fig.update(landmark_depth_mm=round(float(np.median(z_d[good])), 1), depth_ratio=round(ratio, 4))
    for unit, factor, fix in UNIT_FACTORS:
        if abs(np.log(ratio / factor)) < np.log(options.unit_tolerance):
            raise InputError(frame.source, f"depth is evidently in {unit}: at the landmarks it reads "
                                           f"{fig['landmark_depth_mm']:.4g}, where their spread puts the face at "
                                           f"about {fig['landmark_scale_mm']:.0f} mm; femtools expects millimetres "
                                           f"({fix})")
    if abs(np.log(ratio)) > np.log(options.depth_scale_tolerance):
        where = "in front of" if ratio < 1 else "behind"
        return fig, [f"the depth at the landmarks ({fig['landmark_depth_mm']:.0f} mm) lies far {where} where their "
                     f"spread puts the face ({fig['landmark_scale_mm']:.0f} mm; ratio {ratio:.2f}): something covers "
                     "the face, or the landmarks are not this frame's"]
    return fig, []


def _face_render(level, camera, fit, pose=None):
    from ..geometry.camera import Pose
    from ..geometry.raycast import Renderer
    from .appearance_pixels import face_pixel_mask

    V = level.model.synthesize(fit.alpha, fit.beta)
    render = Renderer(camera, level.faces).cast(V, pose if pose is not None else Pose(fit.R, fit.t))
    return face_pixel_mask(level, render)


def depth_face_share(level, frame, fit) -> tuple[float, int]:
    """Share of the fitted face's pixels (in the depth camera) with a measurement that hold a depth
    pair of ``fit`` (a StageFit with ``depth_pairs``), and how many such pixels there are."""
    from ..geometry.camera import Pose

    pose = frame.depth_to_color.inverse().compose(Pose(fit.R, fit.t))
    face = _face_render(level, frame.depth_camera, fit, pose).reshape(-1) & np.isfinite(frame.depth).reshape(-1)
    n = int(face.sum())
    if n == 0:
        return 0.0, 0
    paired = np.zeros(face.size, bool)
    if fit.depth_pairs is not None and len(fit.depth_pairs):
        paired[np.asarray(fit.depth_pairs.pixel, np.int64)] = True
    return float((paired & face).sum() / n), n


def color_std(level, frame, fit) -> float:
    """Standard deviation of the colour (0-1, all channels) over the fitted face's pixels."""
    face = _face_render(level, frame.color_camera, fit)
    return float(np.asarray(frame.rgb)[face].std()) if face.any() else 0.0


def fit_warnings(level, frame, levels, o, *, asked: dict, dropped: list[str]) -> tuple[dict, list[str]]:
    """The checks after the fit, on its last level (module docstring).

    Parameters
    ----------
    level : FitLevel
        The last level of the schedule.
    frame : Frame
        That level's image (the frame pyramid's).
    levels : list of LevelFit
    o : FitOptions
    asked : dict
        ``depth``, ``appearance``, ``photometric``: whether the options ask for the term.
    dropped : list of str
        Warnings of terms already known to have dropped out (the lighting's, in the fit loop).

    Returns
    -------
    figures : dict
    warnings : list of str
    """
    c = o.checks
    last = levels[-1].last
    fig, out = {}, list(dropped)
    has_depth = bool(np.isfinite(frame.depth).any())
    if asked["depth"] and not has_depth:
        out.append(f"no valid depth in {frame.source} (all zero or missing): the depth term dropped out "
                   "(--no-use-depth fits a colour-only frame without this warning)")
    elif asked["depth"]:
        fig["n_depth_pairs"] = len(last.depth_pairs) if last.depth_pairs is not None else 0
        share, n = depth_face_share(level, frame, last)
        fig.update(depth_face_share=round(share, 4), depth_face_pixels=n)
        if fig["n_depth_pairs"] == 0:
            out.append("no depth pair survived the association: the depth term dropped out (the depth does not "
                       "lie where the landmarks put the face)")
        elif n == 0:
            out.append("no pixel of the fitted face has a measured depth: the depth and the landmarks disagree")
        elif share < c.min_depth_face_share:
            out.append(f"only {100 * share:.0f} % of the fitted face's {n} pixels with depth pair with it (at least "
                       f"{100 * c.min_depth_face_share:.0f} % expected): the depth and the landmarks disagree")
    # both schemes with contour points hold them (facewarehouse74 has none: nothing was asked of it)
    if o.terms.use_contours and "contours" not in levels[-1].stage1.active_terms and \
            frame.landmark_scheme in ("ibug68", "inner49_contour17"):
        out.append("the contour term dropped out: no usable contour landmark in the frame's landmarks")
    if asked["appearance"] and not dropped:
        fig["color_std"] = round(color_std(level, frame, last), 4)
        if fig["color_std"] < c.min_color_std:
            out.append(f"the colour has no face texture (standard deviation {fig['color_std']:.3g} over the face, "
                       f"below {c.min_color_std}): the lighting and albedo fit nothing")
    if asked["photometric"] and levels[-1].photometric is not None and \
            "photometric" not in levels[-1].photometric.active_terms:
        out.append("the photometric term dropped out: no colour sample on the fitted face")
    return fig, out
