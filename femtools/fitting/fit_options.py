"""The options of the one-frame fit (:class:`FitOptions`) and its level schedule.

Moved out of :mod:`.fit` (which re-exports them) to keep that module short; the schedule and
its defaults are described there and in docs/fit_defaults.md.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import OptionsError
from ..options import opt
from ..rgbd.detect import DetectOptions
from .appearance import AppearanceOptions
from .build import FULL, FitBuild, level_key
from .checks import FitChecksOptions
from .energies import FitTermsOptions
from .photometric import PhotometricOptions
from .texture import TextureOptions

__all__ = ["FitOptions", "image_scale", "image_scales"]


@dataclass(frozen=True, kw_only=True)
class FitOptions:
    """Options of ``femtools fit`` (one frame, coarse-to-fine); why the defaults: docs/fit_defaults.md."""

    level_schedule: tuple[str, ...] = opt(
        ("auto",), "pyramid levels fitted in turn, coarse to fine: vertex counts (2000) or full; auto: the "
                   "coarsest level of each image size (default build: 2000 at 160x120, then 4000 at 640x480)")
    image_widths: tuple[int, ...] = opt(
        (160, 640), "image width of each level, px: the frame cut by the least whole factor to at most this, "
                    "if that keeps 3/4 of it (else the most that keeps it this wide); a longer schedule repeats "
                    "the last value, a shorter takes the last", min=16)
    rounds: tuple[int, ...] = opt(
        (5, 2), "most stage-1 association rounds per level (the last value repeats): the first level rejects "
                "coarsely from the rigid start; 2 are needed to test that the association is stable", min=1)
    iterations_per_round: tuple[int, ...] = opt(
        (6, 2), "most stage-1 Levenberg-Marquardt steps per round, per level (the last value repeats); the last "
                "level's stage 1 only starts the photometric refinement", min=1)
    appearance_levels: tuple[str, ...] = opt(
        ("first", "last"), "levels after whose stage 1 the lighting and albedo are fitted (stages 3-4), each warm-"
                           "started from the previous fit: level names, or first / last of the schedule; empty: none")
    photometric_levels: tuple[str, ...] = opt(
        ("last",), "levels that end with the photometric refinement (stage 5; needs appearance at or before the "
                   "level): level names, or first / last; empty: none")
    landmarks_from_full: bool = opt(
        True, "on a pyramid level, place the inner landmarks where the full model's landmark vertices are (its core "
              "rows), not at the level's nearest surviving vertex; false: the level's own vertices")
    use_depth: bool = opt(True, "fit the depth term when the frame has depth (false: landmarks, contours, priors "
                                "and colour only, as eos and face3d)")
    estimate_focal: bool = opt(
        False, "without depth, fit the focal length (fx, fy scaled together) in a stage 1 on the finest level, then "
               "fit in that camera; with depth it is ignored (the depth fixes it), with a warning")
    focal_max_rel_std: float = opt(
        0.15, "estimate_focal: keep the frame's own focal when the estimate's relative standard deviation (from the "
             "Gauss-Newton matrix) exceeds this, as on near-frontal faces", gt=0)
    terms: FitTermsOptions = opt(FitTermsOptions(), "weights and robustness of the landmark, contour, depth and "
                                                    "prior terms (stages 1 and 5)")
    coarse_distance_mm: tuple[float, ...] = opt(
        (15.0, 6.0), "depth rejection distance of the first level's first rounds, mm, before "
                     "terms_depth_max_distance_mm (the rigid start of the mean face is often 5-10 mm off)", gt=0)
    iterations_no_depth: int = opt(40, "most Levenberg-Marquardt steps per level of a fit without depth", min=1)
    appearance: AppearanceOptions = opt(
        AppearanceOptions(order=2), "stages 3-4 (SH lighting, albedo); order 2 here, beyond the paper's 1")
    photometric: PhotometricOptions = opt(PhotometricOptions(), "stage 5 (photometric refinement)")
    photometric_without_depth: bool = opt(
        False, "run stage 5 on a fit without depth too; by default such a fit ends after stage 4, as without a "
               "depth term the refinement trades the face's distance against its shading")
    occlusion_mm: float = opt(
        10.0, "leave out of the lighting and albedo fit a face pixel whose measured depth lies more than this in "
              "front of the model (an occluder), mm; 0: keep them (stage 5: photometric_occlusion_mm)", min=0)
    appearance_max_pixels: int = opt(6000, "at most this many face pixels in the lighting and albedo solves "
                                           "(an even subset)", min=100)
    max_landmark_rms_px: float = opt(
        12.0, "a fit whose final inner-landmark RMS exceeds this (px of a 640-wide image) is diverged", gt=0)
    max_depth_rms_mm: float = opt(3.0, "a fit whose final depth RMS exceeds this (mm) is diverged", gt=0)
    checks: FitChecksOptions = opt(FitChecksOptions(), "when the data disagree (the depth with the landmarks, "
                                                       "the colour without face texture): the fit is unreliable")
    detect: DetectOptions = opt(DetectOptions(), "landmarks found on the way: dlib's detector when the frame has none and none are given")
    texture: TextureOptions = opt(TextureOptions(), "the face's own texture in the model's UV atlas: seen texels "
                                                    "de-lit, the rest from the PCA albedo")

    def __post_init__(self):
        if not self.level_schedule:
            raise OptionsError("level_schedule must name at least one level (or auto)")
        for name in ("image_widths", "rounds", "iterations_per_round"):
            if not getattr(self, name):
                raise OptionsError(f"{name} needs at least one value")
        if min(self.image_widths) < 16:
            raise OptionsError("image_widths must be >= 16 px")
        if min(self.rounds) < 1 or min(self.iterations_per_round) < 1:
            raise OptionsError("rounds and iterations_per_round must be >= 1")
        if "auto" not in self.level_schedule:
            keys = [level_key(x) for x in self.level_schedule]
            if len(set(keys)) != len(keys):
                raise OptionsError("level_schedule names a level twice")
            for name in ("appearance_levels", "photometric_levels"):
                extra = set(_resolve(getattr(self, name), keys)) - set(keys)
                if extra:
                    raise OptionsError(f"{name} names {', '.join(sorted(extra))}, not in level_schedule")
        elif len(self.level_schedule) > 1:
            raise OptionsError("level_schedule: auto stands alone")
        if not self.focal_max_rel_std > 0:
            raise OptionsError("focal_max_rel_std must be > 0")
        if not self.occlusion_mm >= 0:
            raise OptionsError("occlusion_mm must be >= 0 (0: off)")
        if self.appearance_max_pixels < 100 or not (self.max_landmark_rms_px > 0 and self.max_depth_rms_mm > 0):
            raise OptionsError("appearance_max_pixels must be >= 100, max_landmark_rms_px and max_depth_rms_mm > 0")

    def per_level(self, name: str, i: int):
        """The value of a per-level option at level ``i`` of the schedule (the last value repeats)."""
        v = getattr(self, name)
        return v[min(i, len(v) - 1)]

    def schedule(self, build: FitBuild, frame_width: int | None = None) -> list[tuple[str, float]]:
        """The levels to fit on ``build`` coarse to fine, with each one's image scale for a frame
        ``frame_width`` px wide (``auto`` resolved; scale 1 without a width).

        ``auto`` takes every pyramid level, coarsest first, then ``full``, and keeps only the
        coarsest level of each image size: two mesh levels on the same image fit the same data,
        and on the default build at 640x480 a finer mesh than 4K bought little for its time
        (BENCHMARKS.md, "fit: the whole one-frame fit"). The first level is always kept: it takes the rigid start; when every level
        would see the same image (a small frame), the second is kept too.
        """
        auto = tuple(self.level_schedule) == ("auto",)
        names = sorted((k for k in build.levels if k != FULL), key=int) + [FULL] if auto else \
            [level_key(x) for x in self.level_schedule]
        # Widths align at the end when the schedule is shorter than them: its finest level takes the
        # finest image (``--level-schedule full`` is a flat fit on the whole frame, not at 160 px).
        # rounds and iterations_per_round align at the start: the first level takes the rigid start.
        off = max(0, len(self.image_widths) - len(names))
        scales = [1.0] * len(names) if frame_width is None else \
            image_scales(frame_width, [int(self.per_level("image_widths", i + off)) for i in range(len(names))])
        plan = list(zip(names, scales))
        if auto and frame_width is not None:
            keep = [i for i, p in enumerate(plan) if i == 0 or p[1] != plan[i - 1][1]]
            if len(keep) == 1 and len(plan) > 1:
                keep.append(1)  # a frame so small that every level sees one image: the next level too
            plan = [plan[i] for i in keep]
        return plan


def _resolve(names, schedule) -> list[str]:
    """Level names with ``first`` / ``last`` replaced by the schedule's."""
    alias = {"first": schedule[0], "last": schedule[-1]}
    return [alias.get(str(n).strip().lower(), None) or level_key(n) for n in names]


