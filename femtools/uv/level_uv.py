"""The model atlas carried onto a decimated pyramid level, one-to-one (issue 21).

A level keeps a subset of the full-resolution vertices with faces of its own (QSlim), so its UVs come
from the full atlas (:class:`~femtools.uv.atlas.ModelAtlas`) through the vertex correspondence.
The decimation keeps mesh boundaries but not the atlas's seams: some level faces span two charts
(a level edge jumps over a seam), and a few faces fold in UV even inside a chart.
:func:`level_atlas` gives every level face corner a UV on the full atlas's texture image and
certifies the result:

1. **Chart per face**: the chart most of the face's vertices have a UV row in (the donor chart
   first on a tie).
2. **Rows per (level vertex, chart)**: the vertex's full-resolution row in that chart where it
   has one (the same texel as at full resolution). Otherwise (the corner of a face spanning a seam)
   the UV of the vertex's closest point on that chart's full-resolution surface: a point on the
   seam, inside the chart's footprint, so the face samples the chart's own texels and no other
   chart's. One row per (vertex, chart), so the level's vertices split on its seams as the full
   atlas's do.
3. **Repair**: faces flipped or degenerate in UV, at crossing boundary edges, or sharing a raster
   sample with another face (:func:`bad_faces`, the tests of :func:`~femtools.uv.atlas.atlas_quality`)
   are re-laid with their neighbourhood: least-squares conformal (libigl's LSCM) on the level's mean
   shape, the rows of the faces around held where they are, and the seam rows that have a
   full-resolution UV held too (they keep the level inside the chart's footprint); the projected rows
   and the holes' rims move. Three rounds, the neighbourhood a ring wider each. A few faces left bad
   (at most ``_RELOCATE_AT_MOST``) then have their rows moved one at a time into the kernel of their
   star (a linear programme: the point farthest from the opposite edges), each move kept where it
   leaves fewer bad faces around it. Measured alternatives (LSCM with the seam rows free, or clamped to
   the chart's footprint) left more bad faces: BENCHMARKS.md, "uv: the model atlas on the pyramid levels".
4. **Charts again**: faces still bad move to the next chart their vertices have rows in (not tried yet),
   or pass the move to their neighbours when they have none, and steps 2-3 run again, up to
   ``max_reassign`` times. The assignment with the fewest bad faces is kept; :class:`LevelAtlasInfo`
   says how many are left (0: certified one-to-one).

Rows ``0..k-1`` are one per level vertex (its row in the chart it has at full resolution's
primary row when the level uses that chart, else its first chart used), extra rows follow, as
in the full atlas; ``vertex_map`` is in level vertex indices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .atlas import MIN_ATLAS_AREA, ModelAtlas, overlap_faces, seam_edges
from .quality import boundary_half_edges, crossing_counts, max_covering, signed_uv_areas

__all__ = ["LevelAtlasInfo", "level_atlas", "full_atlas_valid", "bad_faces", "lookup_error_mm", "level_atlas_quality", "LEVEL_ATLAS_JSON"]

#: Bad faces left by LSCM up to which their rows are moved one at a time (each move is one overlap test).
_RELOCATE_AT_MOST = 24


@dataclass(frozen=True)
class LevelAtlasInfo:
    """How a level's atlas was made (JSON-ready through :meth:`to_dict`).

    Attributes
    ----------
    n_straddling : int
        Level faces whose three vertices share no chart at full resolution (spanning a seam).
    n_projected_rows : int
        Rows placed by the closest point on their chart's surface (no full-resolution row there).
    n_bad_before : int
        Faces flipped, degenerate or overlapping before the repair.
    n_repaired_rows : int
        Rows the repair moved.
    n_reassigned : int
        Times the faces left bad by the repair moved to another chart (0: the first assignment held).
    n_bad_after : int
        Faces still flipped, degenerate or overlapping (0 when certified).
    """

    n_straddling: int
    n_projected_rows: int
    n_bad_before: int
    n_repaired_rows: int
    n_reassigned: int
    n_bad_after: int

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def bad_faces(uv, R, *, raster_size: int = 2048) -> np.ndarray:
    """``(g,) int64``: faces flipped or degenerate in UV, at a crossing boundary edge, or sharing a
    raster sample with another face (``raster_size``^2 pixel centres), ascending."""
    uv = np.asarray(uv, dtype=np.float64)
    R = np.asarray(R, dtype=np.int64)
    area = signed_uv_areas(uv, R)
    E, face = boundary_half_edges(R)
    parts = [np.flatnonzero(area <= MIN_ATLAS_AREA), face[crossing_counts(uv, E) > 0],
             overlap_faces(uv, R, raster_size)[0]]
    out = np.unique(np.concatenate(parts).astype(np.int64))
    if not len(out) and max_covering(uv, R, edges=(E, face)) > 1:
        from .atlas import _overcovered_loop_faces

        out = np.unique(_overcovered_loop_faces(uv, R, E, face))
    return out


def _face_charts(atlas: ModelAtlas, F_full, fv):
    """Chart of each level face (most corners with a row; the lowest chart on a tie) and the
    ``(vertex, chart) -> full row`` lookup."""
    n_charts = int(atlas.chart.max()) + 1 if atlas.chart.size else 1
    key = (F_full * n_charts + atlas.chart[:, None]).ravel()
    key, first = np.unique(key, return_index=True)
    rows = atlas.faces_uv.ravel()[first]

    def lookup(v, c):
        q = np.asarray(v) * n_charts + c
        pos = np.minimum(np.searchsorted(key, q), len(key) - 1)
        return np.where(key[pos] == q, rows[pos], -1)

    best = np.zeros(len(fv), dtype=np.int64)
    best_hits = np.zeros(len(fv), dtype=np.int64)
    for c in range(n_charts):
        hits = (lookup(fv, c) >= 0).sum(1)
        better = hits > best_hits
        best[better], best_hits[better] = c, hits[better]
    return best, lookup, best_hits < 3


def _project(V_full, F_full, atlas: ModelAtlas, chart: int, points, queries: dict) -> np.ndarray:
    """UVs of the closest points of ``points`` (mm) on chart ``chart``'s full-resolution faces
    (``queries``: the charts' surfaces, built once)."""
    from ..geometry.surface import SurfaceQuery

    faces = np.flatnonzero(atlas.chart == chart)
    if chart not in queries:
        queries[chart] = SurfaceQuery(V_full, F_full[faces], name=f"atlas chart {chart}")
    cp = queries[chart].closest_points(points)
    corner_uv = atlas.uv[atlas.faces_uv[faces[cp.face]]]
    return np.einsum("kj,kjd->kd", cp.bary, corner_uv)


def _corner_rows(atlas: ModelAtlas, F_full, V_full, l2f, LF, chart, lookup, queries):
    """UV rows of the level's face corners: ``(uv, faces_uv, vertex_map, exact)``."""
    k = len(l2f)
    pair = LF * (int(chart.max()) + 1) + chart[:, None]  # (level vertex, chart) per corner
    pairs, inv = np.unique(pair.ravel(), return_inverse=True)
    pv, pc = pairs // (int(chart.max()) + 1), pairs % (int(chart.max()) + 1)
    full_row = lookup(l2f[pv], pc)
    uv = np.zeros((len(pairs), 2))
    uv[full_row >= 0] = atlas.uv[full_row[full_row >= 0]]
    for c in np.unique(pc[full_row < 0]):
        m = (full_row < 0) & (pc == c)
        uv[m] = _project(V_full, F_full, atlas, int(c), V_full[l2f[pv[m]]], queries)
    # the primary row of a level vertex: the chart of its full primary row if the level uses it
    n_full = atlas.n_vertices
    first_face = np.full(n_full, -1, dtype=np.int64)
    rev = np.arange(len(atlas.faces_uv))[::-1]
    flat_rows = atlas.faces_uv[rev].ravel()
    is_primary = flat_rows < n_full
    first_face[flat_rows[is_primary]] = np.repeat(rev, 3)[is_primary]
    primary_chart = np.where(first_face[l2f] >= 0, atlas.chart[np.maximum(first_face[l2f], 0)], -1)
    is_prim = pc == primary_chart[pv]
    # vertices whose full primary chart the level does not use: their first pair becomes primary
    has_prim = np.zeros(k, dtype=bool)
    has_prim[pv[is_prim]] = True
    firsts = np.unique(pv, return_index=True)[1]
    is_prim[firsts[~has_prim[pv[firsts]]]] = True
    row = np.empty(len(pairs), dtype=np.int64)
    row[is_prim] = pv[is_prim]
    extra = np.flatnonzero(~is_prim)
    row[extra] = k + np.arange(len(extra))
    out_uv = atlas.uv[l2f].copy()  # vertices in no face keep their full primary UV
    out_uv[pv[is_prim]] = uv[is_prim]
    out_uv = np.concatenate([out_uv, uv[extra]])
    vm = np.concatenate([np.arange(k), pv[extra]])
    exact = np.ones(len(out_uv), dtype=bool)
    exact[row[full_row < 0]] = False
    return out_uv, row[inv].reshape(-1, 3), vm, exact


def _seam_rows(R, vertex_map, LF) -> np.ndarray:
    """``(r,) int64``: rows on a boundary edge of the layout that is no boundary of the level mesh
    (a chart's rim along a seam; the holes' and the neck's rims are not in it)."""
    E, _ = boundary_half_edges(R)
    Em, _ = boundary_half_edges(LF)
    n = int(max(vertex_map.max(), LF.max())) + 1
    code = np.sort(vertex_map[E], axis=1) @ np.array([n, 1])
    mesh = np.isin(code, np.sort(Em, axis=1) @ np.array([n, 1]))
    return np.unique(E[~mesh])


def _grow(R, faces, rings: int) -> np.ndarray:
    """``faces`` and the faces within ``rings`` rings (sharing a row) around them."""
    mark = np.zeros(len(R), dtype=bool)
    mark[faces] = True
    n = int(R.max()) + 1
    for _ in range(rings):
        rows = np.zeros(n, dtype=bool)
        rows[R[mark].ravel()] = True
        mark |= rows[R].any(1)
    return np.flatnonzero(mark)


def _relax(uv, R, V_rows, region, pinned) -> None:
    """LSCM of the ``region`` faces (per connected piece), in place, with the rows of faces outside
    it and the ``pinned`` rows (bool per row) held where they are."""
    import igl

    inside = np.zeros(len(R), dtype=bool)
    inside[region] = True
    hold = pinned.copy()
    hold[R[~inside].ravel()] = True
    _, comp = igl.facet_components(np.ascontiguousarray(R[region]))
    for c in np.unique(comp):
        rows, local = np.unique(R[region[comp == c]], return_inverse=True)
        pin = hold[rows]
        if pin.sum() < 2:  # LSCM fixes a similarity: hold two rows at least
            pin[:2] = True
        if pin.all():
            continue
        b = np.flatnonzero(pin)
        new, _ = igl.lscm(np.ascontiguousarray(V_rows[rows]), np.ascontiguousarray(local.reshape(-1, 3)), b,
                          np.ascontiguousarray(uv[rows[b]]))
        if np.isfinite(new).all():
            uv[rows[~pin]] = new[~pin]


def _lay_out(atlas, F_full, V_full, l2f, LF, chart, lookup, rounds: int, raster_size: int, queries: dict):
    """Corner rows for a chart assignment, then the LSCM repair rounds:
    ``(uv, R, vm, exact, bad, n_bad_before, n_moved)``."""
    uv, R, vm, exact = _corner_rows(atlas, F_full, V_full, l2f, LF, chart, lookup, queries)
    uv = np.clip(uv, 0.0, 1.0)
    V_rows = V_full[l2f[vm]]
    # rows on a seam that hold a full-resolution UV stay: they are the chart's rim, which keeps the
    # level inside the chart's footprint; projected rows and the holes' rims may move
    pinned = np.zeros(len(uv), dtype=bool)
    pinned[_seam_rows(R, vm, LF)] = True
    pinned &= exact
    bad = bad_faces(uv, R, raster_size=raster_size)
    n_before, uv0 = len(bad), uv.copy()
    for r in range(rounds):
        if not len(bad):
            break
        _relax(uv, R, V_rows, _grow(R, bad, 1 + r), pinned)
        uv = np.clip(uv, 0.0, 1.0)
        bad = bad_faces(uv, R, raster_size=raster_size)
    if 0 < len(bad) <= _RELOCATE_AT_MOST:  # what LSCM left: one row at a time into the kernel of its star
        uv, bad, _ = _relocate(uv, R, bad, raster_size)
    return uv, R, vm, exact, bad, n_before, int((uv != uv0).any(1).sum())


def _kernel_point(uv, R, row: int):
    """A new UV for ``row`` inside the kernel of its star (every face around it positive), the point
    farthest from the star's opposite edges within a box of its mean edge length around where it is
    (a linear programme); None when the kernel misses that box."""
    from scipy.optimize import linprog

    faces = R[(R == row).any(1)]
    # rotate each face so that ``row`` comes first: (row, a, b) counter-clockwise
    k = np.argmax(faces == row, axis=1)
    a = uv[faces[np.arange(len(faces)), (k + 1) % 3]]
    b = uv[faces[np.arange(len(faces)), (k + 2) % 3]]
    p0 = uv[row]
    h = float(np.mean(np.linalg.norm(np.concatenate([a, b]) - p0, axis=1)))
    # cross(a - p, b - p) = a x b + p_x (a_y - b_y) + p_y (b_x - a_x) >= t |b - a|
    length = np.linalg.norm(b - a, axis=1)
    A = np.column_stack([-(a[:, 1] - b[:, 1]), -(b[:, 0] - a[:, 0]), length])
    rhs = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    bounds = [(p0[0] - h, p0[0] + h), (p0[1] - h, p0[1] + h), (None, h)]
    res = linprog([0.0, 0.0, -1.0], A_ub=A, b_ub=rhs, bounds=bounds, method="highs")
    if res.status != 0 or res.x[2] <= 0:
        return None
    return res.x[:2]


def _relocate(uv, R, bad, raster_size: int, passes: int = 3):
    """Rows of the ``bad`` faces moved one at a time into the kernel of their star, each move kept only
    when it leaves fewer bad faces; returns ``(uv, bad, n_moved)``."""
    moved = set()
    uv = uv.copy()
    for _ in range(passes):
        if not len(bad):
            break
        before = len(bad)
        for row in np.unique(R[bad]):
            p = _kernel_point(uv, R, int(row))
            if p is None or not (0.0 <= p).all() or not (p <= 1.0).all():
                continue
            # judged on the faces around it (a move within one edge length reaches no farther)
            near = _grow(R, np.flatnonzero((R == row).any(1)), 2)
            was = len(bad_faces(uv, R[near], raster_size=raster_size))
            old = uv[row].copy()
            uv[row] = p
            if len(bad_faces(uv, R[near], raster_size=raster_size)) < was:
                moved.add(int(row))
            else:
                uv[row] = old
        bad = bad_faces(uv, R, raster_size=raster_size)
        if len(bad) >= before:
            break
    return uv, bad, len(moved)


def full_atlas_valid(atlas: ModelAtlas) -> bool:
    """Whether every face of the full atlas has positive UV area (the level is certified only then)."""
    return bool((signed_uv_areas(atlas.uv, atlas.faces_uv) > MIN_ATLAS_AREA).all())


def level_atlas(atlas: ModelAtlas, F_full, level_to_full, level_F, V_full, *, relax_rounds: int = 3,
                max_reassign: int = 6, raster_size: int = 2048) -> tuple[ModelAtlas, LevelAtlasInfo]:
    """The full atlas carried onto a level, one-to-one (see the module docstring).

    Parameters
    ----------
    atlas : ModelAtlas
        The full-resolution atlas.
    F_full : (m, 3) int64
    level_to_full : (k,) int64
        Full vertex of each level vertex.
    level_F : (f, 3) int64
        The level's faces (level vertex indices).
    V_full : (n, 3) float64, mm
        The model's mean shape at full resolution.
    relax_rounds : int
        LSCM repair rounds per chart assignment (the neighbourhood grows by a ring each).
    max_reassign : int
        Times the faces still bad after the repair move to another chart of their vertices.
    raster_size : int
        Raster of the overlap test (pixels per side).

    Returns
    -------
    ModelAtlas
        Rows ``0..k-1`` for the level's vertices, ``vertex_map`` in level vertex indices. The
        assignment with the fewest bad faces when none certifies.
    LevelAtlasInfo
        ``n_bad_after`` is 0 when the level's atlas is certified one-to-one.
    """
    F_full = np.asarray(F_full, dtype=np.int64)
    l2f = np.asarray(level_to_full, dtype=np.int64)
    LF = np.asarray(level_F, dtype=np.int64)
    V_full = np.asarray(V_full, dtype=np.float64)
    chart, lookup, straddling = _face_charts(atlas, F_full, l2f[LF])
    if not full_atlas_valid(atlas):
        # nothing to certify against (an output from before the atlas, per-vertex UVs that fold): the rows
        # are carried as they are, and the flipped and degenerate faces counted (no overlap raster: a
        # layout that folds can cover the square many times over)
        uv, R, vm, exact = _corner_rows(atlas, F_full, V_full, l2f, LF, chart, lookup, {})
        uv = np.clip(uv, 0.0, 1.0)
        out = ModelAtlas(uv=uv, faces_uv=R, vertex_map=vm, chart=chart, donor_scale=atlas.donor_scale,
                         donor_offset=atlas.donor_offset, seams=seam_edges(LF, R))
        n_bad = int((signed_uv_areas(uv, R) <= MIN_ATLAS_AREA).sum())
        return out, LevelAtlasInfo(n_straddling=int(straddling.sum()), n_projected_rows=int((~exact).sum()),
                                   n_bad_before=n_bad, n_repaired_rows=0, n_reassigned=0, n_bad_after=n_bad)
    n_charts = int(atlas.chart.max()) + 1 if atlas.chart.size else 1
    hits = np.stack([(lookup(l2f[LF], c) >= 0).sum(1) for c in range(n_charts)], 1)
    tried = np.zeros_like(hits, dtype=bool)
    best, queries = None, {}
    for attempt in range(max_reassign + 1):
        tried[np.arange(len(LF)), chart] = True
        uv, R, vm, exact, bad, n0, n_moved = _lay_out(atlas, F_full, V_full, l2f, LF, chart, lookup, relax_rounds,
                                                      raster_size, queries)
        if attempt == 0:
            n_before = n0
        if best is None or len(bad) < len(best[4]):
            best = (uv, R, vm, exact, bad, chart.copy(), attempt, n_moved)
        if not len(bad):
            break
        # a face still bad after the repair moves to the next chart its vertices have rows in
        # (a face with no chart left to try passes the move on to its neighbours)
        move = bad
        for _ in range(3):
            score = np.where(tried[move] | (hits[move] == 0), -1, hits[move])
            alt = np.argmax(score, axis=1)
            ok = score[np.arange(len(move)), alt] > 0
            if ok.any():
                break
            move = _grow(LF, move, 1)
        if not ok.any():
            break
        chart = chart.copy()
        chart[move[ok]] = alt[ok]
    uv, R, vm, exact, bad, chart, attempt, moved = best
    out = ModelAtlas(uv=uv, faces_uv=R, vertex_map=vm, chart=chart, donor_scale=atlas.donor_scale,
                     donor_offset=atlas.donor_offset, seams=seam_edges(LF, R))
    return out, LevelAtlasInfo(n_straddling=int(straddling.sum()), n_projected_rows=int((~exact).sum()),
                               n_bad_before=int(n_before), n_repaired_rows=int(moved), n_reassigned=int(attempt),
                               n_bad_after=int(len(bad)))


def lookup_error_mm(full_atlas: ModelAtlas, F_full, V_full, level_atlas_: ModelAtlas, level_V, level_F, *,
                    size: int = 1024, dilation_px: int = 8) -> dict:
    """How far the full atlas's texel under each level face centroid is from that centroid (mm).

    The full mean shape's positions are baked into the full atlas (the dilation margin included, as
    the texture maps are), then looked up at each level face's UV centroid: a texture made at full
    resolution shows, at that point of the level, the colour of the full surface point returned.
    JSON-ready: median, p95, max and the share within 1 mm.
    """
    from .bake import bake, dilation_fill, rasterize, sample_texture

    ras = rasterize(full_atlas.uv, full_atlas.faces_uv, size, dilation_px=0)
    pos = bake(ras, np.asarray(V_full, dtype=np.float64)[full_atlas.vertex_map], dtype=np.float64)
    pos = dilation_fill(pos, ras.covered, dilation_px)
    LF = np.asarray(level_F, dtype=np.int64)
    c_uv = level_atlas_.uv[level_atlas_.faces_uv].mean(1)
    got = sample_texture(pos, c_uv)
    want = np.asarray(level_V, dtype=np.float64)[LF].mean(1)
    d = np.linalg.norm(got - want, axis=1)
    return {"median_mm": float(np.median(d)), "p95_mm": float(np.quantile(d, 0.95)), "max_mm": float(d.max()),
            "within_1mm": float((d <= 1.0).mean()), "size_px": int(size)}


#: A level's atlas quality, written beside its atlas arrays by the decimate stage.
LEVEL_ATLAS_JSON = "model_atlas_quality.json"


def level_atlas_quality(full_atlas: ModelAtlas, F_full, V_full, atlas: ModelAtlas, info: LevelAtlasInfo,
                        level_to_full, level_F, *, raster_size: int = 2048) -> dict:
    """JSON-ready quality of a level's atlas: :func:`~femtools.uv.atlas.atlas_quality` (flipped,
    degenerate, crossings, overlap, coverage, distortion), how it was made (:class:`LevelAtlasInfo`)
    and the full-resolution texel lookup error at its face centroids (:func:`lookup_error_mm`). A full
    atlas with folded faces gives the flipped and degenerate counts only."""
    from .atlas import atlas_quality

    if not full_atlas_valid(full_atlas):
        area = signed_uv_areas(atlas.uv, atlas.faces_uv)
        return {"one_to_one": False, "full_atlas_one_to_one": False, "n_flipped": int((area < -MIN_ATLAS_AREA).sum()),
                "n_degenerate": int((np.abs(area) <= MIN_ATLAS_AREA).sum()), "make": info.to_dict()}
    V_level = np.asarray(V_full, dtype=np.float64)[np.asarray(level_to_full, dtype=np.int64)]
    q = atlas_quality(atlas, V_level, level_F, raster_size=raster_size)
    q["make"] = info.to_dict()
    q["lookup_error"] = lookup_error_mm(full_atlas, F_full, V_full, atlas, V_level, level_F)
    q["full_atlas_one_to_one"] = True
    q["one_to_one"] = bool(q["n_flipped"] == q["n_degenerate"] == q["n_boundary_intersections"]
                           == q["n_overlap_pixels"] == 0 and q["max_covering"] == 1)
    return q
