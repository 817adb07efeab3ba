"""Correspondence error against a known truth: the registration's measured quality (known-truth testing only).

The distance to the donor surface says whether the registered mesh lies *on* the donor; it is
blind to the mesh sliding *along* it, which is what the albedo and segment transfer read at.
Where the true position of every model vertex is known -- a test case built so that it is (a
donor remeshed from a person's own mesh, ``tests/registration_cases.py``) -- the error
``|registered - true|`` measures the correspondence itself. femtools cannot know the truth on
real data; these figures exist only for such cases.

The error is split into its component along the true surface normal (``normal``: off the
surface) and across it (``tangential``: sliding), and summarised by region:

* ``all``: every vertex with a true counterpart,
* ``near_boundary``: within ``boundary_mm`` (5 mm) of the boundary of the region with a
  counterpart (the model's rim and its eye and mouth holes; for a donor covering less than the
  model, the crop line as well), measured on the true surface,
* ``interior``: the others,
* ``landmarks``: the landmark vertices.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..errors import InputError
from ..geometry.stats import distance_stats

__all__ = ["CorrespondenceQuality", "correspondence_quality", "check_truth", "step_qualities", "REGIONS"]

#: Region names in report order.
REGIONS = ("all", "interior", "near_boundary", "landmarks")


@dataclass(frozen=True, eq=False)
class CorrespondenceQuality:
    """Per-vertex correspondence error against the truth and its summary.

    Attributes
    ----------
    error : (n,) float64, mm
        ``|V_i - truth_i|``; NaN where the vertex has no true counterpart.
    tangential : (n,) float64, mm
        Length of the error's component in the true tangent plane (sliding).
    normal : (n,) float64, mm
        Length of its component along the true surface normal.
    regions : dict of name -> (n,) bool
        :data:`REGIONS` masks (all only cover vertices with a counterpart).
    boundary_mm : float
        The ``near_boundary`` distance.
    """

    error: np.ndarray
    tangential: np.ndarray
    normal: np.ndarray
    regions: dict
    boundary_mm: float

    def region_stats(self, name: str) -> dict:
        """:func:`distance_stats` of the error in one region plus ``tangential_mean``, ``normal_mean`` (mm)."""
        m = self.regions[name]
        out = distance_stats(self.error[m])
        for part in ("tangential", "normal"):
            v = getattr(self, part)[m]
            out[f"{part}_mean"] = float(v.mean()) if v.size else float("nan")
        return out

    def summary(self) -> dict:
        """JSON-ready: one :meth:`region_stats` per region, the boundary distance, the definition."""
        return {"regions": {name: self.region_stats(name) for name in REGIONS},
                "near_boundary_mm": float(self.boundary_mm),
                "definition": "|registered - true| per model vertex, mm (known-truth testing only)"}


def check_truth(truth, n_vertices: int, *, name: str = "truth_vertices") -> np.ndarray:
    """Validate true positions: ``(n, 3)`` float, NaN rows allowed (no counterpart), at least one finite.

    Raises
    ------
    InputError
        Naming ``name``: wrong shape, infinite values, rows mixing NaN and numbers, or no finite row.
    """
    T = np.asarray(truth, dtype=np.float64)
    if T.shape != (n_vertices, 3):
        raise InputError(name, f"expected ({n_vertices}, 3) true positions (one per model vertex), got {T.shape}")
    nan = np.isnan(T)
    if np.isinf(T).any() or (nan.any(axis=1) & ~nan.all(axis=1)).any():
        raise InputError(name, "rows must be finite or all NaN (no counterpart)")
    if nan.all():
        raise InputError(name, "no model vertex has a true counterpart (all rows NaN)")
    return T


def _boundary_distance(T: np.ndarray, F: np.ndarray, has: np.ndarray) -> np.ndarray:
    """Euclidean distance of each vertex's true point to the boundary of the counterpart region, mm."""
    import igl
    from scipy.spatial import cKDTree

    Fh = F[has[F].all(axis=1)]
    d = np.full(len(T), np.inf)
    if not len(Fh):
        return d
    E = igl.boundary_facets(np.ascontiguousarray(Fh, dtype=np.int64))
    E = np.asarray(E[0] if isinstance(E, tuple) else E, dtype=np.int64)
    if not E.size:
        return d
    # The rim as a polyline densely sampled (edges are several mm long on coarse meshes), so
    # the distance does not depend on where its vertices happen to sit.
    a, b = T[E[:, 0]], T[E[:, 1]]
    k = np.linspace(0.0, 1.0, 9)[:, None, None]
    samples = (a[None] * (1 - k) + b[None] * k).reshape(-1, 3)
    d[has] = cKDTree(samples).query(T[has])[0]
    return d


def correspondence_quality(V: np.ndarray, truth: np.ndarray, F: np.ndarray, *, landmarks=None,
                           boundary_mm: float = 5.0) -> CorrespondenceQuality:
    """Correspondence error of registered vertices against their true positions.

    Parameters
    ----------
    V : (n, 3) float64, mm
        Registered model vertices.
    truth : (n, 3) float64, mm
        True position of each vertex, same frame; NaN rows: no counterpart (excluded).
    F : (m, 3) int64
        Model triangles (true normals and the boundary of the counterpart region).
    landmarks : (k,) int or None
        Landmark vertices (the ``landmarks`` region; empty when None).
    boundary_mm : float
        Width of the ``near_boundary`` band, mm.

    Returns
    -------
    CorrespondenceQuality
    """
    from ..geometry.surface import vertex_normals

    V = np.asarray(V, dtype=np.float64)
    T = check_truth(truth, len(V))
    F = np.asarray(F, dtype=np.int64)
    has = np.isfinite(T[:, 0])
    # Normals of the true surface; vertices without truth take the registered position so the
    # faces that touch them stay finite (their normals are not used).
    N = vertex_normals(np.where(has[:, None], T, V), F)
    e = V - T
    err = np.linalg.norm(e, axis=1)
    nrm = np.abs(np.einsum("ij,ij->i", e, N))
    tan = np.sqrt(np.maximum(err * err - nrm * nrm, 0.0))
    dist = _boundary_distance(T, F, has)
    lm = np.zeros(len(V), dtype=bool)
    if landmarks is not None:
        lm[np.asarray(landmarks, dtype=np.int64)] = True
    regions = {"all": has, "interior": has & (dist > boundary_mm), "near_boundary": has & (dist <= boundary_mm),
               "landmarks": has & lm}
    for a in (err, tan, nrm):
        a[~has] = np.nan
    return CorrespondenceQuality(error=err, tangential=tan, normal=nrm, regions=regions, boundary_mm=float(boundary_mm))


def step_qualities(steps: Mapping, truth, F, *, landmarks=None, unit: float = 1.0) -> dict:
    """:func:`correspondence_quality` of every step's vertices; ``truth`` in donor units (``unit`` per mm)."""
    T = check_truth(truth, len(next(iter(steps.values())).V)) / unit
    return {name: correspondence_quality(r.V, T, F, landmarks=landmarks) for name, r in steps.items()}
