"""How good a UV layout is: the bijectivity certificate and the distortion (paper II-B, UV unwrapping).

A layout is one-to-one when (1) no triangle is flipped or collapsed, (2) no two boundary edges
cross and (3) no point next to a boundary is covered twice. (1) and (2) are
:func:`signed_uv_areas` and :func:`boundary_self_intersections`; (3) is
:func:`max_covering`, which also catches what (2) cannot see: a chart lying wholly inside
another, or a hole whose rim was turned inside out so that it winds the same way as the outer
rim. Together they certify any layout with holes or several charts, without an O(m^2) test.
"""

from __future__ import annotations

import numpy as np

__all__ = ["signed_uv_areas", "jacobian_singular_values", "distortion_stats", "boundary_self_intersections",
           "boundary_half_edges", "max_covering", "certificate", "crossing_counts"]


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


def boundary_half_edges(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boundary edges as the faces traverse them, and the face of each.

    Returns
    -------
    E : (b, 2) int64
        Directed edges ``a -> b`` of the faces that no other face has (either direction).
    face : (b,) int64
        The face each edge belongs to (the face lies to the left of ``a -> b`` in a
        counter-clockwise layout).
    """
    F = np.asarray(F, dtype=np.int64)
    half = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    face = np.tile(np.arange(len(F), dtype=np.int64), 3)
    n = int(F.max()) + 1 if F.size else 1
    # one integer per undirected edge: a 1-D unique is ~10x faster than unique rows at 100K faces
    code = np.minimum(half[:, 0], half[:, 1]) * n + np.maximum(half[:, 0], half[:, 1])
    _, inv, counts = np.unique(code, return_inverse=True, return_counts=True)
    single = counts[inv.reshape(-1)] == 1
    return half[single], face[single]


def certificate(uv: np.ndarray, F: np.ndarray) -> tuple[int, int, int]:
    """``(flipped or collapsed triangles, boundary crossings, max covering)``: one-to-one is ``(0, 0, 1)``."""
    E, face = boundary_half_edges(F)
    n_flipped = int((signed_uv_areas(uv, F) <= 0).sum())
    return n_flipped, boundary_self_intersections(uv, F, edges=E), max_covering(uv, F, edges=(E, face))


def boundary_self_intersections(uv: np.ndarray, F: np.ndarray, *, edges: np.ndarray | None = None) -> int:
    """Number of pairs of non-adjacent boundary edges of a layout that cross.

    Every boundary loop counts: the outer rim, the rims of holes (eyes, mouth) and, for a
    multi-chart layout, every chart's rim, so a hole crossing the outer rim or another hole
    is caught as well as a rim crossing itself. ``edges``: :func:`boundary_half_edges` of ``F``
    when already known.
    """
    E = boundary_half_edges(F)[0] if edges is None else edges
    return int(crossing_counts(uv, E).sum()) // 2


def crossing_counts(uv: np.ndarray, E: np.ndarray) -> np.ndarray:
    """``(b,) int64``: for each boundary edge of ``E (b, 2)``, how many non-adjacent boundary edges cross it."""
    uv = np.asarray(uv, dtype=np.float64)
    E = np.asarray(E, dtype=np.int64)
    out = np.zeros(len(E), dtype=np.int64)
    if not len(E):
        return out
    p, r = uv[E[:, 0]], uv[E[:, 1]] - uv[E[:, 0]]
    chunk = max(16, int(2e6 // len(E)))  # bounds the (chunk, |E|) temporaries to ~16 MB each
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
        out[sl] = hit.sum(1)
    return out


def max_covering(uv: np.ndarray, F: np.ndarray, *, edges: tuple | None = None) -> int:
    """Most layout triangles covering one point just inside any boundary loop.

    For a layout with no flipped triangle, the number of triangles covering a point is the
    winding number of the oriented boundary (all loops) around it, and that number is constant
    along the inner side of a loop when no boundary edges cross. A region covered twice is
    bounded by some loop, on whose inner side the count is then 2. So one probe per loop, just
    inside the face next to one of its edges, finds any overlap: 1 means one-to-one (given no
    flips and no crossings).

    Parameters
    ----------
    uv : (k, 2) float64
    F : (m, 3) int64
    edges : ``(E, face)`` of :func:`boundary_half_edges`, optional

    Returns
    -------
    int
        0 without boundary (a closed layout), else >= 1.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    uv = np.asarray(uv, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    E, face = boundary_half_edges(F) if edges is None else edges
    if not len(E):
        return 0
    # one boundary edge per loop (a loop is a connected piece of the boundary-edge graph)
    n = len(uv)
    graph = coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    _, idx = np.unique(label[E[:, 0]], return_index=True)
    mid = 0.5 * (uv[E[idx, 0]] + uv[E[idx, 1]])
    centroid = uv[F[face[idx]]].mean(1)
    probe = mid + 1e-4 * (centroid - mid)
    a, b = uv[E[:, 0]], uv[E[:, 1]]
    best = 0
    for s0 in range(0, len(probe), 64):
        p = probe[s0:s0 + 64, None, :]
        # Sunday's winding-number rule over the directed boundary edges
        left = (b[None, :, 0] - a[None, :, 0]) * (p[..., 1] - a[None, :, 1]) - \
               (p[..., 0] - a[None, :, 0]) * (b[None, :, 1] - a[None, :, 1])
        up = (a[None, :, 1] <= p[..., 1]) & (b[None, :, 1] > p[..., 1]) & (left > 0)
        down = (a[None, :, 1] > p[..., 1]) & (b[None, :, 1] <= p[..., 1]) & (left < 0)
        w = up.sum(1) - down.sum(1)
        best = max(best, int(np.abs(w).max()))
    return best
