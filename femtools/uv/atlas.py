"""The model's own atlas (issue 21): the donor-mapped layout where the donor covers the model, the rest as
charts of their own, packed beside it (its pyramid levels: :mod:`femtools.uv.level_uv`).

The model's UVs through the correspondence (:func:`~femtools.uv.model_uv.model_uv`) are only as good
as the donor's cover: where the model reaches beyond the donor (a FaceWarehouse or ICT head's scalp,
ears and neck onto a BFM face) its vertices land on the donor's rim and their triangles collapse or
fold in UV. :func:`build_atlas` keeps the donor chart and re-lays the rest:

1. **Donor chart**: the model faces whose three vertices lie on the donor surface (closest-point
   distance at most ``beyond_mm``) and whose donor-mapped UV triangle is positive and not squashed
   (area at least ``MIN_AREA_RATIO`` of the chart's density, conformal ratio at most
   ``MAX_CONFORMAL``). Faces at crossing chart boundaries (overlaps) are dropped with their
   neighbours until the chart certifies one-to-one; islands of fewer than ``min_chart_faces`` faces
   are dropped too (they would only add seams).
2. **Own charts**: the other faces, laid out by xatlas (``xatlas_charts``) on the model's mean shape.
3. **Packing**: the donor layout's box (the whole donor, which the texture maps are baked from) and
   the own charts' box, the latter at ``density`` times the donor chart's texels per mm, side by side
   or stacked (the squarer), with a gap of ``gap_px`` texels, scaled into ``[UV_PAD, 1 - UV_PAD]^2``.
   The donor chart moves by one similarity (``uv = donor_scale * uv_donor + donor_offset``), so its
   albedo maps are the donor layout's up to that scale; when every face is on the donor chart the
   atlas is the donor-mapped layout itself (scale 1, offset 0).

Layout of the arrays (simple to sample): ``uv`` has one row per model vertex first (its UV on the
donor chart when it is on it, else in its first own chart), then one row per extra copy of a vertex
split by a seam; ``faces_uv`` indexes ``uv`` per face corner; ``vertex_map`` names each row's model
vertex. A seam is a model edge whose two faces give it different UV rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..arrays import readonly_copy
from ..errors import InputError
from .quality import (
    boundary_half_edges,
    crossing_counts,
    jacobian_singular_values,
    max_covering,
    signed_uv_areas,
)
from .solvers import UV_PAD

__all__ = ["ModelAtlas", "build_atlas", "donor_chart_faces", "overlap_faces", "atlas_quality", "seam_edges",
           "MIN_AREA_RATIO", "MAX_CONFORMAL"]

#: A donor-mapped face whose UV area is below this share of its 3D area at the chart's density is squashed.
MIN_AREA_RATIO = 0.02
#: A donor-mapped face more anisotropic than this (singular value ratio) is squashed (onto the donor's rim).
MAX_CONFORMAL = 10.0
#: |signed UV area| at or below this counts as degenerate in the atlas (the unit square has area 1).
MIN_ATLAS_AREA = 1e-14


@dataclass(frozen=True, eq=False)
class ModelAtlas:
    """A UV atlas of the model's faces (arrays read-only; see the module docstring).

    Attributes
    ----------
    uv : (k, 2) float64, in [0, 1]^2
        Rows ``0..n-1``: one per model vertex; rows ``n..k-1``: copies of vertices split by seams.
    faces_uv : (m, 3) int64
        Rows of ``uv`` of each model face's corners (model face order).
    vertex_map : (k,) int64
        Model vertex of each row (``vertex_map[:n] == arange(n)``).
    chart : (m,) int64
        Chart of each face: 0 the donor chart, 1.. the own charts.
    donor_scale : float
    donor_offset : (2,) float64
        The donor chart's placement: ``uv = donor_scale * uv_donor + donor_offset``.
    seams : (s, 2) int64
        Model edges (vertex pairs, ascending) whose two faces give them different UV rows.
    """

    uv: np.ndarray
    faces_uv: np.ndarray
    vertex_map: np.ndarray
    chart: np.ndarray
    donor_scale: float = 1.0
    donor_offset: np.ndarray = field(default_factory=lambda: np.zeros(2))
    seams: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))

    def __post_init__(self):
        for name, dt in (("uv", np.float64), ("faces_uv", np.int64), ("vertex_map", np.int64), ("chart", np.int64),
                         ("donor_offset", np.float64), ("seams", np.int64)):
            object.__setattr__(self, name, readonly_copy(getattr(self, name), dt))
        object.__setattr__(self, "donor_scale", float(self.donor_scale))

    @property
    def n_vertices(self) -> int:
        """Model vertices (the first rows of :attr:`uv`)."""
        return int(self.vertex_map.max()) + 1 if self.vertex_map.size else 0

    @property
    def n_charts(self) -> int:
        return int(len(np.unique(self.chart)))

    @property
    def donor_faces(self) -> np.ndarray:
        """``(m,) bool``: faces on the donor chart."""
        return self.chart == 0

    @property
    def split_vertices(self) -> np.ndarray:
        """Model vertices with more than one UV row (on a seam), ascending."""
        return np.unique(self.vertex_map[self.n_vertices:])

    def place(self, donor_uv) -> np.ndarray:
        """UVs of the donor layout (``(j, 2)``) where the atlas puts them."""
        return self.donor_scale * np.asarray(donor_uv, dtype=np.float64) + self.donor_offset


def _area3(V, F) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)


def overlap_faces(uv, F, size: int = 2048) -> tuple[np.ndarray, int]:
    """Faces sharing a sample point with another face: a rasterisation test of overlap.

    Every pixel centre of a ``size`` x ``size`` grid strictly inside a triangle (barycentric
    weights all above 1e-9, so shared edges and corners do not count) is a sample; a sample inside two
    triangles is an overlap.

    Returns
    -------
    faces : (g,) int64
        Faces holding an overlapping sample.
    n_pixels : int
        Samples covered more than once.
    """
    from .bake import _CHUNK

    uv = np.asarray(uv, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    P = uv * size - 0.5
    A, B, C = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    d = (B[:, 0] - A[:, 0]) * (C[:, 1] - A[:, 1]) - (B[:, 1] - A[:, 1]) * (C[:, 0] - A[:, 0])
    lo = np.clip(np.ceil(np.minimum(np.minimum(A, B), C)), 0, size - 1).astype(np.int64)
    hi = np.clip(np.floor(np.maximum(np.maximum(A, B), C)), -1, size - 1).astype(np.int64)
    bw, bh = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0), np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    counts = np.where(np.abs(d) > 1e-18, bw * bh, 0)
    pix, tri_all = [], []
    step = max(1, int(_CHUNK // max(1, counts.mean() if len(counts) else 1)))
    for s0 in range(0, len(F), step):
        cnt = counts[s0:s0 + step]
        tri = np.repeat(np.arange(s0, s0 + len(cnt)), cnt)
        if not tri.size:
            continue
        local = np.arange(tri.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        px, py = lo[tri, 0] + local % bw[tri], lo[tri, 1] + local // bw[tri]
        qx, qy = px - A[tri, 0], py - A[tri, 1]
        lb = (qx * (C[tri, 1] - A[tri, 1]) - qy * (C[tri, 0] - A[tri, 0])) / d[tri]
        lc = ((B[tri, 0] - A[tri, 0]) * qy - (B[tri, 1] - A[tri, 1]) * qx) / d[tri]
        inside = np.minimum(np.minimum(1.0 - lb - lc, lb), lc) > 1e-9
        pix.append(py[inside] * size + px[inside])
        tri_all.append(tri[inside])
    if not pix:
        return np.zeros(0, dtype=np.int64), 0
    pix, tri = np.concatenate(pix), np.concatenate(tri_all)
    if len(pix) < size * size // 16:  # a few faces (a local test): sorting their samples beats a full grid
        _, inv, cnt = np.unique(pix, return_inverse=True, return_counts=True)
        return np.unique(tri[cnt[inv] > 1]), int((cnt > 1).sum())
    cnt = np.bincount(pix, minlength=size * size)
    return np.unique(tri[cnt[pix] > 1]), int((cnt > 1).sum())


def _ring(F, faces) -> np.ndarray:
    """``faces`` and every face sharing a vertex with one of them (indices into ``F``)."""
    mark = np.zeros(int(F.max()) + 1, dtype=bool)
    mark[F[faces].ravel()] = True
    return np.flatnonzero(mark[F].any(1))


def donor_chart_faces(V, F, uv, surface_distance, *, beyond_mm: float = 2.0, min_chart_faces: int = 20,
                      max_rounds: int = 30) -> np.ndarray:
    """``(m,) bool``: the model faces kept at their donor-mapped UVs (step 1 of the module docstring).

    Parameters
    ----------
    V : (n, 3) float64, mm
        The model's mean shape.
    F : (m, 3) int64
    uv : (n, 2) float64
        Donor-mapped model UVs (:attr:`~femtools.uv.model_uv.ModelUV.uv`).
    surface_distance : (n,) float64, mm
        Each vertex's distance to its closest donor point.
    beyond_mm, min_chart_faces : see :func:`build_atlas`.
    """
    area = signed_uv_areas(uv, F)
    a3 = _area3(V, F)
    pos = area > MIN_ATLAS_AREA
    density = np.median(area[pos] / np.maximum(a3[pos], 1e-300)) if pos.any() else 0.0
    s = jacobian_singular_values(V, uv, F)
    with np.errstate(divide="ignore", invalid="ignore"):
        conformal = np.where(s[:, 1] > 0, s[:, 0] / s[:, 1], np.inf)
    keep = (pos & (area >= MIN_AREA_RATIO * density * a3) & (conformal <= MAX_CONFORMAL)
            & (np.asarray(surface_distance)[F] <= beyond_mm).all(1))
    for _ in range(max_rounds):
        _drop_islands(F, keep, min_chart_faces)
        idx = np.flatnonzero(keep)
        if not len(idx):
            break
        E, face = boundary_half_edges(F[idx])
        # crossing rims, then overlaps the crossing test cannot see (two fans touching at a vertex)
        bad = idx[face[crossing_counts(uv, E) > 0]]
        if not len(bad):
            bad = idx[overlap_faces(uv, F[idx], 1024)[0]]
        if not len(bad) and max_covering(uv, F[idx], edges=(E, face)) > 1:
            bad = idx[_overcovered_loop_faces(uv, F[idx], E, face)]
        if not len(bad):
            break
        keep[_ring(F, bad)] = False
    else:
        raise InputError("model uv", f"the donor chart does not certify one-to-one after {max_rounds} rounds")
    return keep


def _overcovered_loop_faces(uv, F, E, face) -> np.ndarray:
    """Faces along the boundary loops just inside which two triangles cover the plane.

    The probe of :func:`~.quality.max_covering` per loop (an overlap smaller than the raster test's
    pixels): a winding number other than 1 just inside a loop's edge means that loop bounds a
    region covered twice.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(uv)
    _, label = connected_components(coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n)), directed=False)
    loop = label[E[:, 0]]
    _, first = np.unique(loop, return_index=True)
    mid = 0.5 * (uv[E[first, 0]] + uv[E[first, 1]])
    probe = mid + 1e-4 * (uv[F[face[first]]].mean(1) - mid)
    a, b = uv[E[:, 0]], uv[E[:, 1]]
    bad = []
    for k, p in zip(loop[first], probe):
        left = (b[:, 0] - a[:, 0]) * (p[1] - a[:, 1]) - (p[0] - a[:, 0]) * (b[:, 1] - a[:, 1])
        w = int(((a[:, 1] <= p[1]) & (b[:, 1] > p[1]) & (left > 0)).sum()
                - ((a[:, 1] > p[1]) & (b[:, 1] <= p[1]) & (left < 0)).sum())
        if abs(w) > 1:
            bad.append(face[loop == k])
    return np.unique(np.concatenate(bad)) if bad else np.zeros(0, dtype=np.int64)


