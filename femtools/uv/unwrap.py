"""UV unwrapping of the donor disc (paper II-B, UV unwrapping [11]: Levy et al., LSCM, 2002).

The donor (BFM) is a topological disc, so one least-squares conformal map lays it out in the
plane without cuts: :func:`unwrap_disc` with ``method="lscm"`` (libigl) pins two boundary
vertices far apart and solves for the rest. ``method="xatlas"`` is the alternative chart
packer; it may cut the mesh into charts and so *split* vertices, which changes the vertex set:
its result carries ``vertex_map`` (split vertex -> original vertex) and ``faces`` (the split
faces, same order as the input faces).

UV convention: ``uv[:, 0] = u`` to the right, ``uv[:, 1] = v`` up, both in [0, 1]; a texture
image's row 0 is ``v = 1`` (see :mod:`femtools.uv.bake`). UV triangles keep the 3D
orientation: counter-clockwise faces (seen from +z, outside) have positive signed UV area.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..arrays import readonly_copy
from ..errors import InputError

__all__ = ["UVResult", "unwrap_disc", "check_disc", "signed_uv_areas", "jacobian_singular_values",
           "distortion_stats", "boundary_self_intersections", "METHODS"]

METHODS = ("lscm", "xatlas")
#: UV margin kept around the layout inside [0, 1]^2 so dilation and bilinear lookups at the
#: border stay inside the image.
UV_PAD = 0.01


@dataclass(frozen=True, eq=False)
class UVResult:
    """A UV layout of a mesh and how good it is (arrays read-only).

    Attributes
    ----------
    uv : (k, 2) float64, in [0, 1]^2
        One row per (possibly split) vertex; ``k == n`` for LSCM.
    faces : (m, 3) int64
        Faces indexing ``uv`` (the input faces for LSCM; xatlas's split faces, same order).
    vertex_map : (k,) int64
        Original vertex of each UV vertex (identity for LSCM).
    chart : (m,) int64
        Chart of each face (all 0 for LSCM on a disc).
    method : str
    n_flipped : int
        Faces whose signed UV area is <= 0 (a bijective layout has none).
    n_boundary_intersections : int
        Pairs of crossing boundary edges of the layout; 0 with no flips means no overlaps.
    distortion : dict
        :func:`distortion_stats` (conformal ratio ``s1 / s2`` and area ratio quantiles).
    """

    uv: np.ndarray
    faces: np.ndarray
    vertex_map: np.ndarray
    chart: np.ndarray
    method: str
    n_flipped: int
    n_boundary_intersections: int
    distortion: dict = field(default_factory=dict)

    def __post_init__(self):
        for name, dt in (("uv", np.float64), ("faces", np.int64), ("vertex_map", np.int64), ("chart", np.int64)):
            object.__setattr__(self, name, readonly_copy(getattr(self, name), dt))

    @property
    def n_charts(self) -> int:
        return int(self.chart.max()) + 1 if self.chart.size else 0

    @property
    def splits_vertices(self) -> bool:
        """True when the layout has more UV vertices than the mesh has vertices (xatlas cuts)."""
        return len(self.uv) > len(np.unique(self.vertex_map))

    @property
    def bijective(self) -> bool:
        """No flipped triangle and no crossing boundary: the layout is one-to-one."""
        return self.n_flipped == 0 and self.n_boundary_intersections == 0

    def summary(self) -> dict:
        """JSON-ready description (for ``uv.json``)."""
        return {"method": self.method, "n_uv_vertices": len(self.uv), "n_faces": len(self.faces),
                "n_charts": self.n_charts, "splits_vertices": bool(self.splits_vertices),
                "n_flipped": self.n_flipped, "n_boundary_intersections": self.n_boundary_intersections,
                "bijective": bool(self.bijective), "distortion": self.distortion}


def check_disc(F: np.ndarray, n_vertices: int, *, name: str = "donor") -> np.ndarray:
    """Check a triangle mesh is a topological disc and return its ordered boundary loop.

    A disc is connected, edge- and vertex-manifold, has exactly one boundary loop and Euler
    characteristic 1.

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


def signed_uv_areas(uv: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(m,) float64``: signed area of each UV triangle (> 0 for counter-clockwise)."""
    uv = np.asarray(uv, dtype=np.float64)
    e1 = uv[F[:, 1]] - uv[F[:, 0]]
    e2 = uv[F[:, 2]] - uv[F[:, 0]]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def jacobian_singular_values(V: np.ndarray, uv: np.ndarray, F: np.ndarray, F_uv: np.ndarray | None = None):
    """Singular values ``s1 >= s2`` of each face's 3D -> UV Jacobian.

    Parameters
    ----------
    V : (n, 3) float64, mm
    uv : (k, 2) float64
    F : (m, 3) int64 into ``V``
    F_uv : (m, 3) int64 into ``uv``, optional (default ``F``)

    Returns
    -------
    s : (m, 2) float64, UV units per mm
        Degenerate 3D faces give NaN.
    """
    V = np.asarray(V, dtype=np.float64)
    F_uv = F if F_uv is None else F_uv
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    # an orthonormal frame in each triangle's plane: x along e1, y completing it
    l1 = np.linalg.norm(e1, axis=1)
    n = np.cross(e1, e2)
    area2 = np.linalg.norm(n, axis=1)
    ok = (l1 > 0) & (area2 > 0)
    x = np.where(ok[:, None], e1 / np.where(l1 > 0, l1, 1)[:, None], 0.0)
    y = np.cross(np.where(ok[:, None], n / np.where(area2 > 0, area2, 1)[:, None], 0.0), x)
    P = np.stack([np.stack([l1, np.zeros_like(l1)], 1), np.stack([(e2 * x).sum(1), (e2 * y).sum(1)], 1)], 2)
    q = np.asarray(uv, dtype=np.float64)
    Q = np.stack([q[F_uv[:, 1]] - q[F_uv[:, 0]], q[F_uv[:, 2]] - q[F_uv[:, 0]]], 2)  # (m, 2, 2) columns = edges
    det = P[:, 0, 0] * P[:, 1, 1] - P[:, 0, 1] * P[:, 1, 0]
    det = np.where(ok, det, 1.0)
    Pinv = np.stack([np.stack([P[:, 1, 1], -P[:, 0, 1]], 1), np.stack([-P[:, 1, 0], P[:, 0, 0]], 1)], 1) / det[:, None, None]
    J = Q @ Pinv
    s = np.linalg.svd(J, compute_uv=False)
    s[~ok] = np.nan
    return s


def distortion_stats(V, uv, F, F_uv=None) -> dict:
    """Angle and area distortion of a layout from the Jacobians' singular values.

    ``conformal`` is ``s1 / s2`` (1: angles kept); ``area`` is ``s1 * s2`` divided by the
    layout's total UV area over its total 3D area (1: area kept up to the global scale). Each
    has ``median``, ``p95``, ``p99``, ``max`` and the 3D-area-weighted ``mean``;
    ``uv_per_mm`` is the global scale (UV units per mm, i.e. texels per mm / texture size).
    """
    F = np.asarray(F, dtype=np.int64)
    F_uv = F if F_uv is None else np.asarray(F_uv, dtype=np.int64)
    s = jacobian_singular_values(V, uv, F, F_uv)
    V = np.asarray(V, dtype=np.float64)
    area3 = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    area_uv = np.abs(signed_uv_areas(uv, F_uv))
    scale2 = area_uv.sum() / area3.sum()
    ok = np.isfinite(s).all(1) & (s[:, 1] > 0)
    conformal = s[ok, 0] / s[ok, 1]
    area = s[ok, 0] * s[ok, 1] / scale2
    w = area3[ok] / area3[ok].sum()

    def q(x):
        return {"median": float(np.median(x)), "p95": float(np.quantile(x, 0.95)),
                "p99": float(np.quantile(x, 0.99)), "max": float(x.max()), "mean": float((w * x).sum())}

    return {"conformal": q(conformal), "area": q(area), "uv_per_mm": float(np.sqrt(scale2)),
            "n_degenerate": int((~ok).sum())}


def boundary_self_intersections(uv: np.ndarray, F: np.ndarray) -> int:
    """Number of pairs of non-adjacent boundary edges of a layout that cross.

    A layout of a disc with no flipped triangle is one-to-one exactly when its boundary is a
    simple polygon, so this plus the flip count certifies bijectivity without an O(m^2) test.
    """
    import igl

    uv = np.asarray(uv, dtype=np.float64)
    loops = igl.boundary_loop_all(np.ascontiguousarray(F, dtype=np.int64))
    if not loops:
        return 0
    E = np.concatenate([np.stack([lp, np.roll(lp, -1)], 1) for lp in map(np.asarray, loops)])
    p, r = uv[E[:, 0]], uv[E[:, 1]] - uv[E[:, 0]]
    chunk = max(16, int(2e6 // len(E)))  # bounds the (chunk, |E|) temporaries to ~16 MB each
    count = 0
    for s0 in range(0, len(E), chunk):
        sl = slice(s0, s0 + chunk)
        # segment i: p_i + t r_i, segment j: p_j + u r_j; cross where 0 < t, u < 1
        rxs = r[sl, None, 0] * r[None, :, 1] - r[sl, None, 1] * r[None, :, 0]
        d = p[None] - p[sl, None]
        t = (d[..., 0] * r[None, :, 1] - d[..., 1] * r[None, :, 0])
        u = (d[..., 0] * r[sl, None, 1] - d[..., 1] * r[sl, None, 0])
        par = np.abs(rxs) < 1e-300
        rxs = np.where(par, 1.0, rxs)
        t, u = t / rxs, u / rxs
        shared = (E[sl, None, :, None] == E[None, :, None, :]).any((2, 3))
        hit = (~par) & (~shared) & (t > 0) & (t < 1) & (u > 0) & (u < 1)
        count += int(hit.sum())
    return count // 2


def _normalise(uv: np.ndarray) -> np.ndarray:
    """Scale and translate into [UV_PAD, 1 - UV_PAD]^2 keeping the aspect ratio, centred."""
    lo, hi = uv.min(0), uv.max(0)
    ext = float((hi - lo).max())
    if not ext > 0:
        raise InputError("uv", "layout collapsed to a point")
    s = (1 - 2 * UV_PAD) / ext
    return (uv - (lo + hi) / 2) * s + 0.5


def _lscm(V, F, loop):
    import igl

    # pin two boundary vertices far apart (the farthest pair from an arbitrary start, twice)
    i0 = loop[int(np.argmax(((V[loop] - V[loop[0]]) ** 2).sum(1)))]
    i1 = loop[int(np.argmax(((V[loop] - V[i0]) ** 2).sum(1)))]
    dist = float(np.linalg.norm(V[i1] - V[i0]))
    uv, _ = igl.lscm(V, F, np.array([i0, i1], dtype=np.int64), np.array([[0.0, 0.0], [dist, 0.0]]))
    if not np.isfinite(uv).all():
        raise InputError("donor", "LSCM produced non-finite UVs (degenerate triangles?)")
    # LSCM's energy is orientation-aware but the pinned pair fixes only a similarity; a
    # mirror-image solution would turn every triangle over, so keep the majority positive
    if (signed_uv_areas(uv, F) < 0).sum() > len(F) / 2:
        uv[:, 0] = -uv[:, 0]
    return _upright(uv, V)


def _upright(uv, V):
    """Rotate the layout so the face stands upright (+x -> +u, +y -> +v) as seen from the front.

    The pinned pair leaves the rotation arbitrary; the best rotation onto the frontal (x, y)
    projection (orthogonal Procrustes with det = +1) makes texture maps readable like Fig. 4.
    """
    a = uv - uv.mean(0)
    b = V[:, :2] - V[:, :2].mean(0)
    U, _, Vt = np.linalg.svd(a.T @ b)
    R = U @ np.diag([1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return a @ R


def _xatlas(V, F):
    import igl
    import xatlas

    vmap, faces, uv = xatlas.parametrize(V.astype(np.float32), F.astype(np.uint32))
    faces = faces.astype(np.int64)
    vmap = vmap.astype(np.int64)
    if len(faces) != len(F) or not (vmap[faces] == F).all():
        # xatlas keeps the face order for a clean triangle mesh; the seam logic downstream relies on it
        raise InputError("donor", "xatlas reordered or dropped faces; use method='lscm'")
    _, chart = igl.facet_components(np.ascontiguousarray(faces))
    chart = np.asarray(chart, dtype=np.int64)
    uv = uv.astype(np.float64)
    # xatlas packs charts with (u, v) in a y-down image; a flip of v keeps CCW faces positive
    if (signed_uv_areas(uv, faces) < 0).sum() > len(faces) / 2:
        uv[:, 1] = -uv[:, 1]
    return uv, faces, vmap, chart


def unwrap_disc(V, F, *, method: Literal["lscm", "xatlas"] = "lscm", name: str = "donor") -> UVResult:
    """Lay out a disc-shaped mesh in the unit square (paper II-B, UV unwrapping).

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64, counter-clockwise
    method : {"lscm", "xatlas"}
        ``lscm``: one conformal chart, vertex order kept. ``xatlas``: packed charts, vertices
        on chart seams split (see :attr:`UVResult.vertex_map`).
    name : str
        File or array named in errors.

    Returns
    -------
    UVResult

    Raises
    ------
    InputError
        The mesh is not a disc ("donor with no UV-able disc ..."), or the solver failed.
    """
    from ..mesh import validate_mesh

    if method not in METHODS:
        raise InputError(name, f"unknown UV method {method!r}; expected one of {METHODS}")
    V, F = validate_mesh(V, F, name=name)
    loop = check_disc(F, len(V), name=name)
    if method == "lscm":
        uv = _lscm(V, F, loop)
        faces, vmap, chart = F, np.arange(len(V), dtype=np.int64), np.zeros(len(F), dtype=np.int64)
    else:
        uv, faces, vmap, chart = _xatlas(V, F)
    uv = _normalise(uv)
    n_flipped = int((signed_uv_areas(uv, faces) <= 0).sum())
    return UVResult(uv=uv, faces=faces, vertex_map=vmap, chart=chart, method=method, n_flipped=n_flipped,
                    # over all charts' boundaries: packed charts crossing each other overlap too
                    n_boundary_intersections=boundary_self_intersections(uv, faces),
                    distortion=distortion_stats(V, uv, F, faces))

