"""UV coordinates of the bilinear model through the registration correspondence (paper II-B).

Each model vertex lies on a donor triangle with barycentric weights (the
:class:`~femtools.transfer.correspondence.CorrespondenceMap`), so its UV is the same
combination of that triangle's corner UVs. The model's holes (eyes, mouth) need nothing
special: their rim vertices still land on the donor disc. With xatlas the donor may be cut
into charts; the corner UVs are then taken from the *split* face (so a vertex never mixes UVs
from two charts), and a model triangle whose vertices land in different charts straddles a
seam: such triangles are counted (they would need their own split vertices to texture cleanly).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arrays import readonly_copy
from ..errors import InputError
from .unwrap import UVResult, signed_uv_areas

__all__ = ["ModelUV", "model_uv", "DEGENERATE_UV_AREA"]

#: |signed UV area| below this (unit square = 1) counts as a collapsed triangle, not a flip.
DEGENERATE_UV_AREA = 1e-14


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
    """

    uv: np.ndarray
    chart: np.ndarray
    flipped: np.ndarray
    degenerate: np.ndarray
    seam: np.ndarray

    def __post_init__(self):
        for name, dt in (("uv", np.float64), ("chart", np.int64), ("flipped", np.int64), ("degenerate", np.int64),
                         ("seam", np.int64)):
            object.__setattr__(self, name, readonly_copy(getattr(self, name), dt))

    @property
    def n_flipped(self) -> int:
        return int(len(self.flipped))

    @property
    def n_seam_faces(self) -> int:
        return int(len(self.seam))

    def summary(self, n_faces: int) -> dict:
        """JSON-ready counts for ``uv.json``."""
        return {"n_vertices": len(self.uv), "n_faces": int(n_faces), "n_flipped": self.n_flipped,
                "flipped_fraction": self.n_flipped / max(int(n_faces), 1),
                "n_degenerate": int(len(self.degenerate)), "n_seam_faces": self.n_seam_faces,
                "n_charts_used": int(len(np.unique(self.chart)))}


def model_uv(cmap, donor_uv: UVResult, model_F) -> ModelUV:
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
    return ModelUV(uv=uv, chart=chart, flipped=flipped, degenerate=degenerate, seam=seam)
