"""Options of ``femtools synth-frames`` (one home for every default) and its presets.

The step options nest in :class:`SynthFramesOptions`; their flat names (``pose_yaw_deg``,
``depth_noise_at_1m_mm``, ``occluder_enabled``) are the CLI flags (``--pose-yaw-deg``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..errors import OptionsError
from ..options import check_fields, opt, replace_flat

__all__ = ["FaceOptions", "PoseOptions", "LightOptions", "DepthOptions", "ColorOptions", "LandmarkOptions",
           "OccluderOptions", "SynthFramesOptions", "PRESETS", "preset_options"]


def _range(name: str, r, lo: float = float("-inf"), hi: float = float("inf")) -> None:
    if len(r) != 2 or not lo <= r[0] <= r[1] <= hi:
        raise OptionsError(f"{name} must be low,high with {lo:g} <= low <= high <= {hi:g}, got {r}")


def _rgb(name: str, c) -> None:
    if len(c) != 3 or not all(0.0 <= x <= 1.0 for x in c):
        raise OptionsError(f"{name} must be r,g,b in [0, 1], got {c}")


@dataclass(frozen=True, kw_only=True)
class FaceOptions:
    """Identity, expression and albedo drawn from the model's priors."""

    id_scale: float = opt(1.0, "identity alpha = mu + id_scale * sigma * N(0, 1) (the model's prior)", min=0, max=10)
    exp_scale: float = opt(1.0, "expression beta = mu + exp_scale * sigma * N(0, 1)", min=0, max=10)
    albedo_scale: float = opt(1.0, "albedo coefficients = albedo_scale * N(0, 1), in albedo standard deviations", min=0, max=10)
    frequency_hz: tuple[float, ...] = opt((0.2, 0.8), "low,high frequency of a smooth sequence's expression "
                                                      "trajectories (Hz)", min=0, max=100)

    def __post_init__(self):
        check_fields(self)  # the declared ranges, as the CLI checks them
        if min(self.id_scale, self.exp_scale, self.albedo_scale) < 0:
            raise OptionsError("id_scale, exp_scale and albedo_scale must be >= 0")
        _range("frequency_hz", self.frequency_hz, 0.0)


@dataclass(frozen=True, kw_only=True)
class PoseOptions:
    """Head pose: angles about the head centre, distance and position in the image."""

    yaw_deg: float = opt(60.0, "largest |yaw| (turning left/right), degrees", min=0, max=90)
    pitch_deg: float = opt(30.0, "largest |pitch| (nodding), degrees", min=0, max=90)
    roll_deg: float = opt(10.0, "largest |roll| (tilting), degrees", min=0, max=90)
    distance_mm: tuple[float, ...] = opt((600.0, 1200.0), "low,high distance of the head centre from the camera "
                                                          "along the optical axis, mm", min=100, max=8000)
    offset: float = opt(0.2, "the head centre projects within this fraction of the half image size from the centre", min=0, max=1)
    frequency_hz: tuple[float, ...] = opt((0.05, 0.3), "low,high frequency of a smooth sequence's pose "
                                                       "trajectories (Hz)", min=0, max=100)

    def __post_init__(self):
        check_fields(self)  # the declared ranges, as the CLI checks them
        if not (0 <= self.yaw_deg <= 90 and 0 <= self.pitch_deg <= 90 and 0 <= self.roll_deg <= 90):
            raise OptionsError("yaw_deg, pitch_deg and roll_deg must be in [0, 90]")
        _range("distance_mm", self.distance_mm, 100.0, 8000.0)
        if not 0 <= self.offset <= 1:
            raise OptionsError(f"offset must be in [0, 1], got {self.offset}")
        _range("frequency_hz", self.frequency_hz, 0.0)


@dataclass(frozen=True, kw_only=True)
class LightOptions:
    """Spherical-harmonics lighting: ambient plus one dominant directional light."""

    order: int = opt(2, "SH order of the lighting: 1 (the paper's, 4 coefficients per channel) or 2 (9)", min=1, max=2)
    ambient: tuple[float, ...] = opt((0.35, 0.6), "low,high ambient irradiance", min=0, max=10)
    strength: tuple[float, ...] = opt((0.35, 0.7), "low,high irradiance of the directional light on a surface "
                                                   "facing it", min=0, max=10)
    cone_deg: float = opt(50.0, "the light's direction is uniform within this angle of the camera direction", min=0, max=90)
    elevation_deg: float = opt(20.0, "the cone's axis is raised by this angle (light from above)", min=-90, max=90)
    tint: float = opt(0.05, "relative standard deviation of the light's RGB strengths (colour temperature)", min=0, max=1)

    def __post_init__(self):
        check_fields(self)  # the declared ranges, as the CLI checks them
        if self.order not in (1, 2):
            raise OptionsError(f"order must be 1 or 2, got {self.order}")
        _range("ambient", self.ambient, 0.0)
        _range("strength", self.strength, 0.0)
        if not (0 <= self.cone_deg <= 90 and -90 <= self.elevation_deg <= 90 and 0 <= self.tint <= 1):
            raise OptionsError("cone_deg must be in [0, 90], elevation_deg in [-90, 90], tint in [0, 1]")


