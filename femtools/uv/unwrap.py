"""UV unwrapping of the donor (paper II-B, UV unwrapping [11]: Levy et al., LSCM, 2002).

The donor (BFM) is a topological disc, so one least-squares conformal map lays it out in the
plane without cuts. A real donor may have open eyes and mouth; the layout still keeps the
donor's vertices in their order, one chart, and the holes stay empty in UV
(:mod:`femtools.uv.topology` says why and what was measured).

``method="lscm"`` (default):

1. LSCM of the donor as it is, hole rims free, two outer-rim vertices pinned far apart
   (:func:`~.solvers.lscm`);
2. if that layout is not one-to-one (LSCM folds triangles over at sharp creases such as the ICT
   mouth corners) and ``repair`` is on: the holes are filled virtually
   (:func:`~femtools.uv.topology.fill_holes`) and a patch around the folds is re-laid
   (mean-value Tutte with the patch rim held, then SLIM on a conformal energy, which never flips
   a triangle; :func:`~.solvers.repair_locally`), the rest of the layout kept; when no patch
   works, the whole filled disc is re-solved the same way from a circle rim (one-to-one by
   Tutte's theorem); the fill is dropped again;
3. a donor that is no disc even with its holes filled (several components, handles, closed) is
   laid out with xatlas charts instead, and :attr:`UVResult.fallback_reason` says why.

``method="xatlas"`` asks for the chart packer directly. It may cut the mesh into charts and so
*split* vertices, which changes the vertex set: its result carries ``vertex_map`` (split vertex ->
original vertex) and ``faces`` (the split faces, same order as the input faces).

Every layout is certified (:mod:`femtools.uv.quality`): no flipped triangle, no crossing boundary
edges (outer rim, hole rims, chart rims) and no point covered twice.

UV convention: ``uv[:, 0] = u`` to the right, ``uv[:, 1] = v`` up, both in [0, 1]; a texture
image's row 0 is ``v = 1`` (see :mod:`femtools.uv.bake`). UV triangles keep the 3D
orientation: counter-clockwise faces (seen from +z, outside) have positive signed UV area.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..arrays import readonly_copy
from ..errors import InputError
from .quality import (
    boundary_half_edges,
    certificate,
    crossing_counts,
    distortion_stats,
    signed_uv_areas,
)
from .solvers import UV_PAD, lscm, normalise, repair_locally, slim_conformal, tutte, upright, xatlas_charts
from .topology import DonorTopology, donor_topology, fill_holes

__all__ = ["UVResult", "unwrap_disc", "check_disc", "METHODS"]

METHODS = ("lscm", "xatlas")


@dataclass(frozen=True, eq=False)
class UVResult:
    """A UV layout of a mesh and how good it is (arrays read-only).

    Attributes
    ----------
    uv : (k, 2) float64, in [0, 1]^2
        One row per (possibly split) vertex; ``k == n`` (donor vertex order) for LSCM.
    faces : (m, 3) int64
        Faces indexing ``uv`` (the input faces for LSCM; xatlas's split faces, same order).
    vertex_map : (k,) int64
        Original vertex of each UV vertex (identity for LSCM).
    chart : (m,) int64
        Chart of each face (all 0 for LSCM on a disc).
    method : str
        ``lscm`` or ``xatlas``: what laid the donor out.
    n_flipped : int
        Faces whose signed UV area is <= 0 (a bijective layout has none).
    n_boundary_intersections : int
        Pairs of crossing boundary edges (outer rim, hole rims, chart rims).
    max_covering : int
        Most triangles covering a point next to a boundary (:func:`~.quality.max_covering`);
        1 for a one-to-one layout.
    distortion : dict
        :func:`distortion_stats` (conformal ratio ``s1 / s2`` and area ratio quantiles) over the
        donor's own faces (the virtual fill is not counted).
    solver : str
        ``lscm``, ``lscm+patch`` (repaired around its folds), ``tutte+slim`` (the whole disc
        re-solved) or ``xatlas``.
    holes : tuple of (h_i,) int64
        The donor's hole rims (donor vertex indices, in rim order; every loop but the outer rim).
    hole_perimeters_mm : tuple of float
    fill_uv : (h, 2) float64
        UV of each hole's virtual centre vertex: where a repair placed it, else its rim's UV
        centroid (dropped from ``uv``).
    fill_faces : (f, 3) int64
        The virtual fan faces, indexing ``concatenate([uv, fill_uv])``.
    n_fill_flipped : int
        Virtual faces flipped in UV (they are dropped, so this does not break bijectivity).
    fallback_reason, repair_reason : str
        Why xatlas was used instead of LSCM, why LSCM's layout was repaired ('' if not).
    n_unreferenced : int
        Donor vertices no face uses: laid out with their nearest used vertex's UV (no texel and
        no model UV depends on them).
    """

    uv: np.ndarray
    faces: np.ndarray
    vertex_map: np.ndarray
    chart: np.ndarray
    method: str
    n_flipped: int
    n_boundary_intersections: int
    distortion: dict = field(default_factory=dict)
    max_covering: int = 1
    solver: str = ""
    holes: tuple = ()
    hole_perimeters_mm: tuple = ()
    fill_uv: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    fill_faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.int64))
    n_fill_flipped: int = 0
    fallback_reason: str = ""
    repair_reason: str = ""
    n_unreferenced: int = 0

    def __post_init__(self):
        for name, dt in (("uv", np.float64), ("faces", np.int64), ("vertex_map", np.int64), ("chart", np.int64),
                         ("fill_uv", np.float64), ("fill_faces", np.int64)):
            object.__setattr__(self, name, readonly_copy(getattr(self, name), dt))
        object.__setattr__(self, "holes", tuple(readonly_copy(h, np.int64) for h in self.holes))
        object.__setattr__(self, "solver", self.solver or self.method)

    @property
    def n_charts(self) -> int:
        return int(self.chart.max()) + 1 if self.chart.size else 0

    @property
    def n_holes(self) -> int:
        return len(self.holes)

    @property
    def splits_vertices(self) -> bool:
        """True when the layout has more UV vertices than the mesh has vertices (xatlas cuts)."""
        return len(self.uv) > len(np.unique(self.vertex_map))

    @property
    def bijective(self) -> bool:
        """No flipped triangle, no crossing boundary, nothing covered twice: the layout is one-to-one."""
        return self.n_flipped == 0 and self.n_boundary_intersections == 0 and self.max_covering <= 1

    def hole_summaries(self) -> list[dict]:
        """Per filled hole: rim vertices, 3D perimeter and UV area (fraction of the unit square)."""
        out = []
        for k, rim in enumerate(self.holes):
            p = self.uv[rim]
            area = 0.5 * abs(float(np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1))))
            out.append({"hole": k, "n_rim_vertices": len(rim), "perimeter_mm": float(self.hole_perimeters_mm[k])
                        if k < len(self.hole_perimeters_mm) else None, "uv_area": area,
                        "uv_centre": [float(x) for x in self.fill_uv[k]] if k < len(self.fill_uv) else None})
        return out

    def summary(self) -> dict:
        """JSON-ready description (for ``uv.json``)."""
        return {"method": self.method, "solver": self.solver, "n_uv_vertices": len(self.uv),
                "n_faces": len(self.faces), "n_charts": self.n_charts, "splits_vertices": bool(self.splits_vertices),
                "n_flipped": self.n_flipped, "n_boundary_intersections": self.n_boundary_intersections,
                "max_covering": self.max_covering, "bijective": bool(self.bijective), "distortion": self.distortion,
                "n_holes": self.n_holes, "holes": self.hole_summaries(), "n_fill_vertices": len(self.fill_uv),
                "n_fill_faces": len(self.fill_faces), "n_fill_flipped": self.n_fill_flipped,
                "fallback_reason": self.fallback_reason, "repair_reason": self.repair_reason,
                "n_unreferenced": self.n_unreferenced}


def check_disc(F: np.ndarray, n_vertices: int, *, name: str = "donor") -> np.ndarray:
    """Check a triangle mesh is a topological disc and return its ordered boundary loop.

    A disc is connected, edge- and vertex-manifold, has exactly one boundary loop and Euler
    characteristic 1. (:func:`unwrap_disc` does not need this: it fills holes first; see
    :func:`~femtools.uv.topology.donor_topology`.)

    Parameters
    ----------
    F : (m, 3) int64
    n_vertices : int
    name : str
        The file or array named in errors.

    Returns
    -------
    (b,) int64
        The boundary loop's vertices in order.

    Raises
    ------
    InputError
        ``"donor with no UV-able disc"`` and what is wrong.
    """
    import igl

    F = np.ascontiguousarray(F, dtype=np.int64)
    what = "donor with no UV-able disc"
    used = np.unique(F)
    if len(used) != n_vertices:
        raise InputError(name, f"{what}: {n_vertices - len(used)} vertices are not used by any face")
    comps = igl.vertex_components(F)
    n_comp = int(comps.max()) + 1 if comps.size else 0
    if n_comp != 1:
        raise InputError(name, f"{what}: the mesh has {n_comp} connected components (a disc has 1)")
    edge_manifold = igl.is_edge_manifold(F)
    edge_manifold = edge_manifold[0] if isinstance(edge_manifold, tuple) else edge_manifold
    if not bool(edge_manifold):
        raise InputError(name, f"{what}: the mesh has non-manifold edges (shared by more than two faces)")
    vm = igl.is_vertex_manifold(F)
    vm = np.asarray(vm[0] if isinstance(vm, tuple) else vm).ravel()
    if not vm.all():
        raise InputError(name, f"{what}: {int((~vm.astype(bool)).sum())} non-manifold vertices (fans touching "
                               "at a vertex)")
    loops = igl.boundary_loop_all(F)
    if len(loops) != 1:
        raise InputError(name, f"{what}: the mesh has {len(loops)} boundary loops (a disc has exactly 1"
                               f"{'; it is closed' if not loops else ''})")
    chi = int(igl.euler_characteristic(F))
    if chi != 1:
        raise InputError(name, f"{what}: Euler characteristic {chi} (a disc has 1; handles or holes present)")
    return np.asarray(loops[0], dtype=np.int64)


def _flatten(V, F, topo: DonorTopology, repair: bool, iterations: int):
    """LSCM of the donor as it is (hole rims free), repaired on the virtually filled disc when not one-to-one.

    Returns ``(uv (n, 2), fill_uv (h, 2), fill_faces, n_fill_flipped, solver, reason, certificate)``.
    """
    n = len(V)
    raw = lscm(V, F, topo.outer)
    solver, reason = "lscm", ""
    cert = certificate(raw, F)
    filled = fill_holes(V, F, topo.holes)
    # until a repair places them, each hole's centre sits at its rim's UV centroid
    centres = np.array([raw[h].mean(0) for h in topo.holes]).reshape(-1, 2)
    raw = np.concatenate([raw, centres])
    if repair and (cert[0] or cert[1] or cert[2] > 1):
        reason = (f"LSCM layout not one-to-one ({cert[0]} flipped triangles, {cert[1]} boundary crossings, "
                  f"max covering {cert[2]})")
        E, face = boundary_half_edges(F)
        bad = np.union1d(np.flatnonzero(signed_uv_areas(raw, F) <= 0), face[crossing_counts(raw, E) > 0])
        groups = np.concatenate([np.full(len(F), -1, dtype=np.int64), filled.hole_of_face])
        fixed = repair_locally(filled.V, filled.F, raw, bad, groups=groups, held=topo.outer,
                               iterations=iterations) if len(bad) else None
        fixed_cert = certificate(fixed[:n], F) if fixed is not None else None
        how = "re-laid around the folds (Tutte + SLIM on a patch, the rest kept)"
        if fixed_cert is None or fixed_cert[0] or fixed_cert[1] or fixed_cert[2] > 1:
            fixed = slim_conformal(filled.V, filled.F, tutte(filled.V, filled.F, topo.outer), iterations)
            fixed_cert = certificate(fixed[:n], F)
            how = "re-solved from a Tutte embedding of the filled disc with SLIM"
        # keep LSCM's layout if the repair did no better (SLIM keeps Tutte's positive triangles, so it
        # should not happen): the certificate reports what was kept
        if (fixed_cert[0], fixed_cert[1]) <= (cert[0], cert[1]):
            raw, cert = fixed, fixed_cert
            solver = "lscm+patch" if how.startswith("re-laid") else "tutte+slim"
            reason += ": " + how
    up = upright(raw, filled.V)
    # scale from the donor's own vertices; the hole centres lie inside and follow the same map
    lo, hi = up[:n].min(0), up[:n].max(0)
    ext = float((hi - lo).max())
    if not ext > 0:
        raise InputError("uv", "layout collapsed to a point")
    uv_all = (up - (lo + hi) / 2) * ((1 - 2 * UV_PAD) / ext) + 0.5
    fill_faces = filled.fill_faces
    n_fill_flipped = int((signed_uv_areas(uv_all, fill_faces) <= 0).sum()) if len(fill_faces) else 0
    # a rotation, a positive scale and a shift keep the certificate of the raw layout
    return uv_all[:n], uv_all[n:], fill_faces, n_fill_flipped, solver, reason, cert


def unwrap_disc(V, F, *, method: Literal["lscm", "xatlas"] = "lscm", name: str = "donor", repair: bool = True,
                repair_iterations: int = 5) -> UVResult:
    """Lay out a donor mesh in the unit square (paper II-B, UV unwrapping); see the module docstring.

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64, counter-clockwise
    method : {"lscm", "xatlas"}
        ``lscm``: one conformal chart of the donor (holes kept), vertex order kept;
        falls back to xatlas for meshes that are no disc even filled. ``xatlas``: packed
        charts, vertices on chart seams split (see :attr:`UVResult.vertex_map`).
    name : str
        File or array named in errors.
    repair : bool
        Repair a non-bijective LSCM layout (a patch around the folds, else the whole filled disc:
        Tutte + SLIM).
    repair_iterations : int
        SLIM iterations of the repair (from the mean-value Tutte start the default brings the
        conformal median close to LSCM's on the donors measured: BENCHMARKS.md, "uv: donors with
        holes").

    Returns
    -------
    UVResult
        Vertices no face uses (a donor cropped by deleting faces) get the UV of their nearest
        used vertex and are counted in :attr:`UVResult.n_unreferenced`.

    Raises
    ------
    InputError
        A mesh no unwrapper takes (``"donor with no UV-able surface: ..."``: duplicate faces,
        non-manifold edges or vertices, inconsistent winding), an unknown method, or a solver
        failure.
    """
    from ..mesh import validate_mesh

    if method not in METHODS:
        raise InputError(name, f"unknown UV method {method!r}; expected one of {METHODS}")
    V, F = validate_mesh(V, F, name=name)
    n = len(V)
    used = np.unique(F)
    if len(used) == n:
        return _unwrap_used(V, F, method, name, repair, repair_iterations)
    # the solvers cannot place a vertex without faces: lay out the used part, then give the others
    # their nearest used vertex's UV (in 3D), which no texel or model UV reads
    from scipy.spatial import cKDTree

    old_to_new = np.full(n, -1, dtype=np.int64)
    old_to_new[used] = np.arange(len(used))
    r = _unwrap_used(V[used], old_to_new[F], method, name, repair, repair_iterations)
    unused = np.flatnonzero(old_to_new < 0)
    near = cKDTree(V[used]).query(V[unused])[1]
    if r.method == "lscm":
        uv = np.zeros((n, 2))
        uv[used] = r.uv
        uv[unused] = r.uv[near]
        faces, vmap = F, np.arange(n, dtype=np.int64)
    else:  # split vertices: the unused ones are appended as extra UV vertices
        first = np.full(len(used), -1, dtype=np.int64)
        first[r.vertex_map[::-1]] = np.arange(len(r.vertex_map))[::-1]
        uv = np.concatenate([r.uv, r.uv[first[near]]])
        faces, vmap = r.faces, np.concatenate([used[r.vertex_map], unused])
    n_used = len(used)
    ff = np.where(r.fill_faces < n_used, used[np.minimum(r.fill_faces, n_used - 1)], r.fill_faces - n_used + n)
    return dataclasses.replace(r, uv=uv, faces=faces, vertex_map=vmap, holes=tuple(used[h] for h in r.holes),
                               fill_faces=ff, n_unreferenced=len(unused))


def _unwrap_used(V, F, method, name, repair, repair_iterations) -> UVResult:
    """:func:`unwrap_disc` of a mesh whose every vertex is used by a face."""
    topo = donor_topology(V, F, name=name)
    fallback = ""
    if method == "lscm" and not topo.disc_after_fill:
        fallback = f"not a disc even with its holes filled: {topo.reason_not_disc}"
        method = "xatlas"
    if method == "lscm":
        uv, fill_uv, fill_faces, n_fill_flipped, solver, reason, cert = _flatten(V, F, topo, repair,
                                                                                         repair_iterations)
        faces, vmap, chart = F, np.arange(len(V), dtype=np.int64), np.zeros(len(F), dtype=np.int64)
        holes, perims = topo.holes, topo.perimeters_mm[1:]
    else:
        uv, faces, vmap, chart = xatlas_charts(V, F)
        uv = normalise(uv)
        fill_uv, fill_faces, n_fill_flipped, solver, reason, holes, perims = (np.zeros((0, 2)), np.zeros((0, 3)), 0,
                                                                              "xatlas", "", (), ())
        cert = certificate(uv, faces)
    n_flipped, n_cross, cover = cert
    return UVResult(uv=uv, faces=faces, vertex_map=vmap, chart=chart, method=method, n_flipped=n_flipped,
                    n_boundary_intersections=n_cross, max_covering=cover, distortion=distortion_stats(V, uv, F, faces),
                    solver=solver, holes=holes, hole_perimeters_mm=perims, fill_uv=fill_uv, fill_faces=fill_faces,
                    n_fill_flipped=n_fill_flipped, fallback_reason=fallback, repair_reason=reason)
