"""Photos as colour-only frames: one image file, or a folder of them, and the camera of a photo.

A photo has no depth: its :class:`ColorFrame` carries depth all NaN in the colour camera, so
every stage sees "no measurement" and the fit drops its depth term (the fit stage runs a
colour-only frame without asking for depth, so no "the depth term dropped out" warning).

The camera of a photo (:func:`photo_camera`), in this order:

1. EXIF ``FocalLengthIn35mmFilm`` (mm): ``f_px = f35 * diagonal_px / 43.27`` (the diagonal of
   the 36 x 24 mm frame, so a crop to another aspect keeps its field of view);
2. EXIF ``FocalLength`` (mm) with the sensor's pixel density ``FocalPlaneXResolution`` per
   ``FocalPlaneResolutionUnit`` (inch, cm, mm or um): ``f_px = f_mm * pixels per mm``, scaled by
   the image's width over EXIF ``PixelXDimension`` when the file was resized;
3. otherwise :data:`DEFAULT_FOCAL_35MM` (28 mm equivalent, a diagonal field of view of about
   75 degrees): the main camera of most phones is 24-28 mm equivalent and laptop webcams span a
   diagonal field of view of about 70-80 degrees, so 28 mm lies within a few degrees of both.

EXIF values that are zero, negative, not numbers (a rational with a zero denominator, text) or
give a diagonal field of view outside :data:`FOV_RANGE_DEG` are nonsense: a
:class:`CameraWarning` naming the file and the tag, and the next rule applies (in the end the
default). Square pixels (``fx = fy``); the principal point is the image centre,
``((w - 1) / 2, (h - 1) / 2)`` with the centre of pixel (0, 0) at (0, 0)
(:mod:`femtools.conventions`). The EXIF ``Orientation`` is applied on read (phones store the
sensor's pixels and a rotation), so landmarks and fits are in the upright image.

How the camera was obtained is kept on each frame (:attr:`ColorFrame.camera_source`), for
``fit.json`` and the summaries.
"""

from __future__ import annotations

import copy
import math
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..errors import InputError
from ..geometry.camera import Camera
from .frame import Frame, FrameSequence
from .landmarks2d import check_contour_kind, validate_landmarks

__all__ = ["ColorFrame", "CameraWarning", "read_image", "read_image_folder", "is_image_folder", "is_image_file",
           "photo_camera", "default_camera", "block_sums_u8", "has_depth", "IMAGE_SUFFIXES", "DEFAULT_FOCAL_35MM", "FOV_RANGE_DEG"]

#: Suffixes read as photos (Pillow reads them all).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
#: 35 mm-equivalent focal length (mm) of a photo without usable EXIF (module docstring).
DEFAULT_FOCAL_35MM = 28.0
#: Diagonal of the 36 x 24 mm film frame (mm), the reference of 35 mm-equivalent focal lengths.
FILM_DIAGONAL_MM = math.hypot(36.0, 24.0)
#: Diagonal fields of view (degrees) an EXIF focal length may give; beyond them it is nonsense.
FOV_RANGE_DEG = (2.0, 150.0)
#: Files whose presence makes a folder another layout, not a folder of photos.
_OTHER_LAYOUTS = ("intrinsics.json", "depth.cal", "synth_frames.json")

# EXIF tags (the Exif sub-IFD): what Pillow's ExifTags.Base calls them
_EXIF_IFD = 0x8769
_ORIENTATION = 0x0112
_FOCAL = 0x920A
_FOCAL_35 = 0xA405
_PLANE_XRES = 0xA20E
_PLANE_UNIT = 0xA210
_PIXEL_X = 0xA002
#: FocalPlaneResolutionUnit codes -> mm per unit (2 inch, 3 cm; 4 mm and 5 um are later additions)
_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 1e-3}


class CameraWarning(UserWarning):
    """A photo's EXIF focal length is nonsense: the next rule (in the end the default) is used."""


#: block-row strips summed at a time by :func:`block_sums_u8`: 32 block rows of a 4000-wide photo
#: keep the strip's 16-bit row sums (under 1 MB) in cache while its columns are added
_STRIP_BLOCK_ROWS = 32


