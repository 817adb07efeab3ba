"""Model-to-donor correspondence after registration (paper II-B): the map per-vertex data moves by.

Each vertex of the registered model mesh is matched to the donor surface in two ways, both
kept in one :class:`CorrespondenceMap`:

* ``nearest``: the nearest donor *vertex* (the paper's "nearest neighbour method"); data is
  copied from that vertex. Error ~ ``|grad f| * h`` for a donor edge length ``h``.
* ``barycentric`` (default): the closest *point* on the donor surface, expressed as a donor
  triangle and barycentric weights; data is interpolated linearly inside that triangle. Error
  ~ ``|f''| * h^2 / 8`` plus the (small) registration residual, so it is the better choice.

The map is saved as a plain ``.npz`` (no pickles) by :func:`save_map` and validated on
:func:`load_map`.
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from ..arrays import readonly_copy
from ..atomic import atomic_path
from ..errors import InputError

__all__ = ["CorrespondenceMap", "correspondence_map", "save_map", "load_map", "MAP_FORMAT", "MAP_FORMAT_VERSION",
           "MODES"]

MAP_FORMAT = "femtools-correspondence"
MAP_FORMAT_VERSION = 1
MODES = ("barycentric", "nearest")
#: Relative tolerance on barycentric weights summing to one, checked on load.
_BARY_TOL = 1e-6




@dataclass(frozen=True, eq=False)
class CorrespondenceMap:
    """Where each model vertex lands on the donor (arrays read-only).

    Attributes
    ----------
    face : (n,) int64
        Donor triangle holding the closest surface point of each model vertex.
    corners : (n, 3) int64
        That triangle's donor vertex indices (``donor_F[face]``), so the map applies without
        the donor faces.
    bary : (n, 3) float64
        Barycentric weights of the closest point w.r.t. ``corners`` (rows sum to 1, >= 0).
    vertex : (n,) int64
        Nearest donor vertex.
    surface_distance : (n,) float64, mm
        Distance to the closest donor surface point: the registration residual.
    vertex_distance : (n,) float64, mm
        Distance to the nearest donor vertex (>= ``surface_distance``).
    n_donor : int
        Number of donor vertices the indices refer to.
    mode : {"barycentric", "nearest"}
        How :meth:`apply` transfers data.
    """

    face: np.ndarray
    corners: np.ndarray
    bary: np.ndarray
    vertex: np.ndarray
    surface_distance: np.ndarray
    vertex_distance: np.ndarray
    n_donor: int
    mode: str = "barycentric"

    def __post_init__(self):
        _check_fields(self.face, self.corners, self.bary, self.vertex, self.surface_distance,
                      self.vertex_distance, int(self.n_donor), str(self.mode), "correspondence map")
        for name, dt in (("face", np.int64), ("corners", np.int64), ("bary", np.float64), ("vertex", np.int64),
                         ("surface_distance", np.float64), ("vertex_distance", np.float64)):
            object.__setattr__(self, name, readonly_copy(getattr(self, name), dt))
        object.__setattr__(self, "n_donor", int(self.n_donor))
        object.__setattr__(self, "mode", str(self.mode))

    @property
    def n_vertices(self) -> int:
        """Number of model vertices."""
        return int(len(self.vertex))

    @property
    def distance(self) -> np.ndarray:
        """``(n,) float64, mm``: distance to the correspondent under ``mode`` (surface point or vertex)."""
        return self.surface_distance if self.mode == "barycentric" else self.vertex_distance

    def with_mode(self, mode: str) -> "CorrespondenceMap":
        """The same correspondences, applied the other way."""
        if mode not in MODES:
            raise InputError("mode", f"expected one of {MODES}, got {mode!r}")
        return CorrespondenceMap(self.face, self.corners, self.bary, self.vertex, self.surface_distance,
                                 self.vertex_distance, self.n_donor, mode)

    def matrix(self):
        """The map as a sparse ``(n, n_donor)`` CSR matrix ``W`` with ``apply(x) = W @ x``.

        Rows have 3 weights (``barycentric``) or a single 1 (``nearest``).
        """
        import scipy.sparse as sp

        n = self.n_vertices
        if self.mode == "nearest":
            return sp.csr_matrix((np.ones(n), (np.arange(n), self.vertex)), shape=(n, self.n_donor))
        rows = np.repeat(np.arange(n), 3)
        # duplicate (row, col) pairs cannot occur for valid triangles, and csr sums them anyway
        return sp.csr_matrix((self.bary.ravel(), (rows, self.corners.ravel())), shape=(n, self.n_donor))

    def apply(self, values) -> np.ndarray:
        """Per-donor-vertex data moved to the model's vertices.

        Parameters
        ----------
        values : (n_donor, ...) array
            Anything per donor vertex: RGB ``(n_donor, 3)``, a basis reshaped ``(n_donor, 3, M)``,
            one-hot labels ``(n_donor, S)``.

        Returns
        -------
        (n, ...) float64 (``nearest`` keeps the input dtype)
        """
        x = np.asarray(values)
        if x.ndim < 1 or x.shape[0] != self.n_donor:
            raise InputError("values", f"expected {self.n_donor} rows (one per donor vertex), got shape {x.shape}")
        if self.mode == "nearest":
            return x[self.vertex]
        flat = x.reshape(self.n_donor, -1)
        if not np.issubdtype(flat.dtype, np.floating):
            flat = flat.astype(np.float64)
        # The sparse product never materialises the (n, 3, ...) gather: a BFM texture basis
        # (53K x 3 x 199) would otherwise need a copy three times the model's size.
        out = np.asarray(self.matrix() @ flat, dtype=np.float64)
        return out.reshape((self.n_vertices,) + x.shape[1:])


def _check_fields(face, corners, bary, vertex, surface_distance, vertex_distance, n_donor, mode, name) -> None:
    """Validate map arrays (shapes, dtypes, index range, weights); raise InputError naming ``name``."""
    if mode not in MODES:
        raise InputError(name, f"mode is {mode!r}, expected one of {MODES}")
    if n_donor < 3:
        raise InputError(name, f"n_donor is {n_donor}, a donor mesh needs at least 3 vertices")
    vertex = np.asarray(vertex)
    if vertex.ndim != 1:
        raise InputError(name, f"vertex must be (n,), got shape {vertex.shape}")
    n = len(vertex)
    shapes = {"face": (n,), "corners": (n, 3), "bary": (n, 3), "surface_distance": (n,), "vertex_distance": (n,)}
    arrays = {"face": face, "corners": corners, "bary": bary, "surface_distance": surface_distance,
              "vertex_distance": vertex_distance}
    for key, shape in shapes.items():
        a = np.asarray(arrays[key])
        if a.shape != shape:
            raise InputError(name, f"{key} has shape {a.shape}, expected {shape} for {n} model vertices")
    for key, a in (("face", face), ("corners", corners), ("vertex", vertex)):
        a = np.asarray(a)
        if not np.issubdtype(a.dtype, np.integer):
            raise InputError(name, f"{key} must be integer indices, got dtype {a.dtype}")
    for key, a in (("corners", np.asarray(corners)), ("vertex", vertex)):
        if a.size and (a.min() < 0 or a.max() >= n_donor):
            raise InputError(name, f"{key} has indices outside 0..{n_donor - 1} (min {a.min()}, max {a.max()})")
    if np.asarray(face).size and np.asarray(face).min() < 0:
        raise InputError(name, "face has negative indices")
    for key in ("bary", "surface_distance", "vertex_distance"):
        a = np.asarray(arrays[key], dtype=np.float64)
        if not np.isfinite(a).all():
            raise InputError(name, f"{key} has {int((~np.isfinite(a)).sum())} non-finite values")
    b = np.asarray(bary, dtype=np.float64)
    if b.size and (b.min() < -_BARY_TOL or np.abs(b.sum(axis=1) - 1.0).max() > _BARY_TOL * 10):
        raise InputError(name, "barycentric weights must be >= 0 and sum to 1 per row")
    if (np.asarray(surface_distance, dtype=np.float64) < 0).any() or (np.asarray(vertex_distance) < 0).any():
        raise InputError(name, "distances must be >= 0 mm")


def correspondence_map(V_registered, donor_V, donor_F, *, mode: Literal["barycentric", "nearest"] = "barycentric",
                       query=None, name: str = "donor") -> CorrespondenceMap:
    """Match every registered model vertex to the donor surface (paper II-B, after step 3).

    Parameters
    ----------
    V_registered : (n, 3) float64, mm
        The model mesh deformed onto the donor (registration step 3).
    donor_V : (n_donor, 3) float64, mm
        Donor mesh vertices (e.g. ``DonorModel.shape_mean``), in the same frame.
    donor_F : (m_donor, 3) int64
        Donor triangles.
    mode : {"barycentric", "nearest"}
        How the map's :meth:`~CorrespondenceMap.apply` moves data: interpolate inside the
        closest donor triangle (default) or copy the nearest donor vertex (the paper's way).
        Both correspondences are computed and stored either way.
    query : femtools.geometry.surface.SurfaceQuery, optional
        A query structure already built on ``(donor_V, donor_F)`` (building it is the costly
        part; pass it to make several maps).
    name : str
        Donor name (file) used in error messages.

    Returns
    -------
    CorrespondenceMap
    """
    from ..mesh.validate import validate_vertices

    if mode not in MODES:
        raise InputError("mode", f"expected one of {MODES}, got {mode!r}")
    P = validate_vertices(V_registered, name="V_registered")
    if query is None:
        from ..geometry.surface import SurfaceQuery

        query = SurfaceQuery(donor_V, donor_F, name=name)  # validates the donor mesh
    DF = query.F
    DV = query.V
    cp = query.closest_points(P)
    vertex, vdist = query.nearest_vertices(P)
    face = np.asarray(cp.face, dtype=np.int64)
    if face.size and (face.min() < 0 or face.max() >= len(DF)):
        raise InputError(name, "closest-point query returned no triangle for some vertices (empty mesh?)")
    # Clamp rounding noise (weights like -1e-12) so the stored map passes its own validation.
    bary = np.clip(np.asarray(cp.bary, dtype=np.float64), 0.0, None)
    bary /= bary.sum(axis=1, keepdims=True)
    sdist = np.asarray(cp.distance, dtype=np.float64)
    vdist = np.asarray(vdist, dtype=np.float64)
    return CorrespondenceMap(face=face, corners=DF[face], bary=bary, vertex=np.asarray(vertex, dtype=np.int64),
                             surface_distance=sdist, vertex_distance=vdist, n_donor=len(DV), mode=mode)


def save_map(path: str | os.PathLike, cmap: CorrespondenceMap) -> Path:
    """Write ``cmap`` to ``path`` (``.npz``, uncompressed, no pickles) atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, format=np.array(MAP_FORMAT), format_version=np.array(MAP_FORMAT_VERSION),
                     mode=np.array(cmap.mode), n_donor=np.array(cmap.n_donor, dtype=np.int64),
                     face=cmap.face, corners=cmap.corners, bary=cmap.bary, vertex=cmap.vertex,
                     surface_distance=cmap.surface_distance, vertex_distance=cmap.vertex_distance)
    return path


