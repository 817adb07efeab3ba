"""Options of expression tracking (``femtools track``): one home for every default.

The nested step options flatten to the CLI's flags (``terms.depth_sigma_mm`` is
``--terms-depth-sigma-mm``; ``identity_fit.terms.lambda_id`` is
``--identity-fit-terms-lambda-id``), as every stage's do (:mod:`femtools.options`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..errors import OptionsError
from ..fitting.appearance import AppearanceOptions
from ..fitting.energies import FrameTermsOptions
from ..fitting.landmarks_depth import LandmarksDepthOptions
from ..fitting.texture import TextureOptions
from ..options import check_fields, opt
from ..rgbd.detect import DetectOptions
from ..solvers.losses import LOSSES, Loss

__all__ = ["TrackTermsOptions", "LostOptions", "TrackOptions"]


@dataclass(frozen=True, kw_only=True)
class TrackTermsOptions(FrameTermsOptions):
    """Weights of the per-frame terms: the landmark and depth terms and the expression prior of
    every frame fit (:class:`~femtools.fitting.energies.FrameTermsOptions`, the one-frame fit's
    defaults), plus the tracker's own depth gates and colour term (units in each help text)."""

    reinit_distance_mm: tuple[float, ...] = opt(
        (15.0, 6.0), "rejection distances of the first rounds after a (re-)initialisation from landmarks, mm, "
                     "before depth_max_distance_mm (a rigid start of the mean face can be 5-10 mm off)", gt=0)
    depth_region: Literal["all", "face"] = opt(
        "all", "vertices that pair with depth: all (every visible one, as the one-frame fit) or face (inside the "
               "landmark outline only)")
    visibility: Literal["normals", "raycast"] = opt(
        "normals", "visible vertices: normals (front-facing, then the depth gates; no ray cast) or raycast (Open3D "
                   "ray casting every round: exact occlusion, a BVH build per new shape)")
    ray_gate_factor: float = opt(
        1.5, "also reject a depth pair whose depth differs from the vertex's by more than this times the gate: an "
             "occluder's sample passes the point-to-plane gate at grazing incidence", gt=0)
    color_weight: float = opt(0.0, "weight of the per-vertex colour term on pose and beta (paper III-B's colour "
                                   "fit), residuals whitened by color_sigma; 0: lighting only", min=0)
    color_sigma: float = opt(0.02, "standard deviation of a colour residual, [0, 1] units", gt=0)
    color_loss: Loss = opt("cauchy", "robust loss of the colour term (scipy's definitions, as IRLS weights)")
    edge_jump_mm: float = opt(10.0, "drop a depth sample whose four pixels span more than this, mm (a depth edge)",
                              gt=0)

    def __post_init__(self):
        super().__post_init__()
        if self.color_loss not in LOSSES:
            raise OptionsError(f"color_loss must be one of {', '.join(LOSSES)}, got {self.color_loss!r}")
        if self.depth_region not in ("all", "face") or self.visibility not in ("normals", "raycast"):
            raise OptionsError("depth_region must be all or face, visibility normals or raycast")


@dataclass(frozen=True, kw_only=True)
class LostOptions:
    """When a frame counts as lost (then it is re-initialised from its landmarks)."""

    min_landmarks: int = opt(6, "fewest valid inner landmarks a frame needs (fewer: lost, not fitted)", min=4, max=49)
    landmark_rms_px: float = opt(8.0, "lost when the landmark RMS exceeds this, px of a 640-px-wide image", gt=0)
    depth_rms_mm: float = opt(4.0, "lost when the RMS point-to-plane distance of the visible vertices within "
                                   "the first re-initialisation gate exceeds this, mm", gt=0)
    min_depth_fraction: float = opt(0.3, "lost when fewer than this fraction of the visible vertices with a depth "
                                         "sample pass the final rejection gate", min=0, lt=1)
    max_gap: int = opt(10, "a gap of more frame numbers than this ends the motion history: the next frame "
                           "starts from its landmarks instead of the constant-velocity prediction", min=0)

    def __post_init__(self):
        if self.min_landmarks < 4 or self.max_gap < 0:
            raise OptionsError("min_landmarks must be >= 4 and max_gap >= 0")
        if not (self.landmark_rms_px > 0 and self.depth_rms_mm > 0 and 0 <= self.min_depth_fraction < 1):
            raise OptionsError("landmark_rms_px and depth_rms_mm must be > 0, min_depth_fraction in [0, 1)")