def _drop_islands(F, keep, min_faces: int) -> None:
    """Unmark, in place, the kept faces in connected pieces (sharing vertices) of fewer than ``min_faces``."""
    import igl

    idx = np.flatnonzero(keep)
    if len(idx):
        _, comp = igl.facet_components(np.ascontiguousarray(F[idx]))
        sizes = np.bincount(comp)
        keep[idx[sizes[comp] < min_faces]] = False


def shelf_pack(uv, faces, chart, gap: float) -> np.ndarray:
    """Charts (vertex-disjoint) moved into rows by their boxes, tallest first, ``gap`` apart.

    xatlas packs its charts tightly, but the mirror fix of :func:`~.solvers.xatlas_charts` may move a
    chart into a neighbour's box; packing by boxes is looser and cannot overlap.
    """
    uv = np.array(uv, dtype=np.float64)
    ids = np.unique(chart)
    verts = [np.unique(faces[chart == c]) for c in ids]
    lo = np.array([uv[v].min(0) for v in verts])
    size = np.array([uv[v].max(0) for v in verts]) - lo
    # rows about as wide as the charts' total box area is deep (a squarish block)
    width = max(1.15 * float(np.sqrt(((size[:, 0] + gap) * (size[:, 1] + gap)).sum())), float(size[:, 0].max()))
    x = y = row_h = 0.0
    out = uv.copy()
    for k in np.argsort(-size[:, 1], kind="stable"):
        if x > 0 and x + size[k, 0] > width:
            x, y, row_h = 0.0, y + row_h + gap, 0.0
        out[verts[k]] = uv[verts[k]] - lo[k] + (x, y)
        x += size[k, 0] + gap
        row_h = max(row_h, size[k, 1])
    return out