_KEYS = ("format", "format_version", "mode", "n_donor", "face", "corners", "bary", "vertex", "surface_distance",
         "vertex_distance")


def load_map(path: str | os.PathLike) -> CorrespondenceMap:
    """Read a map written by :func:`save_map`.

    Raises
    ------
    InputError
        Naming ``path``: missing, not an npz, another format or version, a missing array,
        wrong shapes or dtypes, indices out of range, invalid weights or distances.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "correspondence map file does not exist")
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise InputError(path, "not an .npz archive (a single .npy array?)")
        with z:
            missing = [k for k in _KEYS if k not in z.files]
            if missing:
                raise InputError(path, f"not a femtools correspondence map: missing {', '.join(missing)}")
            d = {k: z[k] for k in _KEYS}
    except InputError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"cannot be read as a correspondence map .npz ({exc})") from None
    if str(d["format"]) != MAP_FORMAT:
        raise InputError(path, f"format is {str(d['format'])!r}, expected {MAP_FORMAT!r}")
    if int(d["format_version"]) != MAP_FORMAT_VERSION:
        raise InputError(path, f"format version {int(d['format_version'])} is not supported "
                         f"(this femtools reads version {MAP_FORMAT_VERSION})")
    _check_fields(d["face"], d["corners"], d["bary"], d["vertex"], d["surface_distance"], d["vertex_distance"],
                  int(d["n_donor"]), str(d["mode"]), str(path))
    return CorrespondenceMap(face=d["face"], corners=d["corners"], bary=d["bary"], vertex=d["vertex"],
                             surface_distance=d["surface_distance"], vertex_distance=d["vertex_distance"],
                             n_donor=int(d["n_donor"]), mode=str(d["mode"]))
