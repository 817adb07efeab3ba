"""Meshes for mesh viewers: a PLY with vertex colours, an OBJ with its material and texture.

MeshLab, Blender and trimesh show per-vertex colours from a PLY's ``uchar red, green, blue``
vertex properties, and a texture from an OBJ's ``mtllib`` / ``usemtl`` statements, the MTL's
``map_Kd`` and the image beside them. :func:`write_colored_ply` writes the first,
:func:`write_textured_obj` the second (three files, each written atomically; the OBJ last, so
an OBJ on disk never names a material or image that is not there yet).

Texture orientation: image row 0 is ``v = 1`` (the top of the UV square), the convention of
OBJ viewers and of :mod:`femtools.uv` texture maps, so maps are written as they are.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, write_bytes, write_text
from ..errors import InputError

__all__ = ["write_colored_ply", "write_textured_obj", "textured_obj_files"]

# material and file names go into OBJ/MTL statements, which end at whitespace
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")


def write_colored_ply(path: str | os.PathLike, V, F, colors) -> Path:
    """Write a mesh with per-vertex colours as a binary little-endian PLY, atomically.

    Parameters
    ----------
    path : str or PathLike
    V : (n, 3) float, mm
    F : (m, k) int, 0-based (triangles or uniform polygons)
    colors : (n, 3) float, RGB in [0, 1]
        Rounded to 8 bits per channel (``property uchar red/green/blue``).

    Returns
    -------
    Path

    Raises
    ------
    MeshValidationError
        Naming the file: bad vertices, faces, or colours (shape, NaN, outside [0, 1]).
    """
    from .ply import write_ply

    return write_ply(path, V, F, binary=True, colors=colors)


def textured_obj_files(path: str | os.PathLike) -> dict:
    """The three files :func:`write_textured_obj` writes for ``path`` (``x.obj``): ``obj``,
    ``mtl`` (``x.mtl``) and ``png`` (``x.png``), all in the OBJ's folder."""
    p = Path(path)
    return {"obj": p, "mtl": p.with_suffix(".mtl"), "png": p.with_suffix(".png")}


def _write_texture(texture, dest: Path) -> Path:
    """Write ``texture`` (an ``(h, w, 3)`` image in [0, 1] or uint8, or a PNG file) to ``dest``."""
    if isinstance(texture, (str, os.PathLike)):
        import io

        from PIL import Image, UnidentifiedImageError

        src = Path(texture)
        try:
            data = src.read_bytes()
            with Image.open(io.BytesIO(data)) as im:
                fmt = im.format
                im.load()  # decodes: a truncated file fails here, not in the viewer
        except (FileNotFoundError, IsADirectoryError):
            raise InputError(src, "texture image not found") from None
        except (UnidentifiedImageError, OSError, SyntaxError) as exc:
            raise InputError(src, f"not a readable PNG image ({exc})") from None
        if fmt != "PNG":
            raise InputError(src, f"texture must be a PNG image, got {fmt}")
        return write_bytes(dest, data)
    from ..uv.bake import write_png

    tex = np.asarray(texture)
    if tex.ndim != 3 or tex.shape[2] != 3 or min(tex.shape[:2]) < 1:
        raise InputError(dest, f"texture must be an (h, w, 3) RGB image, got shape {tex.shape}")
    if tex.dtype != np.uint8:
        try:
            t = np.asarray(tex, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(dest, f"texture is not numeric ({exc})") from None
        if not np.isfinite(t).all() or t.min() < 0.0 or t.max() > 1.0:
            raise InputError(dest, "texture must be finite RGB in [0, 1] (clip it first)")
    return write_png(dest, tex)


def write_textured_obj(path: str | os.PathLike, V, faces, uv, faces_uv, texture, *,
                       name: str | None = None) -> dict:
    """Write a textured mesh: ``x.obj`` (``mtllib x.mtl``, ``usemtl``), ``x.mtl`` and ``x.png``.

    Parameters
    ----------
    path : str or PathLike
        The OBJ file (suffix ``.obj``); the MTL and PNG are written beside it with its stem.
    V : (n, 3) float, mm
    faces : (m, k) int or sequence of int arrays, 0-based polygons
    uv : (t, 2) float
        Texture coordinates in [0, 1]^2 (``v = 1`` is image row 0).
    faces_uv : same layout as ``faces``
        The uv index of each face corner (per-vertex UVs: ``faces_uv = faces``).
    texture : (h, w, 3) float in [0, 1] (or uint8), or path of a PNG file
        The image; a PNG file is checked to decode and copied as it is.
    name : str, optional
        Material name (default: the file stem); letters, digits, ``_.-`` only.

    Returns
    -------
    dict of str -> Path
        ``obj``, ``mtl``, ``png`` (:func:`textured_obj_files`).

    Raises
    ------
    InputError
        Naming the file: not ``.obj``, a name OBJ/MTL statements cannot hold, no UVs, a bad
        texture; :class:`~femtools.errors.MeshValidationError` for bad vertices or faces.
    """
    from .obj import write_obj
    from .types import PolyMesh

    files = textured_obj_files(path)
    obj = files["obj"]
    if obj.suffix.lower() != ".obj":
        raise InputError(obj, "a textured mesh is written as .obj (with .mtl and .png beside it)")
    material = obj.stem if name is None else str(name)
    for label, value in (("file name", obj.stem), ("material name", material)):
        if not _SAFE_NAME.match(value):
            raise InputError(obj, f"{label} {value!r} must be letters, digits, '_', '.' or '-' (OBJ/MTL statements "
                                  "end at whitespace)")
    if uv is None or faces_uv is None:
        raise InputError(obj, "a textured OBJ needs uv and faces_uv")
    mesh = PolyMesh(V, faces, uv, faces_uv, name=str(obj))  # checked before any file is written
    _write_texture(texture, files["png"])
    write_text(files["mtl"], "# written by femtools\n"
                             f"newmtl {material}\n"
                             "Ka 0 0 0\nKd 1 1 1\nKs 0 0 0\nillum 1\n"
                             f"map_Kd {files['png'].name}\n")
    # femtools' OBJ writer writes geometry only: the two material statements are put in front
    # inside the same atomic write (usemtl before the faces applies to all of them) rather than
    # writing a second OBJ writer here.
    with atomic_path(obj) as tmp:
        write_obj(tmp, mesh.V, mesh.faces, mesh.uv, mesh.faces_uv)
        body = tmp.read_text(encoding="ascii")
        tmp.write_text(f"mtllib {files['mtl'].name}\nusemtl {material}\n" + body, encoding="ascii")
    return files