def _pack(boxes: list, gap: float):
    """Origins of two boxes ``(w, h)`` side by side or stacked (the squarer), and the extent."""
    (wa, ha), (wb, hb) = boxes
    side = (wa + gap + wb, max(ha, hb))
    stack = (max(wa, wb), ha + gap + hb)
    if max(side) <= max(stack):
        return [(0.0, (side[1] - ha) / 2), (wa + gap, (side[1] - hb) / 2)], side
    return [((stack[0] - wa) / 2, hb + gap), ((stack[0] - wb) / 2, 0.0)], stack


def _place_beside(donor_layout_uv, xuv, gap_uv: float):
    """Scale and offset of the donor chart, and the own charts' UVs, packed beside its box in the unit
    square with ``gap_uv`` (final UV units) between them."""
    lo_d, hi_d = np.min(donor_layout_uv, 0), np.max(donor_layout_uv, 0)
    lo_x, hi_x = xuv.min(0), xuv.max(0)
    boxes = [tuple(hi_d - lo_d), tuple(hi_x - lo_x)]
    _, ext = _pack(boxes, 0.0)
    origins, ext = _pack(boxes, gap_uv * max(ext) / (1 - 2 * UV_PAD))
    scale = (1 - 2 * UV_PAD) / max(ext)
    centre = 0.5 - scale * np.asarray(ext) / 2
    offset = centre + scale * (np.asarray(origins[0]) - lo_d)
    return scale, offset, centre + scale * (xuv - lo_x + np.asarray(origins[1]))


