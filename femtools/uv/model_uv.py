"""UV coordinates of the bilinear model through the registration correspondence (paper II-B).

Each model vertex lies on a donor triangle with barycentric weights (the
:class:`~femtools.transfer.correspondence.CorrespondenceMap`), so its UV is the same
combination of that triangle's corner UVs. The model's holes (eyes, mouth) need nothing
special: their rim vertices still land on the donor disc. With xatlas the donor may be cut
into charts; the corner UVs are then taken from the *split* face (so a vertex never mixes UVs
from two charts), and a model triangle whose vertices land in different charts straddles a
seam: such triangles are counted (they would need their own split vertices to texture cleanly).

Donor holes (open eyes or mouth where the model has closed lids or lips): a model vertex over a
hole has its closest donor point on the hole's rim, so its UV is that rim point's UV. This is
deliberate: the transfer reads the vertex's albedo at the same rim point, so the texture
sampled at the model's UVs equals the transferred albedo there too (the dilation margin repeats
the rim's texels into the hole). The alternative, UVs inside the hole's virtual fill, would
sample the empty hole (background beyond the margin) and disagree with the transferred albedo.
The price: the model's triangles over the hole collapse onto the rim in UV (counted as
collapsed or flipped). :func:`model_uv` counts the vertices on each hole's rim
(``n_on_hole_rim``) and those farther than ``hole_tolerance_mm`` from it (``n_over_hole``:
the surface the donor does not have). The reverse case, a model hole where the donor is
closed, is a gap in the model's UVs and needs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..arrays import readonly_copy
from ..errors import InputError
from .quality import signed_uv_areas
from .unwrap import UVResult

__all__ = ["ModelUV", "model_uv", "hole_rim_of", "DEGENERATE_UV_AREA", "HOLE_POLICY"]

#: |signed UV area| below this (unit square = 1) counts as a collapsed triangle, not a flip.
DEGENERATE_UV_AREA = 1e-14
#: A barycentric weight at most this counts as 0 (the closest point on an edge or a vertex); the
#: stored maps carry float32 round-off (3.7e-9 seen on a rim point).
_BARY_EPS = 1e-6
#: What a model vertex over a donor hole gets (recorded in ``uv.json``).
HOLE_POLICY = "UV of the closest donor point on the hole's rim (where the transfer reads its albedo)"


@dataclass(frozen=True, eq=False)
class ModelUV:
    """The model's UVs and their quality (arrays read-only).

    Attributes
    ----------
    uv : (n, 2) float64, in [0, 1]^2
        One UV per model vertex (model vertex order kept).
    chart : (n,) int64
        Donor chart each model vertex lands in (all 0 for LSCM).
    flipped : (f,) int64
        Model faces whose UV orientation is reversed (signed area < 0).
    degenerate : (g,) int64
        Model faces collapsed in UV (|area| <= :data:`DEGENERATE_UV_AREA`).
    seam : (s,) int64
        Model faces whose vertices land in different donor charts.
    hole : (n,) int64
        Donor hole (index into :attr:`UVResult.holes`) on whose rim each vertex's closest donor
        point lies; -1 elsewhere.
    over_hole : (n,) bool
        On a hole's rim and farther than the tolerance from it: over the donor's hole.
    hole_tolerance_mm : float
    faces_over_hole : (h,) int64
        Model faces with a vertex over a donor hole (they collapse onto the rim in UV).
    """

    uv: np.ndarray
    chart: np.ndarray
    flipped: np.ndarray
    degenerate: np.ndarray
    seam: np.ndarray
    hole: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    over_hole: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    hole_tolerance_mm: float = 1.0
    faces_over_hole: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self):
        n = len(np.asarray(self.uv))
        if not len(self.hole):
            object.__setattr__(self, "hole", np.full(n, -1, dtype=np.int64))
        if not len(self.over_hole):
            object.__setattr__(self, "over_hole", np.zeros(n, dtype=bool))
        for name, dt in (("uv", np.float64), ("chart", np.int64), ("flipped", np.int64), ("degenerate", np.int64),
                         ("seam", np.int64), ("hole", np.int64), ("over_hole", bool), ("faces_over_hole", np.int64)):
            object.__setattr__(self, name, readonly_copy(getattr(self, name), dt))

    @property
    def n_flipped(self) -> int:
        return int(len(self.flipped))

    @property
    def n_seam_faces(self) -> int:
        return int(len(self.seam))

    @property
    def n_over_hole(self) -> int:
        return int(self.over_hole.sum())

    def hole_counts(self, n_holes: int) -> list[dict]:
        """Per donor hole: model vertices on its rim and over it."""
        return [{"hole": k, "n_on_rim": int((self.hole == k).sum()),
                 "n_over_hole": int(((self.hole == k) & self.over_hole).sum())} for k in range(n_holes)]

    def summary(self, n_faces: int) -> dict:
        """JSON-ready counts for ``uv.json`` (scalars only, so the QA table shows them as they are)."""
        flipped_over = np.intersect1d(self.flipped, self.faces_over_hole)
        collapsed_over = np.intersect1d(self.degenerate, self.faces_over_hole)
        return {"n_vertices": len(self.uv), "n_faces": int(n_faces), "n_flipped": self.n_flipped,
                "flipped_fraction": self.n_flipped / max(int(n_faces), 1),
                "n_degenerate": int(len(self.degenerate)), "n_seam_faces": self.n_seam_faces,
                "n_charts_used": int(len(np.unique(self.chart))),
                "n_on_hole_rim": int((self.hole >= 0).sum()), "n_over_hole": self.n_over_hole,
                "n_faces_over_hole": int(len(self.faces_over_hole)), "n_flipped_over_hole": int(len(flipped_over)),
                "n_degenerate_over_hole": int(len(collapsed_over)), "hole_tolerance_mm": float(self.hole_tolerance_mm)}


def hole_rim_of(cmap, holes) -> np.ndarray:
    """``(n,) int64``: the hole whose rim each model vertex's closest donor point lies on (-1: none).

    A point is on a rim when its nonzero barycentric weights sit on one rim vertex or on two
    rim vertices joined by a rim edge (a chord across a triangle with three rim corners is not
    the rim).
    """
    bary = np.asarray(cmap.bary, dtype=np.float64)
    corners = np.asarray(cmap.corners, dtype=np.int64)
    out = np.full(len(bary), -1, dtype=np.int64)
    if not holes:
        return out
    n_donor = int(cmap.n_donor)
    which = np.full(n_donor, -1, dtype=np.int64)
    edge_codes = []
    for k, rim in enumerate(holes):
        rim = np.asarray(rim, dtype=np.int64)
        which[rim] = k
        a, b = rim, np.roll(rim, -1)
        edge_codes.append(np.minimum(a, b) * n_donor + np.maximum(a, b))
    codes = np.sort(np.concatenate(edge_codes))
    live = bary > _BARY_EPS
    n_live = live.sum(1)
    # the live corners (1 or 2) and their holes
    first = np.argmax(live, axis=1)
    last = 2 - np.argmax(live[:, ::-1], axis=1)
    va = corners[np.arange(len(bary)), first]
    vb = corners[np.arange(len(bary)), last]
    ha, hb = which[va], which[vb]
    one = (n_live == 1) & (ha >= 0)
    q = np.minimum(va, vb) * n_donor + np.maximum(va, vb)
    on_edge = codes[np.minimum(np.searchsorted(codes, q), len(codes) - 1)] == q
    two = (n_live == 2) & (ha >= 0) & (ha == hb) & on_edge
    out[one | two] = ha[one | two]
    return out


def model_uv(cmap, donor_uv: UVResult, model_F, *, hole_tolerance_mm: float = 1.0) -> ModelUV:
    """UVs for the model's vertices: ``uv_model = sum_j bary_j * uv_donor[corner_j]``.

    Parameters
    ----------
    cmap : CorrespondenceMap
        Model -> donor map (``face``, ``corners`` = donor ``F[face]``, ``bary``). Its
        barycentric weights are used whatever its ``mode``.
    donor_uv : UVResult
        The donor's layout (:func:`~femtools.uv.unwrap.unwrap_disc`).
    model_F : (m, 3) int64
        The model's faces (for flip and seam counts).
    hole_tolerance_mm : float
        A vertex on a donor hole's rim farther than this from it counts as over the hole.

    Returns
    -------
    ModelUV

    Raises
    ------
    InputError
        The map refers to triangles or vertices the layout does not have (made against a
        different donor).
    """
    face = np.asarray(cmap.face, dtype=np.int64)
    F_uv = donor_uv.faces
    n_donor = int(donor_uv.vertex_map.max()) + 1 if donor_uv.vertex_map.size else 0
    if cmap.n_donor != n_donor or (face.size and (face.min() < 0 or face.max() >= len(F_uv))):
        raise InputError("correspondence", f"map refers to {cmap.n_donor} donor vertices / face ids up to "
                         f"{int(face.max()) if face.size else -1}, the UV layout has {n_donor} vertices and "
                         f"{len(F_uv)} faces: made against a different donor?")
    split = F_uv[face]
    if not (donor_uv.vertex_map[split] == np.asarray(cmap.corners)).all():
        raise InputError("correspondence", "map corners do not match the donor faces of the UV layout: made "
                         "against a different donor?")
    uv = np.einsum("nj,njk->nk", np.asarray(cmap.bary, dtype=np.float64), donor_uv.uv[split])
    chart = donor_uv.chart[face]
    F = np.asarray(model_F, dtype=np.int64)
    if F.ndim != 2 or F.shape[1] != 3 or (F.size and (F.min() < 0 or F.max() >= len(uv))):
        raise InputError("model faces", f"expected (m, 3) faces indexing {len(uv)} model vertices, got {F.shape}")
    area = signed_uv_areas(uv, F)
    degenerate = np.flatnonzero(np.abs(area) <= DEGENERATE_UV_AREA)
    flipped = np.flatnonzero(area < -DEGENERATE_UV_AREA)
    c = chart[F]
    seam = np.flatnonzero((c[:, 0] != c[:, 1]) | (c[:, 0] != c[:, 2]))
    hole = hole_rim_of(cmap, donor_uv.holes)
    over = (hole >= 0) & (np.asarray(cmap.surface_distance, dtype=np.float64) > hole_tolerance_mm)
    faces_over = np.flatnonzero(over[F].any(1)) if F.size else np.zeros(0, dtype=np.int64)
    return ModelUV(uv=uv, chart=chart, flipped=flipped, degenerate=degenerate, seam=seam, hole=hole, over_hole=over,
                   hole_tolerance_mm=float(hole_tolerance_mm), faces_over_hole=faces_over)