@dataclass(frozen=True, kw_only=True)
class TrackOptions:
    """Options of ``femtools track`` (paper III-B)."""

    level: str = opt("2000", "pyramid level tracked: a vertex count (2000, 4000, 8000) or full")
    identity: Literal["first", "keyframes"] = opt(
        "first", "identity and albedo from the first trackable frame (the paper) or from K keyframes jointly")
    keyframes: int = opt(5, "K, keyframes of the joint identity fit, spread evenly over the sequence", min=1)
    identity_rounds: int = opt(4, "association rounds of the joint keyframe fit", min=1)
    identity_iterations: int = opt(8, "most Levenberg-Marquardt steps per round of the joint keyframe fit", min=1)
    smooth_beta: float = opt(0.0, "weight of the temporal prior on beta towards the constant-velocity "
                                  "prediction, residual (beta - prediction) / sigma_beta; 0: none (the paper)", min=0)
    smooth_pose: float = opt(0.0, "weight of the temporal prior on the pose, residuals in smooth_sigma_deg "
                                  "and smooth_sigma_mm; 0: none (the paper)", min=0)
    smooth_sigma_deg: float = opt(1.0, "rotation scale of the pose prior, degrees", gt=0)
    smooth_sigma_mm: float = opt(2.0, "translation scale of the pose prior, mm", gt=0)
    rigid_iterations: int = opt(3, "most LM steps of the rigid step (pose from the upper face) per frame", min=0)
    iterations: int = opt(4, "most LM steps on pose and beta per association round", min=1)
    rounds: int = opt(1, "association rounds per tracked frame (the rigid step runs in the first); a prediction "
                         "off by more than the gate adds rounds", min=1)
    reinit_rounds: int = opt(4, "association rounds of a frame re-initialised from landmarks", min=1)
    lighting_iterations: int = opt(2, "reweighted solves of the per-frame SH lighting (started from the "
                                      "previous frame's)", min=0)
    meshes: Literal["none", "level", "full"] = opt(
        "none", "write one posed mesh per frame (PLY, colour camera frame): none, the tracked level, or the "
                "full-resolution model (same parameters)")
    video: bool = opt(True, "write the overlay video of the fit on the RGB (MP4 with imageio-ffmpeg, else GIF)")
    video_max_frames: int = opt(150, "most frames in the overlay video (evenly spaced; a GIF holds them all in "
                                     "memory until it is written)", min=1)
    min_tracked_fraction: float = opt(
        0.5, "fewest share of the sequence's frames that must be fitted (tracked or reinit); fewer, or none: the "
             "track is written with status failed in track.json and the CLI exits 4", min=0, max=1)
    bad_frames: Literal["skip", "stop"] = opt(
        "skip", "an unreadable frame (corrupt or truncated file): skip it as a gap, with a warning, listed in "
                "track.json; or stop there, keeping the frames before it (status stopped, exit 2)")
    terms: TrackTermsOptions = opt(TrackTermsOptions(), "per-frame terms")
    lost: LostOptions = opt(LostOptions(), "lost-frame detection")
    identity_source: Literal["fit", "level"] = opt(
        "fit", "identity and albedo of identity=first: fit (femtools fit's whole one-frame fit of that frame: the "
               "paper's reconstruction) or level (landmarks + depth and appearance at the tracked level only)")
    keyframe_level: str = opt(
        "", "pyramid level of the joint keyframe identity fit (identity=keyframes); empty: the tracked level. A "
            "finer one (8000, full) refines the keyframes there; the tracked level uses that identity unchanged")
    identity_fit: LandmarksDepthOptions = opt(LandmarksDepthOptions(), "landmarks + depth fit of the identity frames")
    appearance: AppearanceOptions = opt(AppearanceOptions(), "albedo and lighting fit of the identity frames "
                                                             "(its order is the per-frame lighting's)")
    detect: DetectOptions = opt(DetectOptions(), "landmarks found on the way: dlib's detector on frames when the sequence has none")
    texture: TextureOptions = opt(TextureOptions(), "the face's own texture fused over the frames (each de-lit by "
                                                    "its own lighting) in the model's UV atlas")

    def __post_init__(self):
        from ..fitting.build import level_key

        try:
            level_key(self.level)
        except Exception as exc:  # InputError -> options error, with its message
            raise OptionsError(f"level: {getattr(exc, 'problem', exc)}") from None
        if self.keyframe_level:
            try:
                level_key(self.keyframe_level)
            except Exception as exc:
                raise OptionsError(f"keyframe_level: {getattr(exc, 'problem', exc)}") from None
        if self.identity not in ("first", "keyframes"):
            raise OptionsError(f"identity must be first or keyframes, got {self.identity!r}")
        if self.keyframes < 1 or self.identity_rounds < 1 or self.identity_iterations < 1:
            raise OptionsError("keyframes, identity_rounds and identity_iterations must be >= 1")
        if min(self.smooth_beta, self.smooth_pose) < 0 or min(self.smooth_sigma_deg, self.smooth_sigma_mm) <= 0:
            raise OptionsError("smooth_beta and smooth_pose must be >= 0, smooth sigmas > 0")
        if min(self.rigid_iterations, self.lighting_iterations) < 0 or min(self.iterations, self.rounds,
                                                                            self.reinit_rounds) < 1:
            raise OptionsError("iterations, rounds, reinit_rounds must be >= 1; rigid/lighting iterations >= 0")
        if self.meshes not in ("none", "level", "full"):
            raise OptionsError(f"meshes must be none, level or full, got {self.meshes!r}")
        if self.video_max_frames < 1:
            raise OptionsError("video_max_frames must be >= 1")
        check_fields(self)  # the declared ranges (min_tracked_fraction, ...), as the CLI checks them
        if self.bad_frames not in ("skip", "stop"):
            raise OptionsError(f"bad_frames must be skip or stop, got {self.bad_frames!r}")