def build_atlas(V, F, donor_mapped_uv, surface_distance, donor_layout_uv, *, beyond_mm: float = 2.0,
                density: float = 0.5, min_chart_faces: int = 20, gap_px: int = 20, texture_size: int = 1024
                ) -> ModelAtlas:
    """The model's atlas: the donor chart kept, the rest as xatlas charts packed beside it.

    Parameters
    ----------
    V : (n, 3) float64, mm
        The model's mean shape (the own charts are laid out on it).
    F : (m, 3) int64
    donor_mapped_uv : (n, 2) float64
        The model's UVs through the correspondence.
    surface_distance : (n,) float64, mm
    donor_layout_uv : (j, 2) float64
        The donor's own layout (its box is kept free of other charts: the maps are baked there).
    beyond_mm : float
        A vertex farther than this from the donor surface is beyond the donor.
    density : float
        Texels per mm of the own charts relative to the donor chart's.
    min_chart_faces : int
        Smaller islands of the donor chart are laid out with the own charts.
    gap_px : int
        Texels between the donor box and the own charts (keeps the dilation margins apart).
    texture_size : int
        Texture width = height the gap is measured in.

    Returns
    -------
    ModelAtlas
    """
    from .solvers import xatlas_charts

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    muv = np.asarray(donor_mapped_uv, dtype=np.float64)
    n = len(V)
    keep = donor_chart_faces(V, F, muv, surface_distance, beyond_mm=beyond_mm, min_chart_faces=min_chart_faces)
    if keep.all():
        return ModelAtlas(uv=muv, faces_uv=F, vertex_map=np.arange(n), chart=np.zeros(len(F), dtype=np.int64))
    own = np.flatnonzero(~keep)
    verts, local = np.unique(F[own], return_inverse=True)
    local = local.reshape(-1, 3)
    xuv, xF, xmap, xchart = xatlas_charts(V[verts], local, padding_px=4, resolution=texture_size)
    a3 = _area3(V, F)
    dens_d = np.sqrt(np.abs(signed_uv_areas(muv, F[keep])).sum() / a3[keep].sum()) if keep.any() else 1.0
    dens_x = np.sqrt(np.abs(signed_uv_areas(xuv, xF)).sum() / a3[own].sum())
    xuv = xuv * (density * dens_d / dens_x)
    # gap between own charts: a quarter of gap_px at the donor chart's density before the final scale
    xuv = shelf_pack(xuv, xF, xchart, 0.25 * gap_px / texture_size * (1 - 2 * UV_PAD))
    scale, offset, x_atlas = _place_beside(donor_layout_uv, xuv, gap_px / texture_size)

    uv = scale * muv + offset
    on_donor = np.zeros(n, dtype=bool)
    on_donor[F[keep].ravel()] = True
    model_of = verts[xmap]
    # the first copy of a vertex not on the donor chart is its own row; every other copy is an extra row
    first = np.full(n, -1, dtype=np.int64)
    order = np.arange(len(xmap))[::-1]
    first[model_of[order]] = order
    primary = (~on_donor[model_of]) & (first[model_of] == np.arange(len(xmap)))
    row = np.empty(len(xmap), dtype=np.int64)
    row[primary] = model_of[primary]
    extra = np.flatnonzero(~primary)
    row[extra] = n + np.arange(len(extra))
    uv[model_of[primary]] = x_atlas[primary]
    uv = np.concatenate([uv, x_atlas[extra]])
    vertex_map = np.concatenate([np.arange(n), model_of[extra]])
    faces_uv = F.copy()
    faces_uv[own] = row[xF]
    chart = np.zeros(len(F), dtype=np.int64)
    chart[own] = 1 + xchart
    return ModelAtlas(uv=uv, faces_uv=faces_uv, vertex_map=vertex_map, chart=chart, donor_scale=scale,
                      donor_offset=offset, seams=seam_edges(F, faces_uv))