def block_sums_u8(a: np.ndarray, k: int) -> np.ndarray:
    """The sum of each ``k x k`` block of an 8-bit image (the remainder cropped), exact.

    Parameters
    ----------
    a : (h, w, ...) uint8
    k : int
        Block size, px.

    Returns
    -------
    (h // k, w // k, ...) uint16 (``k <= 16``: ``k * k * 255`` fits) or uint32
        The integer sums; their mean is ``sums / (k * k)`` whatever the order of the additions.

    Notes
    -----
    Numpy rather than Pillow's ``Image.reduce`` (in C): that rounds each mean to 8 bits, and
    ``Image.fromarray`` of an RGB array repacks it to 4 bytes a pixel, which costs more than these
    sums. The image is summed in strips of :data:`_STRIP_BLOCK_ROWS` block rows: the ``k`` rows of
    each block row added into 16-bit sums, then each block's ``k`` columns channel by channel,
    while the strip is in cache; a 12 MP photo is read once, in order, with no full-size temporary.
    """
    a = np.asarray(a)
    if a.dtype != np.uint8:
        raise TypeError(f"block_sums_u8 needs uint8 pixels, got {a.dtype}")
    k = int(k)
    img = a.reshape(a.shape[:2] + (-1,))  # (h, w, channels), a grey image one channel
    h, w, c = img.shape[0] // k, img.shape[1] // k, img.shape[2]
    dt = np.uint16 if k * k * 255 <= np.iinfo(np.uint16).max else np.uint32
    out = np.empty((c, h, w), dtype=dt)  # planar while summing: each add then runs along a row
    for r0 in range(0, h, _STRIP_BLOCK_ROWS):
        r1 = min(h, r0 + _STRIP_BLOCK_ROWS)
        strip = img[r0 * k:r1 * k, :w * k]
        rows = strip[0::k].astype(dt)
        for i in range(1, k):
            rows += strip[i::k]
        cols = rows.reshape(r1 - r0, w, k, c)
        for ch in range(c):  # one channel at a time: adds over the 3 interleaved channels loop 3 long
            o = out[ch, r0:r1]
            np.copyto(o, cols[:, :, 0, ch])
            for j in range(1, k):
                o += cols[:, :, j, ch]
    return np.ascontiguousarray(out.transpose(1, 2, 0)).reshape((h, w) + a.shape[2:])


def has_depth(frame) -> bool:
    """Whether ``frame`` has any depth measurement. A colour-only frame's depth (:class:`ColorFrame`:
    one NaN broadcast, zero strides) is answered from its one value: testing a 12 MP photo's
    pixels, as each stage of the fit asks, cost more than its image pyramid."""
    d = np.asarray(frame.depth)
    if d.size and not any(d.strides):
        return bool(np.isfinite(d.flat[0]))
    return bool(np.isfinite(d).any())