@dataclass(frozen=True, kw_only=True)
class DepthOptions:
    """The Kinect v1 depth sensor (femtools.rgbd.synth_frames_sensor)."""

    focal_px: float = opt(580.0, "depth (IR) camera focal length at 640x480, px: the depth intrinsics (scaled with "
                                 "the image) and the f of disparity = baseline f / z", gt=0, max=100_000)
    baseline_mm: float = opt(75.0, "projector-camera baseline of the disparity, mm", gt=0, max=10_000)
    subpixel: int = opt(8, "disparity steps per pixel (Kinect v1: 8); 0 = no quantisation", min=0, max=1024)
    noise_at_1m_mm: float = opt(1.5, "axial noise standard deviation at 1 m, mm (grows with distance squared)", min=0, max=20)
    grazing_deg: float = opt(75.0, "depth is lost where the surface is seen more obliquely than this (90: never)", gt=0, max=90)
    edge_px: int = opt(2, "width of the band without depth along silhouettes and depth jumps, px at 640x480", min=0, max=100)
    edge_jump_mm: float = opt(20.0, "depth difference between neighbouring pixels that counts as a jump, mm", gt=0)
    dropout: float = opt(0.01, "probability that any other pixel's depth is lost", min=0, lt=1)
    to_color_mm: tuple[float, ...] = opt((-25.0, 0.0, 0.0), "translation of depth_to_color (X_color = R X_depth + "
                                                            "t), mm", min=-1000, max=1000)
    to_color_deg: tuple[float, ...] = opt((0.3, -0.2, 0.1), "rotation of depth_to_color as a rotation vector, "
                                                            "degrees", min=-180, max=180)

    def __post_init__(self):
        check_fields(self)  # the declared ranges, as the CLI checks them
        if not (self.focal_px > 0 and self.baseline_mm > 0):
            raise OptionsError("focal_px and baseline_mm must be > 0")
        if self.subpixel < 0 or self.edge_px < 0:
            raise OptionsError("subpixel and edge_px must be >= 0")
        if self.noise_at_1m_mm < 0 or not 0 <= self.dropout < 1 or not 0 < self.grazing_deg <= 90:
            raise OptionsError("noise_at_1m_mm must be >= 0, dropout in [0, 1), grazing_deg in (0, 90]")
        if not self.edge_jump_mm > 0:
            raise OptionsError(f"edge_jump_mm must be > 0, got {self.edge_jump_mm}")
        if len(self.to_color_mm) != 3 or len(self.to_color_deg) != 3:
            raise OptionsError("to_color_mm and to_color_deg need 3 numbers each")


@dataclass(frozen=True, kw_only=True)
class ColorOptions:
    """The colour sensor."""

    noise: float = opt(0.01, "sensor noise standard deviation in [0, 1] units, before 8-bit quantisation", min=0, max=1)
    background: tuple[float, ...] = opt((0.32, 0.34, 0.38), "r,g,b of the background", min=0, max=1)

    def __post_init__(self):
        check_fields(self)  # the declared ranges, as the CLI checks them
        if not 0 <= self.noise <= 1:
            raise OptionsError(f"noise must be in [0, 1], got {self.noise}")
        _rgb("background", self.background)


@dataclass(frozen=True, kw_only=True)
class LandmarkOptions:
    """2-D landmarks (scheme inner49_contour17)."""

    noise_px: float = opt(1.5, "pixel noise standard deviation at 640x480 (scaled with the image)", min=0, max=1000)
    grazing_cos: float = opt(0.25, "silhouette rule: |n . view| below which a contour vertex counts as grazing", gt=0, lt=1)
    contour: Literal["silhouette", "fixed"] = opt(
        "silhouette", "jaw points: silhouette (on the visible outline, as 2-D detectors) or fixed (one fixed vertex "
                      "per line projected, hidden or not, as 3-D annotations); the landmark file says which")

    def __post_init__(self):
        check_fields(self)  # the declared ranges, as the CLI checks them
        if self.noise_px < 0 or not 0 < self.grazing_cos < 1:
            raise OptionsError("noise_px must be >= 0 and grazing_cos in (0, 1)")
        if self.contour not in ("silhouette", "fixed"):
            raise OptionsError(f"contour must be silhouette or fixed, got {self.contour!r}")


