"""Colour and 16-bit depth images on disk (PNG/JPEG through Pillow), converted at the boundary.

Colour files are 8-bit RGB (grey, palette and RGBA are converted to RGB); inside femtools they
are ``(h, w, 3)`` float64 in [0, 1]. Depth files are 16-bit single-channel PNG in millimetres
with 0 = no measurement; inside femtools ``(h, w)`` float64 mm with NaN.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["read_color", "write_color", "read_depth_png", "write_depth_png", "depth_to_uint16", "image_size"]

_COLOR_MODES = {"RGB", "RGBA", "L", "LA", "P", "CMYK", "YCbCr"}
_DEPTH_MODES = {"I;16", "I;16B", "I;16L", "I"}


def _open(path: Path):
    from PIL import Image, UnidentifiedImageError

    try:
        img = Image.open(path)
        img.load()
    except FileNotFoundError:
        raise InputError(path, "image file not found") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise InputError(path, f"not a readable image ({exc})") from None
    return img


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """``(width, height)`` from the image header only."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            return img.size
    except FileNotFoundError:
        raise InputError(path, "image file not found") from None
    except (UnidentifiedImageError, OSError) as exc:
        raise InputError(path, f"not a readable image ({exc})") from None


def read_color(path: str | os.PathLike) -> np.ndarray:
    """(h, w, 3) float64 in [0, 1] from an 8-bit PNG/JPEG."""
    path = Path(path)
    img = _open(path)
    if img.mode not in _COLOR_MODES:
        raise InputError(path, f"colour image has mode {img.mode}; expected 8-bit RGB (or grey/RGBA)")
    arr = np.asarray(img.convert("RGB"), dtype=np.float64)
    return arr / 255.0


def _encode(img, suffix: str, path) -> bytes:
    buf = io.BytesIO()
    if suffix == ".png":
        img.save(buf, format="PNG")
    elif suffix in (".jpg", ".jpeg"):
        img.save(buf, format="JPEG", quality=95)
    else:
        raise InputError(path, f"unsupported image type {suffix or '(none)'}; expected .png or .jpg")
    return buf.getvalue()


def write_color(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write (h, w, 3) float [0, 1] as 8-bit PNG or JPEG (by suffix), atomically."""
    from PIL import Image

    from ..atomic import write_bytes

    rgb = np.asarray(rgb, dtype=np.float64)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(path, f"rgb must be (h, w, 3), got shape {rgb.shape}")
    u8 = np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)
    return write_bytes(path, _encode(Image.fromarray(u8), Path(path).suffix.lower(), path))


def read_depth_png(path: str | os.PathLike) -> np.ndarray:
    """(h, w) float64 mm, NaN where the file stores 0, from a 16-bit PNG."""
    path = Path(path)
    img = _open(path)
    if img.mode not in _DEPTH_MODES:
        bits = "8-bit" if img.mode in ("L", "P", "RGB", "RGBA", "LA") else img.mode
        raise InputError(path, f"depth PNG is {bits} ({img.mode}); expected 16-bit single-channel, mm")
    raw = np.asarray(img)
    if raw.ndim != 2:
        raise InputError(path, f"depth PNG has shape {raw.shape}; expected one channel")
    if raw.min(initial=0) < 0 or raw.max(initial=0) > 65535:
        raise InputError(path, "depth values outside the 16-bit range")
    depth = raw.astype(np.float64)
    depth[raw == 0] = np.nan
    return depth


def depth_to_uint16(depth: np.ndarray, path, *, limit: int = 65535) -> np.ndarray:
    """Float mm with NaN -> rounded integers with 0 for missing; refuses values beyond ``limit``."""
    depth = np.asarray(depth, dtype=np.float64)
    missing = np.isnan(depth)
    vals = np.where(missing, 0.0, np.rint(depth))
    if (vals < 0).any() or (vals > limit).any():
        raise InputError(path, f"depth outside 0..{limit} mm cannot be stored")
    if ((vals == 0) & ~missing).any():
        raise InputError(path, "depth below 0.5 mm would be stored as 0 (missing)")
    return vals.astype(np.uint16 if limit <= 65535 else np.int64)


def write_depth_png(path: str | os.PathLike, depth: np.ndarray) -> Path:
    """Write (h, w) float mm (NaN missing) as a 16-bit PNG (mm, 0 = missing), atomically."""
    from PIL import Image

    from ..atomic import write_bytes

    u16 = depth_to_uint16(depth, path)
    if u16.ndim != 2:
        raise InputError(path, f"depth must be (h, w), got shape {u16.shape}")
    return write_bytes(path, _encode(Image.fromarray(u16), ".png", path))