@dataclass(frozen=True, eq=False, kw_only=True)
class ColorFrame(Frame):
    """A :class:`~femtools.rgbd.frame.Frame` of a colour-only source (photo, video): depth all NaN.

    Attributes
    ----------
    camera_source : str
        How ``color_camera`` was obtained, in words (``"EXIF FocalLengthIn35mmFilm 26 mm"``,
        ``"default field of view (28 mm equivalent)"``, ``"given: --intrinsics cam.json"``).
    rgb8 : (h, w, 3) uint8 or None
        The decoded 8-bit image ``rgb`` was made from (read-only), when it is ``rgb`` exactly
        (``rgb == rgb8 / 255``). What reads a large photo whole (the detector's reduced copy,
        the fit's image pyramid) reads these 1-byte pixels instead of the 8-byte ones: for a
        12 MP photo, 36 MB instead of 288, through :meth:`block_sums`. A copy with another
        ``rgb`` must drop it (:func:`femtools.fitting.frame_pyramid.downsample_frame` does).

    Notes
    -----
    ``depth`` is one NaN broadcast to the image's size (read-only, zero strides): no 8-byte
    array of a 12 MP photo's size, and every "has it depth" test reads one value. A depth with a
    measurement is refused: such a frame is not colour-only.
    """

    #: no depth sensor: the fit does not ask for a depth term (``Frame`` has none of this)
    color_only: ClassVar[bool] = True
    camera_source: str = ""
    rgb8: np.ndarray | None = field(default=None, repr=False)
    #: k -> the read-only block sums of ``rgb8`` (:meth:`block_sums`), shared by the frame's
    #: copies that keep ``rgb8`` (:meth:`with_landmarks`)
    _sums: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        d = np.asarray(self.depth)
        if not (d.ndim == 2 and d.strides == (0, 0) and np.isnan(d.flat[0])) and np.isfinite(d).any():
            raise InputError(self.source, "a colour-only frame's depth must be all NaN (no measurement)")
        super().__post_init__()
        object.__setattr__(self, "depth", np.broadcast_to(np.float64(np.nan), self.depth.shape))
        if self.rgb8 is not None:
            u8 = np.asarray(self.rgb8)
            if u8.dtype != np.uint8 or u8.shape != self.rgb.shape:
                raise InputError(self.source, f"rgb8 must be uint8 of the rgb's shape {self.rgb.shape}, got "
                                              f"{u8.dtype} {u8.shape}")
            u8 = u8.view()
            u8.flags.writeable = False
            object.__setattr__(self, "rgb8", u8)

    def block_sums(self, k: int) -> np.ndarray | None:
        """:func:`block_sums_u8` of ``rgb8`` (None without it), made once per ``k`` and shared: the
        detector's search copy and the fit's finest image level, when both reduce by the same
        ``k`` (a 1280, 1920 or 3840 px wide image at the default widths), read the pixels once."""
        if self.rgb8 is None:
            return None
        k = int(k)
        if k not in self._sums:
            s = block_sums_u8(self.rgb8, k)
            s.flags.writeable = False
            self._sums[k] = s
        return self._sums[k]

    def derived(self, **changes) -> "ColorFrame":
        """A copy with ``changes`` (field values) not checked again: for arrays femtools made from
        this frame's checked ones (the image pyramid's levels, block means of its pixels in [0, 1]
        by construction), where construction's checks and copies of a level cost more than the
        level's block sums. Arrays given are made read-only; new images drop the block sums."""
        out = copy.copy(self)
        for name, value in changes.items():
            if isinstance(value, np.ndarray) and value.flags.writeable:
                value = value.view()
                value.flags.writeable = False
            object.__setattr__(out, name, value)
        if {"rgb", "rgb8"} & set(changes):
            object.__setattr__(out, "_sums", {})
        return out

    def with_landmarks(self, landmarks, scheme: str | None = None, contour: str | None = None) -> "ColorFrame":
        """A copy carrying ``landmarks``, sharing this frame's images (already checked and
        read-only) instead of checking and copying them again as :meth:`Frame.with_landmarks`
        does: on a 12 MP photo that costs more than the fit."""
        if landmarks is None:
            return super().with_landmarks(landmarks, scheme, contour)
        L, scheme = validate_landmarks(landmarks, scheme, source=self.source, max_missing=self.max_missing_landmarks)
        out = copy.copy(self)
        for name, value in (("landmarks", L), ("landmark_scheme", scheme),
                            ("landmark_contour", check_contour_kind(contour, source=self.source))):
            object.__setattr__(out, name, value)
        return out


def _fov_ok(f_px: float, width: int, height: int) -> bool:
    fov = 2.0 * math.degrees(math.atan(0.5 * math.hypot(width, height) / f_px))
    return FOV_RANGE_DEG[0] <= fov <= FOV_RANGE_DEG[1]


def _number(v) -> float | None:
    """A positive finite EXIF number (rational, int, a 1-tuple of one), else None."""
    if isinstance(v, (tuple, list)) and len(v) == 1:
        v = v[0]
    if isinstance(v, (bytes, str)):
        return None
    try:
        x = float(v)
    except (TypeError, ValueError, ZeroDivisionError, OverflowError):
        return None
    return x if math.isfinite(x) and x > 0 else None


def _centred(f_px: float, width: int, height: int) -> Camera:
    return Camera(fx=f_px, fy=f_px, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height)


def default_camera(width: int, height: int) -> Camera:
    """The camera of a photo without usable EXIF: :data:`DEFAULT_FOCAL_35MM`, centred (module docstring)."""
    return _centred(DEFAULT_FOCAL_35MM * math.hypot(width, height) / FILM_DIAGONAL_MM, int(width), int(height))


def _exif_ifd(exif) -> dict:
    try:
        return dict(exif.get_ifd(_EXIF_IFD))
    except Exception:  # noqa: BLE001 - Pillow raises several kinds on a damaged IFD; no EXIF then
        return {}


