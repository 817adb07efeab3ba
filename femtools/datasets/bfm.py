"""The donor model (Basel Face Model) in femtools units, whatever file it came from.

The paper (Sec. II-B) takes the PCA albedo of BFM and its 4-segment mask and transfers them
to the bilinear model by registration; :class:`DonorModel` is what those stages consume.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..arrays import readonly_copy
from ..errors import DatasetError

__all__ = ["DonorModel", "DONOR_SUFFIXES", "read_donor", "segments_from_mask", "mask_from_segments"]




@dataclass(frozen=True, eq=False)
class DonorModel:
    """A PCA face model (shape + albedo) converted to femtools conventions.

    Attributes
    ----------
    shape_mean : (n, 3) float64, mm
    shape_basis : (3n, K) float32
        Orthonormal (unit) columns in the ``x0, y0, z0, x1, ...`` order.
    shape_std : (K,) float64, mm
        Standard deviation of each shape coefficient.
    tex_mean : (n, 3) float64, RGB in [0, 1]
    tex_basis : (3n, M) float32, unit columns
    tex_std : (M,) float64, [0, 1] colour units
    F : (m, 3) int64
        Triangles, 0-based, CCW seen from outside.
    segments : (n,) int8 or None
        Index into ``segment_names`` per vertex, -1 where no segment applies.
    segment_names : tuple of str
    source : dict
        File, format, unit factors applied, anything else a loader wants recorded.
    exp_basis : (3n, L) float32 or None
        Expression PCA (BFM 2017 only), unit columns.
    exp_std : (L,) float64 or None, mm
    """

    shape_mean: np.ndarray
    shape_basis: np.ndarray
    shape_std: np.ndarray
    tex_mean: np.ndarray
    tex_basis: np.ndarray
    tex_std: np.ndarray
    F: np.ndarray
    segments: np.ndarray | None = None
    segment_names: tuple = ()
    source: dict = field(default_factory=dict)
    exp_basis: np.ndarray | None = None
    exp_std: np.ndarray | None = None

    def __post_init__(self):
        name = str(self.source.get("path", "donor model"))
        sm = np.asarray(self.shape_mean)
        if sm.ndim != 2 or sm.shape[1] != 3:
            raise DatasetError(name, f"shape_mean must be (n, 3), got {sm.shape}")
        n = sm.shape[0]
        checks = [
            ("shape_basis", self.shape_basis, 2, 3 * n),
            ("tex_basis", self.tex_basis, 2, 3 * n),
        ]
        for label, arr, ndim, rows in checks:
            a = np.asarray(arr)
            if a.ndim != ndim or a.shape[0] != rows:
                raise DatasetError(name, f"{label} must be (3n={rows}, K), got {a.shape}")
        if np.asarray(self.tex_mean).shape != (n, 3):
            raise DatasetError(name, f"tex_mean must be ({n}, 3), got {np.asarray(self.tex_mean).shape}")
        for label, std, basis in (("shape_std", self.shape_std, self.shape_basis), ("tex_std", self.tex_std, self.tex_basis)):
            if np.asarray(std).shape != (np.asarray(basis).shape[1],):
                raise DatasetError(name, f"{label} must have one entry per basis column, got {np.asarray(std).shape}")
        F = np.asarray(self.F)
        if F.ndim != 2 or F.shape[1] != 3 or (len(F) and (F.min() < 0 or F.max() >= n)):
            raise DatasetError(name, f"F must be (m, 3) with indices in 0..{n - 1}")
        object.__setattr__(self, "shape_mean", readonly_copy(sm, np.float64))
        object.__setattr__(self, "shape_basis", readonly_copy(self.shape_basis, np.float32))
        object.__setattr__(self, "shape_std", readonly_copy(self.shape_std, np.float64))
        object.__setattr__(self, "tex_mean", readonly_copy(self.tex_mean, np.float64))
        object.__setattr__(self, "tex_basis", readonly_copy(self.tex_basis, np.float32))
        object.__setattr__(self, "tex_std", readonly_copy(self.tex_std, np.float64))
        object.__setattr__(self, "F", readonly_copy(F, np.int64))
        if self.segments is not None:
            seg = np.asarray(self.segments)
            if seg.shape != (n,):
                raise DatasetError(name, f"segments must be ({n},), got {seg.shape}")
            object.__setattr__(self, "segments", readonly_copy(seg, np.int8))
        object.__setattr__(self, "segment_names", tuple(self.segment_names))
        if (self.exp_basis is None) != (self.exp_std is None):
            raise DatasetError(name, "exp_basis and exp_std must be given together")
        if self.exp_basis is not None:
            eb = np.asarray(self.exp_basis)
            if eb.ndim != 2 or eb.shape[0] != 3 * n or np.asarray(self.exp_std).shape != (eb.shape[1],):
                raise DatasetError(name, f"exp_basis must be (3n, L) with exp_std (L,), got {eb.shape}")
            object.__setattr__(self, "exp_basis", readonly_copy(eb, np.float32))
            object.__setattr__(self, "exp_std", readonly_copy(self.exp_std, np.float64))

    @property
    def n_vertices(self) -> int:
        return int(self.shape_mean.shape[0])

    @property
    def n_shape(self) -> int:
        return int(self.shape_basis.shape[1])

    @property
    def n_tex(self) -> int:
        return int(self.tex_basis.shape[1])

    def synthesize(self, shape_coeffs=None, tex_coeffs=None) -> tuple[np.ndarray, np.ndarray]:
        """A face from coefficients in units of standard deviations.

        Parameters
        ----------
        shape_coeffs : (k,) float, k <= K, optional
            Coefficients of the first ``k`` shape components (zeros: the mean).
        tex_coeffs : (k,) float, k <= M, optional

        Returns
        -------
        V : (n, 3) float64, mm
        albedo : (n, 3) float64, RGB clipped to [0, 1]
        """
        V = self.shape_mean.copy()
        alb = self.tex_mean.copy()
        for coeffs, basis, std, out, label in (
            (shape_coeffs, self.shape_basis, self.shape_std, V, "shape_coeffs"),
            (tex_coeffs, self.tex_basis, self.tex_std, alb, "tex_coeffs"),
        ):
            if coeffs is None:
                continue
            c = np.asarray(coeffs, dtype=np.float64).ravel()
            if len(c) > basis.shape[1]:
                raise ValueError(f"{label} has {len(c)} entries but the model has {basis.shape[1]} components")
            out += (basis[:, : len(c)].astype(np.float64) @ (c * std[: len(c)])).reshape(-1, 3)
        return V, np.clip(alb, 0.0, 1.0)


def segments_from_mask(mask: np.ndarray) -> tuple[np.ndarray, int]:
    """``(n, s)`` binary mask -> ``(n,) int8`` segment index (-1 for none), and the overlap count.

    A vertex in several segments gets the first; the number of such vertices is returned so
    the loader can record it.
    """
    mask = np.asarray(mask) > 0.5
    seg = np.where(mask.any(axis=1), mask.argmax(axis=1), -1).astype(np.int8)
    return seg, int((mask.sum(axis=1) > 1).sum())


def mask_from_segments(segments: np.ndarray, n_segments: int) -> np.ndarray:
    """Inverse of :func:`segments_from_mask`: ``(n, n_segments) float64`` one-hot (0/1)."""
    seg = np.asarray(segments)
    mask = np.zeros((len(seg), n_segments), dtype=np.float64)
    ok = seg >= 0
    mask[np.flatnonzero(ok), seg[ok]] = 1.0
    return mask


#: Donor file suffixes and the reader (module of femtools.datasets) of each.
DONOR_SUFFIXES = {".mat": "bfm2009", ".h5": "bfm2017", ".hdf5": "bfm2017"}


def order_segments(segments, names: tuple, order: tuple) -> tuple:
    """Relabel ``segments`` (indices into ``names``) as indices into ``order``, for a writer
    whose file stores the segments by position in ``order``.

    Returns ``(labels (n,) int8, order)``; raises ValueError when a name is not in ``order``.
    """
    missing = [nm for nm in names if nm not in order]
    if missing:
        raise ValueError(f"segment names {missing} are not among the file's columns {list(order)}")
    lut = np.array([order.index(nm) for nm in names] + [-1], dtype=np.int8)  # -1 maps to -1
    seg = np.asarray(segments, dtype=np.int64)
    return lut[np.where(seg >= 0, seg, len(names))], tuple(order)


def name_segments(n_columns: int, names: tuple | None, default: tuple, path) -> tuple:
    """The names of a file's segment columns: ``names`` (the user's, validated) or ``default``."""
    if names:
        names = tuple(str(x) for x in names)
        if len(names) != n_columns or len(set(names)) != len(names):
            raise DatasetError(path, f"{n_columns} segment columns but {len(names)} distinct names were given "
                                     f"({', '.join(names)})")
        return names
    return default[:n_columns] if n_columns <= len(default) else tuple(f"segment{i}" for i in range(n_columns))


def read_donor(path, *, segment_names: tuple | None = None) -> DonorModel:
    """Read an albedo donor by suffix: BFM 2009 ``.mat`` or BFM 2017 ``.h5`` / ``.hdf5``.

    ``segment_names`` names the file's segment columns in order when they differ from the
    documented order (the BFM 2009 ``segbin`` order cannot be checked without the real file).

    Raises
    ------
    DatasetError
        Naming the file: not found, an unknown suffix, or whatever its reader rejects.
    """
    from pathlib import Path

    path = Path(path)
    fmt = DONOR_SUFFIXES.get(path.suffix.lower())
    if fmt is None:
        raise DatasetError(path, f"unknown donor format {path.suffix!r}: expected a BFM 2009 .mat or a BFM 2017 .h5")
    if not path.is_file():
        raise DatasetError(path, "donor file not found")
    if fmt == "bfm2009":
        from .bfm2009 import read_bfm2009 as reader
    else:
        from .bfm2017 import read_bfm2017 as reader
    return reader(path, segment_names=segment_names)
