"""Basel Face Model 2009 (``PublicMM1/01_MorphableModel.mat``; Paysan et al. 2009).

Fields (N = 53,490 vertices, 199 components, 106,466 triangles in the release):

==========  ===============  ==============================================================
shapeMU     (3N, 1) float32  mean shape, micrometres, x1 y1 z1 x2 ...
shapePC     (3N, K) float32  orthonormal principal components
shapeEV     (K, 1) float32   standard deviations (not variances), micrometres
texMU       (3N, 1) float32  mean albedo, RGB 0..255
texPC       (3N, M) float32  orthonormal components
texEV       (M, 1) float32   standard deviations, 0..255
tl          (T, 3)           1-based triangles, wound clockwise seen from outside
segbin      (N, 4)           optional binary 4-segment mask (nose, eyes, mouth, rest)
==========  ===============  ==============================================================

On load: micrometres -> mm (x 1e-3), 0..255 -> [0, 1], 1-based -> 0-based, winding flipped to
CCW (columns 1 and 2 swapped), recorded in ``DonorModel.source``. The winding is then checked
on the mean shape (:func:`femtools.geometry.orientation.orient_outward`): a file written by
another tool with counter-clockwise ``tl`` (so inward after the flip) is turned back outward,
with an :class:`~femtools.geometry.orientation.OrientationWarning` naming the file. The
release is a MATLAB v5 file read by :func:`scipy.io.loadmat`; a v7.3 (HDF5) re-save is read with h5py instead.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import DatasetError
from ..geometry.orientation import orient_outward
from .bfm import DonorModel, mask_from_segments, name_segments, order_segments, segments_from_mask

__all__ = ["read_bfm2009", "write_bfm2009", "BFM2009_SEGMENT_NAMES", "REQUIRED_FIELDS"]

#: Segment order of ``segbin`` columns as the BFM documentation lists them.
BFM2009_SEGMENT_NAMES = ("nose", "eyes", "mouth", "rest")
REQUIRED_FIELDS = ("shapeMU", "shapePC", "shapeEV", "texMU", "texPC", "texEV", "tl")
UM_TO_MM = 1e-3
_FIELDS = REQUIRED_FIELDS + ("segbin",)


def _load_fields(path: Path) -> tuple[dict, str]:
    import scipy.io

    try:
        raw = scipy.io.loadmat(path, variable_names=list(_FIELDS))
        return {k: raw[k] for k in _FIELDS if k in raw}, "matlab-v5"
    except NotImplementedError:  # scipy: "Please use HDF reader for matlab v7.3 files"
        pass
    except (ValueError, TypeError, OSError, scipy.io.matlab.MatReadError) as exc:
        raise DatasetError(path, f"not a readable MATLAB file ({exc})") from None
    import h5py

    try:
        with h5py.File(path, "r") as f:
            # MATLAB writes column-major: HDF5 shapes are reversed, hence the transpose.
            return {k: np.asarray(f[k]).T for k in _FIELDS if k in f}, "matlab-v7.3"
    except OSError as exc:
        raise DatasetError(path, f"not a readable MATLAB v7.3 file ({exc})") from None


def _column(fields, key, path, length=None):
    a = np.asarray(fields[key])
    if a.ndim == 2 and 1 in a.shape:
        a = a.reshape(-1)
    if a.ndim != 1 or (length is not None and len(a) != length):
        want = f"({length}, 1)" if length is not None else "a column vector"
        raise DatasetError(path, f"field {key} must be {want}, got shape {np.asarray(fields[key]).shape}")
    return a


def _check_unit_columns(basis: np.ndarray, key: str, path: Path) -> float:
    norms = np.linalg.norm(basis[:, : min(basis.shape[1], 10)].astype(np.float64), axis=0)
    if len(norms) and np.abs(norms - 1).max() > 1e-3:
        raise DatasetError(path, f"field {key} columns are not unit-norm (norms {norms[:3].round(4).tolist()} ...)")
    return float(np.abs(norms - 1).max()) if len(norms) else 0.0


def read_bfm2009(path: str | os.PathLike, *, segment_names: tuple | None = None) -> DonorModel:
    """Read ``01_MorphableModel.mat`` as a :class:`DonorModel` (mm, [0, 1], CCW).

    ``segbin`` columns are named in the documented order :data:`BFM2009_SEGMENT_NAMES`, or by
    ``segment_names`` (one name per column, in column order) when given.

    Raises
    ------
    DatasetError
        Naming the file and field: a missing field, a wrong shape, non-unit components,
        triangle indices out of 1..N, NaN values.

    Warns
    -----
    OrientationWarning
        When ``tl`` is counter-clockwise (inward once read as BFM's clockwise): reversed.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "BFM 2009 model file not found")
    fields, fmt = _load_fields(path)
    missing = [k for k in REQUIRED_FIELDS if k not in fields]
    if missing:
        raise DatasetError(path, f"missing field(s) {', '.join(missing)} (not a BFM 2009 01_MorphableModel.mat?)")
    mu = _column(fields, "shapeMU", path)
    if len(mu) % 3:
        raise DatasetError(path, f"field shapeMU has {len(mu)} entries, not a multiple of 3")
    n3 = len(mu)
    n = n3 // 3
    pcs = {}
    for pc, ev in (("shapePC", "shapeEV"), ("texPC", "texEV")):
        P = np.asarray(fields[pc])
        if P.ndim != 2 or P.shape[0] != n3:
            raise DatasetError(path, f"field {pc} must be ({n3}, K), got {P.shape}")
        pcs[pc] = P
        pcs[ev] = _column(fields, ev, path, P.shape[1])
    tex_mu = _column(fields, "texMU", path, n3)
    tl = np.asarray(fields["tl"])
    if tl.ndim != 2 or tl.shape[1] != 3:
        raise DatasetError(path, f"field tl must be (T, 3), got {tl.shape}")
    if tl.dtype.kind == "f" and not np.array_equal(tl, np.round(tl)):
        raise DatasetError(path, "field tl holds non-integer indices")
    tl = tl.astype(np.int64)
    if len(tl) and (tl.min() < 1 or tl.max() > n):
        raise DatasetError(path, f"field tl indices must be 1..{n} (1-based), got {tl.min()}..{tl.max()}")
    for key, arr in (("shapeMU", mu), ("texMU", tex_mu), ("shapeEV", pcs["shapeEV"]), ("texEV", pcs["texEV"])):
        if not np.isfinite(arr).all():
            raise DatasetError(path, f"field {key} contains NaN or infinite values")
    dev = {k: _check_unit_columns(pcs[k], k, path) for k in ("shapePC", "texPC")}
    shape_mean = mu.astype(np.float64).reshape(n, 3) * UM_TO_MM
    oriented = orient_outward(shape_mean, (tl - 1)[:, [0, 2, 1]], name=str(path),
                              what="triangles of field tl (read as BFM 2009's clockwise)")
    segments, names, overlap = None, (), 0
    if "segbin" in fields:
        sb = np.asarray(fields["segbin"])
        if sb.ndim == 2 and sb.shape[0] != n and sb.shape[1] == n:
            sb = sb.T
        if sb.ndim != 2 or sb.shape[0] != n:
            raise DatasetError(path, f"field segbin must be ({n}, 4), got {np.asarray(fields['segbin']).shape}")
        segments, overlap = segments_from_mask(sb)
        names = name_segments(sb.shape[1], segment_names, BFM2009_SEGMENT_NAMES, path)
    return DonorModel(
        shape_mean=shape_mean,
        shape_basis=pcs["shapePC"].astype(np.float32, copy=False),
        shape_std=pcs["shapeEV"].astype(np.float64) * UM_TO_MM,
        tex_mean=tex_mu.astype(np.float64).reshape(n, 3) / 255.0,
        tex_basis=pcs["texPC"].astype(np.float32, copy=False),
        tex_std=pcs["texEV"].astype(np.float64) / 255.0,
        F=oriented.faces,
        segments=segments,
        segment_names=names,
        source={
            "path": str(path),
            "format": f"bfm2009 ({fmt})",
            "shape_unit_factor": UM_TO_MM,
            "shape_unit": "um",
            "tex_scale": 1 / 255.0,
            "faces": "1-based -> 0-based, " + ("kept: the file's tl is already CCW (not BFM's clockwise)"
                                               if oriented.flipped else "winding flipped to CCW"),
            "orientation": oriented.to_dict(),
            "basis_norm_deviation": dev,
            "segment_overlap_vertices": overlap,
        },
    )


def write_bfm2009(path: str | os.PathLike, donor: DonorModel) -> Path:
    """Write ``donor`` in the real BFM 2009 layout (µm, 0..255, 1-based, BFM winding).

    A MATLAB v5 ``.mat`` (what :func:`read_bfm2009` reads back exactly, up to float32
    rounding of the means); written atomically.
    """
    import scipy.io

    data = {
        "shapeMU": (donor.shape_mean.reshape(-1, 1) / UM_TO_MM).astype(np.float32),
        "shapePC": np.asarray(donor.shape_basis, dtype=np.float32),
        "shapeEV": (donor.shape_std.reshape(-1, 1) / UM_TO_MM).astype(np.float32),
        "texMU": (donor.tex_mean.reshape(-1, 1) * 255.0).astype(np.float32),
        "texPC": np.asarray(donor.tex_basis, dtype=np.float32),
        "texEV": (donor.tex_std.reshape(-1, 1) * 255.0).astype(np.float32),
        "tl": (donor.F[:, [0, 2, 1]] + 1).astype(np.float64),
    }
    if donor.segments is not None:
        # segbin stores segments by column position, read back in BFM's documented order: lay the
        # columns out in that order, by name, so a write/read round trip keeps every segment
        names = tuple(donor.segment_names)
        if names and set(names) <= set(BFM2009_SEGMENT_NAMES):
            # columns up to the last segment present in BFM's order (a subset keeps its names)
            used = tuple(nm for nm in BFM2009_SEGMENT_NAMES[:max(BFM2009_SEGMENT_NAMES.index(x) for x in names) + 1])
            labels, order = order_segments(donor.segments, names, used)
        elif names:
            raise DatasetError(path, f"segments {list(names)} cannot be stored in segbin, whose columns are "
                                     f"{list(BFM2009_SEGMENT_NAMES)}")
        else:
            labels, order = donor.segments, ()
        k = max(len(order), int(np.max(labels, initial=-1)) + 1, 1)
        data["segbin"] = mask_from_segments(labels, k)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            scipy.io.savemat(fh, data, do_compression=False, oned_as="column")
            # savemat stamps the creation time into the 116-byte MATLAB 5 text header; a fixed
            # header makes the file a pure function of its content (same seed, same bytes).
            fh.seek(0)
            fh.write(_MAT_HEADER)
    return Path(path)


_MAT_HEADER = b"MATLAB 5.0 MAT-file, written by femtools".ljust(116, b" ")