def photo_camera(image, width: int, height: int, *, name: str | os.PathLike | None = None) -> tuple[Camera, str]:
    """The camera of a photo from its EXIF, else the default field of view (module docstring).

    Parameters
    ----------
    image : path-like or PIL.Image.Image
        The photo (only its EXIF is read).
    width, height : int
        The size of the image as femtools reads it (after the EXIF orientation), px.
    name : path-like, optional
        Named in warnings (default: the path, or the image's ``filename``).

    Returns
    -------
    camera : Camera
        ``fx = fy``, principal point at the image centre.
    how : str
        How the focal length was obtained, in words.

    Warns
    -----
    CameraWarning
        Naming the file and the tag when an EXIF focal length is nonsense.
    """
    from PIL import Image

    if isinstance(image, Image.Image):
        exif, src = image.getexif(), name or getattr(image, "filename", "") or "image"
    else:
        src = name or image
        try:
            with Image.open(image) as img:
                exif = img.getexif()
        except (OSError, ValueError) as exc:
            raise InputError(image, f"not a readable image ({exc})") from None
    ifd = _exif_ifd(exif)
    width, height = int(width), int(height)
    diag = math.hypot(width, height)

    def nonsense(tag: str, value) -> None:
        warnings.warn(CameraWarning(f"{src}: EXIF {tag} = {value!r} is nonsense (zero, negative, not a number or "
                                    f"a field of view outside {FOV_RANGE_DEG[0]:g}-{FOV_RANGE_DEG[1]:g} degrees); "
                                    "not used"), stacklevel=3)

    if _FOCAL_35 in ifd:
        f35 = _number(ifd[_FOCAL_35])
        if f35 is not None and _fov_ok(f35 * diag / FILM_DIAGONAL_MM, width, height):
            return _centred(f35 * diag / FILM_DIAGONAL_MM, width, height), f"EXIF FocalLengthIn35mmFilm {f35:g} mm"
        nonsense("FocalLengthIn35mmFilm", ifd[_FOCAL_35])
    if _FOCAL in ifd and _PLANE_XRES in ifd:
        f_mm, xres = _number(ifd[_FOCAL]), _number(ifd[_PLANE_XRES])
        unit = _UNIT_MM.get(ifd.get(_PLANE_UNIT, 2))  # the standard's default unit is the inch
        px_w = _number(ifd.get(_PIXEL_X))
        if f_mm is not None and xres is not None and unit is not None:
            # the sensor's density refers to the image as captured; a resized file scales it
            rotated = _orientation(exif) in (5, 6, 7, 8)
            f_px = f_mm * xres / unit * ((height if rotated else width) / px_w if px_w else 1.0)
            if _fov_ok(f_px, width, height):
                return _centred(f_px, width, height), f"EXIF FocalLength {f_mm:g} mm and FocalPlaneXResolution"
        nonsense("FocalLength/FocalPlaneXResolution", (ifd[_FOCAL], ifd[_PLANE_XRES], ifd.get(_PLANE_UNIT)))
    return default_camera(width, height), f"default field of view ({DEFAULT_FOCAL_35MM:g} mm equivalent)"


def _orientation(exif) -> int:
    try:
        return int(exif.get(_ORIENTATION, 1))
    except (TypeError, ValueError):
        return 1


#: Pillow's modes of a 16-bit grey image (a 16-bit PNG or TIFF opens as one of them)
_GREY16 = ("I;16", "I;16B", "I;16L", "I;16N", "I")


def _grey16_to_rgb8(path: Path, a: np.ndarray) -> np.ndarray:
    """A 16-bit grey image as 8-bit RGB (its top 8 bits, as Pillow reduces 16-bit colour);
    mode ``I`` is 32-bit, taken as 16-bit when its values fit."""
    a = np.asarray(a)
    if a.size and (a.min() < 0 or a.max() > 65535):
        raise InputError(path, f"image is 32-bit grey with values {a.min()}..{a.max()}; expected 8-bit RGB or 16-bit grey")
    u8 = (a.astype(np.uint32) >> 8).astype(np.uint8)
    return np.repeat(u8[..., None], 3, axis=2)


