"""FaceWarehouse ``shape.bs``: one tester's blendshapes in one little-endian binary file.

Layout (as read by FaceWarehouse's own loader)::

    int32 nShapes            number of expressions besides the neutral (46 in the release)
    int32 nVerts             11,510 in the release
    int32 nFaces             faces of the (quad) mesh
    float32[(nShapes + 1) * nVerts * 3]   neutral first, then shapes 1..nShapes, xyz per vertex
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import DatasetError

__all__ = ["read_shape_bs", "read_shape_bs_header", "write_shape_bs", "read_shape_bs_into", "HEADER_BYTES"]

HEADER_BYTES = 12


def read_shape_bs_header(path: str | os.PathLike) -> tuple[int, int, int]:
    """Return ``(n_shapes_total, n_verts, n_faces)`` with ``n_shapes_total = nShapes + 1``.

    The file size is checked against the header, so a truncated (or padded) file is caught
    without reading its body.

    Raises
    ------
    DatasetError
        Missing file, short header, negative counts, or a size inconsistent with the header.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(HEADER_BYTES)
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
        raise DatasetError(path, "shape.bs file not found") from None
    if len(head) < HEADER_BYTES:
        raise DatasetError(path, f"truncated: {size} bytes, shorter than the 12-byte header")
    n_shapes, n_verts, n_faces = (int(x) for x in np.frombuffer(head, dtype="<i4", count=3))
    if n_shapes < 0 or n_verts <= 0 or n_faces < 0:
        raise DatasetError(path, f"corrupt header: nShapes={n_shapes}, nVerts={n_verts}, nFaces={n_faces}")
    expected = HEADER_BYTES + (n_shapes + 1) * n_verts * 3 * 4
    if size != expected:
        what = "truncated" if size < expected else "has trailing bytes"
        raise DatasetError(
            path,
            f"{what}: {size} bytes but the header (nShapes={n_shapes}, nVerts={n_verts}) implies {expected}",
        )
    return n_shapes + 1, n_verts, n_faces


def read_shape_bs_into(path: str | os.PathLike, out: np.ndarray) -> tuple[int, int, int]:
    """Fill ``out (E, n, 3) float32`` (C-contiguous) with the first ``E`` shapes of a file.

    Reads straight into ``out`` (no intermediate copy), which is how
    :func:`~femtools.datasets.facewarehouse.read_facewarehouse` fills its one preallocated
    tensor. Returns the header like :func:`read_shape_bs_header`.
    """
    path = Path(path)
    S, n, nf = read_shape_bs_header(path)
    E = out.shape[0]
    if out.dtype != np.float32 or not out.flags.c_contiguous or out.shape[1:] != (n, 3):
        raise ValueError(f"out must be C-contiguous float32 (E, {n}, 3), got {out.dtype} {out.shape}")
    if E > S:
        raise DatasetError(path, f"holds {S} shapes (neutral + {S - 1}) but {E} were requested")
    with open(path, "rb") as fh:
        fh.seek(HEADER_BYTES)
        got = fh.readinto(memoryview(out).cast("B"))
    if got != out.nbytes:
        raise DatasetError(path, f"truncated while reading: got {got} of {out.nbytes} bytes")
    if sys.byteorder != "little":  # the format is little-endian on disk
        out.byteswap(inplace=True)
    return S, n, nf


def read_shape_bs(path: str | os.PathLike) -> np.ndarray:
    """Read all shapes of a ``shape.bs``.

    Returns
    -------
    shapes : (S, n, 3) float32
        Neutral first (``S = nShapes + 1``), in the file's unit.
    """
    S, n, _ = read_shape_bs_header(path)
    out = np.empty((S, n, 3), dtype=np.float32)
    read_shape_bs_into(path, out)
    return out


def write_shape_bs(path: str | os.PathLike, shapes, n_faces: int) -> Path:
    """Write ``shapes (S, n, 3)`` (neutral first) as ``shape.bs`` atomically.

    Parameters
    ----------
    path : str or PathLike
    shapes : (S, n, 3) float array
        Stored as little-endian float32; ``nShapes = S - 1`` in the header.
    n_faces : int
        Face count of the mesh topology, stored in the header.
    """
    shapes = np.asarray(shapes)
    if shapes.ndim != 3 or shapes.shape[2] != 3 or shapes.shape[0] < 1 or shapes.shape[1] < 1:
        raise DatasetError(path, f"shapes must be (S >= 1, n, 3), got {shapes.shape}")
    if not np.isfinite(shapes).all():
        raise DatasetError(path, "shapes contain NaN or infinite values")
    header = np.array([shapes.shape[0] - 1, shapes.shape[1], int(n_faces)], dtype="<i4")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(header.tobytes())
            # One shape at a time: a float64 input is never converted wholesale.
            for s in shapes:
                fh.write(np.ascontiguousarray(s, dtype="<f4").tobytes())
    return Path(path)
