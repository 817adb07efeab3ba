"""The colour camera given by the user (``--intrinsics FILE``, ``--fx/--fy/--cx/--cy``) for any source.

:class:`CameraOverride` is what ``femtools fit`` and ``femtools track`` (and batch jobs) pass to
:func:`femtools.rgbd.open.open_sequence` / :func:`~femtools.rgbd.open.open_frame`; it is resolved
per frame, against that frame's image size and camera (:meth:`CameraOverride.apply`):

- ``--intrinsics FILE``: an Open3D ``PinholeCameraIntrinsic`` JSON (the ``intrinsics.json`` of
  a frame folder, read by :meth:`femtools.geometry.camera.Camera.read`). Written for another
  image size of the same aspect ratio (a photo resized, a video recorded at 1080p and calibrated
  at 720p), it is scaled to the image (:func:`fit_camera`); another aspect ratio is refused.
- ``--fx/--fy/--cx/--cy`` (px of the image as read): replace those values of the file, or of
  the source's own camera. ``--fx`` alone sets ``fy`` too (square pixels), and the reverse.
- An RGB-D source whose depth is registered to its colour (the same camera) gets the new camera
  for both images, as they share their pixels. A source with a separate depth camera (Biwi, a
  folder with ``depth_intrinsics.json``) keeps its depth camera and depth-to-colour transform:
  those are the sensor's calibration, and the flags describe the colour image only.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

from ..errors import InputError
from ..geometry.camera import Camera

__all__ = ["CameraOverride", "camera_from_options", "fit_camera"]

#: Largest relative difference of aspect ratios still taken as the same (rounding of sizes).
_ASPECT_TOLERANCE = 0.01


def fit_camera(camera: Camera, width: int, height: int, *, source: str | os.PathLike = "camera",
               image: str | os.PathLike | None = None) -> Camera:
    """``camera`` for an image of ``width`` x ``height``: as is, or scaled when the aspect matches.

    Scaling keeps the image edges in place (:meth:`~femtools.geometry.camera.Camera.scaled`'s
    rule, per axis). Raises InputError naming ``source`` when the aspect ratios differ.
    """
    width, height = int(width), int(height)
    if (camera.width, camera.height) == (width, height):
        return camera
    sx, sy = width / camera.width, height / camera.height
    if abs(sx / sy - 1.0) > _ASPECT_TOLERANCE:
        what = f" of {image}" if image is not None else ""
        raise InputError(source, f"is for {camera.width}x{camera.height} images, the image{what} is {width}x{height}: "
                                 "another aspect ratio, so it cannot be scaled; give intrinsics for this size")
    return Camera(fx=camera.fx * sx, fy=camera.fy * sy, cx=(camera.cx + 0.5) * sx - 0.5,
                  cy=(camera.cy + 0.5) * sy - 0.5, width=width, height=height)


def _value(name: str, v, positive: bool) -> float | None:
    if v is None:
        return None
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InputError(f"--{name}", f"{v!r} is not a number") from None
    if not math.isfinite(x) or (positive and x <= 0):
        raise InputError(f"--{name}", f"must be a {'positive ' if positive else ''}finite number of pixels, got {v!r}")
    return x


def camera_from_options(intrinsics: str | os.PathLike | Camera | None = None, fx: float | None = None,
                        fy: float | None = None, cx: float | None = None, cy: float | None = None, *,
                        width: int, height: int, base: Camera | None = None,
                        image: str | os.PathLike | None = None) -> Camera:
    """The colour camera of a ``width`` x ``height`` image from the user's options (module docstring).

    Parameters
    ----------
    intrinsics : path-like or Camera, optional
        Open3D ``PinholeCameraIntrinsic`` JSON (or a camera already read), scaled to the image
        when written for another size of the same aspect ratio.
    fx, fy, cx, cy : float, optional
        Pixels of the image as read; replace the values of ``intrinsics`` (or ``base``).
    width, height : int
        The image's size, px.
    base : Camera, optional
        The source's own camera, for what the options leave open (default: the default field of
        view of :func:`femtools.rgbd.photos.default_camera`).
    image : path-like, optional
        Named in messages.

    Raises
    ------
    InputError
        Naming the intrinsics file (unreadable, another aspect ratio) or the flag (not a number,
        not positive, a principal point off the image).
    """
    fx, fy = _value("fx", fx, True), _value("fy", fy, True)
    cx, cy = _value("cx", cx, False), _value("cy", cy, False)
    if isinstance(intrinsics, Camera):
        cam = fit_camera(intrinsics, width, height, image=image)
    elif intrinsics is not None:
        cam = fit_camera(Camera.read(intrinsics), width, height, source=intrinsics, image=image)
    elif base is not None:
        cam = fit_camera(base, width, height, image=image)
    else:
        from .photos import default_camera

        cam = default_camera(width, height)
    if fx is not None and fy is None:
        fy = fx
    elif fy is not None and fx is None:
        fx = fy
    for name, c, n in (("cx", cx, width), ("cy", cy, height)):
        if c is not None and not -0.5 <= c <= n - 0.5:
            raise InputError(f"--{name}", f"{c:g} lies off the image ({width}x{height}; pixel centres 0..{n - 1})")
    return Camera(fx=cam.fx if fx is None else fx, fy=cam.fy if fy is None else fy,
                  cx=cam.cx if cx is None else cx, cy=cam.cy if cy is None else cy, width=width, height=height)


@dataclass(frozen=True)
class CameraOverride:
    """The camera options of a command, resolved per frame (module docstring).

    Attributes
    ----------
    intrinsics : path-like or Camera, optional
    fx, fy, cx, cy : float, optional
        Pixels of the image as read.
    """

    intrinsics: str | os.PathLike | Camera | None = None
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None

    @classmethod
    def of(cls, camera) -> "CameraOverride | None":
        """``camera`` as an override: None, a Camera, or an override already."""
        if camera is None or isinstance(camera, CameraOverride):
            return camera
        if isinstance(camera, Camera):
            return cls(intrinsics=camera)
        raise InputError("camera", f"expected a femtools Camera or CameraOverride, got {type(camera).__name__}")

    @classmethod
    def from_job(cls, job: dict) -> "CameraOverride | None":
        """The camera fields of a batch job (``intrinsics``, ``fx``, ``fy``, ``cx``, ``cy``), or None."""
        ov = cls(**{k: job.get(k) for k in ("intrinsics", "fx", "fy", "cx", "cy")})
        return ov if ov else None

    def __bool__(self) -> bool:
        return any(v is not None for v in (self.intrinsics, self.fx, self.fy, self.cx, self.cy))

    def check(self) -> None:
        """Read the intrinsics file and check the numbers now (a bad file fails before any work)."""
        if isinstance(self.intrinsics, (str, os.PathLike)):
            Camera.read(self.intrinsics)
        for name in ("fx", "fy", "cx", "cy"):
            _value(name, getattr(self, name), name.startswith("f"))

    def describe(self) -> str:
        """How the camera was obtained, in words (``"given: --intrinsics cam.json, --fx 800"``)."""
        parts = []
        if isinstance(self.intrinsics, Camera):
            parts.append("a camera")
        elif self.intrinsics is not None:
            parts.append(f"--intrinsics {Path(self.intrinsics)}")
        parts += [f"--{n} {getattr(self, n):g}" for n in ("fx", "fy", "cx", "cy") if getattr(self, n) is not None]
        return "given: " + ", ".join(parts)

    def apply(self, frame):
        """``frame`` with the given colour camera (and depth camera, when registered to colour)."""
        h, w = frame.rgb.shape[:2]
        intr = self.intrinsics
        if isinstance(intr, (str, os.PathLike)):
            intr = Camera.read(intr)
        try:
            cam = camera_from_options(intr, self.fx, self.fy, self.cx, self.cy, width=w, height=h,
                                      base=frame.color_camera, image=frame.source)
        except InputError as exc:
            if isinstance(self.intrinsics, (str, os.PathLike)) and exc.path == "camera":
                raise InputError(self.intrinsics, exc.problem) from None
            raise
        changes = {"color_camera": cam}
        if frame.color_camera == frame.depth_camera:
            changes["depth_camera"] = cam
        if getattr(frame, "color_only", False):
            changes["camera_source"] = self.describe()
        return replace(frame, **changes)