def _read_rgb(path: Path):
    """``(rgb (h, w, 3) float64 [0, 1], PIL image with EXIF, the 8-bit rgb)``, upright; one full-size float array."""
    from PIL import ImageOps

    from .images import _open

    img = _open(path)
    exif = img.getexif()
    up = ImageOps.exif_transpose(img) if _orientation(exif) != 1 else img
    if up.mode in _GREY16:
        u8 = _grey16_to_rgb8(path, np.asarray(up))
    else:
        if up.mode not in ("RGB", "RGBA", "L", "LA", "P", "CMYK", "YCbCr"):
            raise InputError(path, f"image has mode {up.mode}; expected 8-bit RGB (or grey/RGBA, or 16-bit grey)")
        if up.mode != "RGB":
            up = up.convert("RGB")
        u8 = np.asarray(up)
    # one float64 array straight from the 8-bit one (arr / 255 after astype would make two)
    rgb = np.divide(u8, 255.0, dtype=np.float64)
    return rgb, img, u8


def read_image(path: str | os.PathLike, *, camera: Camera | None = None, index: int = 0) -> ColorFrame:
    """One photo (PNG, JPEG, ...; any size) as a colour-only frame.

    Parameters
    ----------
    path : path-like
    camera : Camera, optional
        The colour camera; by default from the EXIF or the default field of view
        (:func:`photo_camera`). Its size must be the image's (see
        :func:`femtools.rgbd.camera_options.fit_camera` to scale one).
    index : int
        The frame number given to the frame.

    Returns
    -------
    ColorFrame
        ``rgb (h, w, 3)`` float64 [0, 1]; ``depth (h, w)`` all NaN in the colour camera.

    Raises
    ------
    InputError
        Naming the file: not found, not a readable image, a camera of another size.
    """
    path = Path(path)
    rgb, img, u8 = _read_rgb(path)
    h, w = rgb.shape[:2]
    if camera is None:
        camera, how = photo_camera(img, w, h, name=path)
    else:
        how = "given"
        if camera.shape != (h, w):
            raise InputError(path, f"image is {w}x{h} but the camera given is {camera.width}x{camera.height}")
    # a zero-stride NaN view: the Frame's own copy is the only full-size depth array
    depth = np.broadcast_to(np.float64(np.nan), (h, w))
    return ColorFrame(rgb=rgb, depth=depth, color_camera=camera, depth_camera=camera, index=index,
                      source=str(path), camera_source=how, rgb8=u8)


def is_image_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a file with a photo's suffix (:data:`IMAGE_SUFFIXES`)."""
    p = Path(path)
    return p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES


def _natural_key(name: str):
    """``img2`` before ``img10``: digit runs compare as numbers."""
    return [(0, int(t), t) if t.isdigit() else (1, 0, t.lower()) for t in re.split(r"(\d+)", name)]


def image_files(folder: str | os.PathLike) -> list[Path]:
    """The photos of ``folder`` in natural name order (hidden files skipped)."""
    d = Path(folder)
    files = [p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
             and p.is_file()]
    return sorted(files, key=lambda p: _natural_key(p.name))


def is_image_folder(path: str | os.PathLike) -> bool:
    """A folder holding photos and none of the marker files of another layout
    (``intrinsics.json``, ``depth.cal``, ``synth_frames.json``)."""
    p = Path(path)
    if not p.is_dir() or any((p / m).exists() for m in _OTHER_LAYOUTS):
        return False
    return bool(image_files(p))


def read_image_folder(path: str | os.PathLike, *, camera: Camera | None = None) -> FrameSequence:
    """A folder of photos as a lazy sequence: frame numbers 0..n-1 in natural name order.

    Each photo is read when its frame is accessed, with its own size and EXIF camera
    (:func:`photo_camera`) unless ``camera`` is given (then every photo must have its size).

    Raises
    ------
    InputError
        Naming the folder when it holds no photo; on access, naming the photo that cannot be read.
    """
    p = Path(path)
    if not p.is_dir():
        raise InputError(p, "image folder not found")
    files = image_files(p)
    if not files:
        raise InputError(p, f"holds no image ({', '.join(IMAGE_SUFFIXES)})")
    seq = FrameSequence(range(len(files)), lambda n: read_image(files[n], camera=camera, index=n), source=p)
    seq.files = tuple(files)  # frame number -> photo, for landmark files named like the photos
    return seq