def seam_edges(F, faces_uv) -> np.ndarray:
    """``(s, 2) int64``: model edges (ascending vertex pairs) whose faces give them different UV rows."""
    F = np.asarray(F, dtype=np.int64)
    R = np.asarray(faces_uv, dtype=np.int64)
    a, b = F[:, [0, 1, 2]].ravel(), F[:, [1, 2, 0]].ravel()
    ra, rb = R[:, [0, 1, 2]].ravel(), R[:, [1, 2, 0]].ravel()
    swap = a > b
    lo, hi = np.where(swap, b, a), np.where(swap, a, b)
    rlo, rhi = np.where(swap, rb, ra), np.where(swap, ra, rb)
    order = np.lexsort((rhi, rlo, hi, lo))
    lo, hi, rlo, rhi = lo[order], hi[order], rlo[order], rhi[order]
    same_edge = (lo[1:] == lo[:-1]) & (hi[1:] == hi[:-1])
    differ = same_edge & ((rlo[1:] != rlo[:-1]) | (rhi[1:] != rhi[:-1]))
    e = np.stack([lo[1:][differ], hi[1:][differ]], 1)
    return np.unique(e, axis=0) if len(e) else np.zeros((0, 2), dtype=np.int64)


def atlas_quality(atlas: ModelAtlas, V, F, *, raster_size: int = 2048) -> dict:
    """JSON-ready quality of an atlas: counts that must be 0, coverage, per-chart area share and stretch.

    ``stretch`` of a chart is its texels per mm relative to the donor chart's (1: the same density);
    ``conformal`` the median and 95th percentile of the singular value ratio (1: angles kept).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    uv, R = atlas.uv, atlas.faces_uv
    area = signed_uv_areas(uv, R)
    a3 = _area3(V, F)
    E, face = boundary_half_edges(R)
    crossings = int(crossing_counts(uv, E).sum()) // 2
    _, n_overlap = overlap_faces(uv, R, raster_size)
    s = jacobian_singular_values(V, uv, F, R)
    ok = np.isfinite(s).all(1) & (s[:, 1] > 0)
    conformal = np.where(ok, s[:, 0] / np.where(ok, s[:, 1], 1.0), np.inf)
    total_uv, total_3d = float(np.abs(area).sum()), float(a3.sum())
    ref = atlas.donor_faces if atlas.donor_faces.any() else np.ones(len(F), dtype=bool)
    dens_ref = np.sqrt(np.abs(area[ref]).sum() / a3[ref].sum())
    charts = []
    for c in np.unique(atlas.chart):
        m = atlas.chart == c
        cf = conformal[m & ok]
        charts.append({"chart": int(c), "kind": "donor" if c == 0 else "own", "n_faces": int(m.sum()),
                       "area_share_3d": float(a3[m].sum() / total_3d),
                       "area_share_uv": float(np.abs(area[m]).sum() / max(total_uv, 1e-300)),
                       "stretch": float(np.sqrt(np.abs(area[m]).sum() / a3[m].sum()) / dens_ref),
                       "conformal_median": float(np.median(cf)) if len(cf) else None,
                       "conformal_p95": float(np.quantile(cf, 0.95)) if len(cf) else None})
    return {"n_charts": atlas.n_charts, "n_donor_faces": int(atlas.donor_faces.sum()),
            "n_own_faces": int((~atlas.donor_faces).sum()), "n_uv_rows": len(uv),
            "n_split_vertices": int(len(atlas.split_vertices)), "n_seam_edges": int(len(atlas.seams)),
            "donor_scale": atlas.donor_scale, "donor_offset": [float(x) for x in atlas.donor_offset],
            "n_flipped": int((area < -MIN_ATLAS_AREA).sum()), "n_degenerate": int((np.abs(area) <= MIN_ATLAS_AREA).sum()),
            "n_boundary_intersections": crossings, "max_covering": int(max_covering(uv, R, edges=(E, face))),
            "n_overlap_pixels": n_overlap, "overlap_raster_px": int(raster_size),
            "coverage": total_uv, "in_unit_square": bool(((uv >= 0) & (uv <= 1)).all()),
            "conformal_median": float(np.median(conformal[ok])), "conformal_p95": float(np.quantile(conformal[ok], 0.95)),
            "charts": charts}