@dataclass(frozen=True, kw_only=True)
class OccluderOptions:
    """An optional flat rectangle in front of the mouth, seen by both cameras."""

    enabled: bool = opt(False, "put a rectangle in front of the mouth (in colour and depth)")
    size_mm: tuple[float, ...] = opt((80.0, 45.0), "width,height of the rectangle, mm", gt=0, max=1000)
    gap_mm: float = opt(30.0, "how far the rectangle is in front of the mouth, towards the camera, mm", gt=0, max=1000)
    color: tuple[float, ...] = opt((0.15, 0.3, 0.75), "r,g,b albedo of the rectangle", min=0, max=1)
    hides_landmarks: bool = opt(False, "landmarks behind it are missing (true) or kept, as a detector guesses them")

    def __post_init__(self):
        check_fields(self)  # the declared ranges, as the CLI checks them
        if len(self.size_mm) != 2 or min(self.size_mm) <= 0 or not self.gap_mm > 0:
            raise OptionsError("size_mm must be two positive numbers and gap_mm > 0")
        _rgb("color", self.color)


@dataclass(frozen=True, kw_only=True)
class SynthFramesOptions:
    """Options of ``femtools synth-frames``."""

    seed: int = opt(0, "random seed; the same seed and build write the same frames", min=0)
    n_sequences: int = opt(2, "number of sequences (each a new person and light)", min=1, max=99)
    n_frames: int = opt(30, "frames per sequence", min=1, max=99999)
    motion: Literal["smooth", "independent"] = opt(
        "smooth", "smooth: pose and expression trajectories, identity, albedo and light fixed per sequence; "
                  "independent: every frame a new person, expression, light and pose")
    fps: float = opt(30.0, "frame rate of the sequences (timestamps, trajectory speed)", gt=0, max=1000)
    scale: float = opt(1.0, "image size as a fraction of Kinect v1's 640x480 (0.5: 320x240, 0.25: 160x120)", min=0.05, max=2)
    level: int = opt(0, "render the model of this pyramid level (its vertex count, e.g. 8000); 0 = full resolution", min=0)
    format: Literal["folder", "jpeg", "mp4", "tum"] = opt(
        "folder", "how each sequence's frames are written: folder (generic RGB-D folder, PNG), jpeg (the same, JPEG "
                  "colour), mp4 (H.264 colour video, no depth) or tum (TUM RGB-D layout)")
    biwi: bool = opt(False, "also write every sequence in the Biwi Kinect Head Pose format")
    qa: bool = opt(True, "write the QA report with figures")
    qa_frames: int = opt(2, "frames per sequence shown in the QA report", min=0)
    faces: FaceOptions = opt(FaceOptions(), "identity, expression and albedo")
    pose: PoseOptions = opt(PoseOptions(), "head pose")
    light: LightOptions = opt(LightOptions(), "lighting")
    depth: DepthOptions = opt(DepthOptions(), "depth sensor")
    color: ColorOptions = opt(ColorOptions(), "colour sensor")
    landmarks: LandmarkOptions = opt(LandmarkOptions(), "2-D landmarks")
    occluder: OccluderOptions = opt(OccluderOptions(), "occluder")

    def __post_init__(self):
        check_fields(self)  # the declared ranges, as the CLI checks them
        if self.n_sequences < 1 or self.n_frames < 1:
            raise OptionsError("n_sequences and n_frames must be >= 1")
        if self.n_sequences > 99 or self.n_frames > 99999:
            raise OptionsError("at most 99 sequences of 99999 frames (the Biwi naming)")
        if self.motion not in ("smooth", "independent"):
            raise OptionsError(f"motion must be smooth or independent, got {self.motion!r}")
        if not self.fps > 0:
            raise OptionsError(f"fps must be > 0, got {self.fps}")
        if not 0.05 <= self.scale <= 2.0:
            raise OptionsError(f"scale must be in [0.05, 2], got {self.scale}")
        if self.format not in ("folder", "jpeg", "mp4", "tum"):
            raise OptionsError(f"format must be folder, jpeg, mp4 or tum, got {self.format!r}")
        if self.biwi and self.format not in ("folder", "jpeg"):
            raise OptionsError(f"biwi needs format folder or jpeg (the Biwi copy is made from the frame folder), "
                               f"got {self.format!r}")
        if self.level < 0 or self.qa_frames < 0:
            raise OptionsError("level and qa_frames must be >= 0")


#: preset name -> flat option values (``small``: a few 160x120 frames, for tests)
PRESETS: dict[str, dict] = {
    "default": {},
    "small": {"n_sequences": 1, "n_frames": 4, "scale": 0.25, "qa_frames": 1},
}


def preset_options(name: str = "default", **overrides) -> SynthFramesOptions:
    """The options of preset ``name`` with flat ``overrides`` (``depth_noise_at_1m_mm=0``) applied."""
    try:
        values = dict(PRESETS[name])
    except KeyError:
        raise OptionsError(f"unknown synth-frames preset {name!r}; choose one of {sorted(PRESETS)}") from None
    values.update(overrides)
    out = SynthFramesOptions()
    for k, v in values.items():
        out = replace_flat(out, k, v, where=k)
    return out