#: a reduction to at most the target width is taken when it leaves at least this share of it
AT_MOST_SHARE = 0.75


def _factor(width: int, target: int) -> int:
    """The whole factor for ``width`` at ``target`` (:func:`image_scale`)."""
    width, target = int(width), int(target)
    k = max(1, -(-width // target))  # the smallest factor that makes it at most the target
    if width / k < AT_MOST_SHARE * target:
        k = max(1, width // target)  # too small: the largest factor that keeps it at least the target
    return k


def image_scale(frame_width: int, target_width: int) -> float:
    """``1 / k``: ``k`` the smallest whole factor that makes ``frame_width`` at most ``target_width``
    when that leaves at least :data:`AT_MOST_SHARE` of it, else the largest that keeps it at least
    ``target_width``. So a 4000-wide photo is fitted at 571 px (cost no more than a 640-wide frame's,
    issue 19), a 1280-wide one at 640, a 900-wide one at 900 (450 would lose too much)."""
    return 1.0 / _factor(frame_width, target_width)


def image_scales(frame_width: int, target_widths) -> list[float]:
    """The image scale of each level: ``1 / k_i`` with every ``k_i`` a multiple of the finest
    level's ``k`` (:func:`image_scale` of the widest target), so that every coarser image is a
    block reduction of the finest one and a large photo is read at full size once
    (:func:`femtools.fitting.fit.fit_frame`). For a frame whose width is a power-of-two multiple
    of the targets (640x480 at 160 and 640) these are the halvings of the frame."""
    k_min = _factor(frame_width, max(int(t) for t in target_widths))
    base = int(frame_width) // k_min
    return [1.0 / (k_min * _factor(base, t)) for t in target_widths]
