"""The flattening solvers behind :func:`femtools.uv.unwrap.unwrap_disc`.

- :func:`lscm`: least-squares conformal map of a disc (libigl; Levy et al. 2002, the paper's [11]),
  two rim vertices pinned far apart. Fast and near-conformal, but not guaranteed one-to-one.
- :func:`tutte`: Tutte's embedding of a disc with mean-value weights, rim on a circle: one-to-one
  (Floater 2003). The start of :func:`slim_conformal`.
- :func:`slim_conformal`: libigl's SLIM (Rabinovich et al. 2017) on a conformal (AMIPS-type)
  energy, which is infinite on a flipped triangle, so started from a flip-free layout it stays
  flip-free while it removes Tutte's distortion.
- :func:`repair_locally`: the repair when LSCM folds a few triangles over (ICT mouth corners):
  Tutte + SLIM on a patch around them, the rest of the LSCM layout kept; the whole disc
  (Tutte + SLIM) only when no patch works. SLIM over a whole 100K-face donor costs seconds per
  iteration and needs several from the Tutte start, a patch a fraction of that (BENCHMARKS.md,
  "uv: donors with holes").
- :func:`xatlas_charts`: xatlas's chart packer, for meshes that are no disc at all.

All return raw layouts (arbitrary scale and rotation); :func:`upright` and :func:`normalise` fix
them. Orientation: counter-clockwise faces get positive signed UV area.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .quality import signed_uv_areas

__all__ = ["lscm", "tutte", "mean_value_weights", "slim_conformal", "repair_locally", "xatlas_charts", "upright",
           "normalise", "UV_PAD"]

#: UV margin kept around the layout inside [0, 1]^2 so dilation and bilinear lookups at the
#: border stay inside the image.
UV_PAD = 0.01


def _keep_orientation(uv: np.ndarray, F: np.ndarray, axis: int = 0) -> np.ndarray:
    # the solvers fix a layout only up to a mirror image, which would turn every triangle over
    if (signed_uv_areas(uv, F) < 0).sum() > len(F) / 2:
        uv = uv.copy()
        uv[:, axis] = -uv[:, axis]
    return uv


def lscm(V: np.ndarray, F: np.ndarray, rim: np.ndarray) -> np.ndarray:
    """``(n, 2)`` LSCM layout of the disc ``(V, F)`` whose outer rim is ``rim``.

    Raises
    ------
    InputError
        Non-finite UVs (degenerate triangles).
    """
    import igl

    # pin two rim vertices far apart (the farthest pair from an arbitrary start, twice)
    i0 = rim[int(np.argmax(((V[rim] - V[rim[0]]) ** 2).sum(1)))]
    i1 = rim[int(np.argmax(((V[rim] - V[i0]) ** 2).sum(1)))]
    dist = float(np.linalg.norm(V[i1] - V[i0]))
    uv, _ = igl.lscm(V, F, np.array([i0, i1], dtype=np.int64), np.array([[0.0, 0.0], [dist, 0.0]]))
    if not np.isfinite(uv).all():
        raise InputError("donor", "LSCM produced non-finite UVs (degenerate triangles?)")
    return _keep_orientation(uv, F)


def mean_value_weights(V: np.ndarray, F: np.ndarray):
    """``(n, n)`` CSR matrix of Floater's mean-value weights ``w_ij = (tan(a/2) + tan(b/2)) / |x_j - x_i|``.

    ``a``, ``b`` are the angles at ``i`` of the two triangles on edge ``ij``. They are positive on
    any triangulation (cotangent weights are not), so Tutte's one-to-one guarantee holds, and they
    reproduce planar meshes, so the embedding starts much nearer conformal than uniform weights
    (on the filled ICT face: BENCHMARKS.md, "uv: donors with holes").
    """
    import igl
    import scipy.sparse as sp

    V = np.asarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    ang = igl.internal_angles(V, F)
    rows, cols, w = [], [], []
    for j in range(3):
        i = F[:, j]
        t = np.tan(ang[:, j] / 2)
        for k in (F[:, (j + 1) % 3], F[:, (j + 2) % 3]):
            rows.append(i)
            cols.append(k)
            w.append(t / np.maximum(np.linalg.norm(V[k] - V[i], axis=1), 1e-300))
    n = len(V)
    return sp.csr_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))


def tutte(V: np.ndarray, F: np.ndarray, rim: np.ndarray, rim_uv: np.ndarray | None = None) -> np.ndarray:
    """``(n, 2)`` Tutte embedding with mean-value weights (:func:`mean_value_weights`).

    The rim goes on the unit circle by arc length (or to ``rim_uv``), every other vertex to the
    weighted average of its neighbours: one sparse solve. With a convex rim the result is one-to-one
    (Floater 2003). Hand-written because libigl's ``harmonic`` uses cotangent weights, which are
    negative on obtuse triangles and lose the guarantee: it flipped 56 triangles of the filled ICT
    face where these weights flip none.
    """
    import igl
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    W = mean_value_weights(V, F)
    n = W.shape[0]
    L = (sp.diags(np.asarray(W.sum(1)).ravel()) - W).tocsr()
    rim = np.asarray(rim, dtype=np.int64)
    inner = np.setdiff1d(np.arange(n), rim)
    uv = np.zeros((n, 2))
    uv[rim] = igl.map_vertices_to_circle(np.asarray(V, dtype=np.float64), rim) if rim_uv is None else rim_uv
    if len(inner):
        rhs = -(L[inner][:, rim] @ uv[rim])
        uv[inner] = np.asarray(spsolve(L[inner][:, inner].tocsc(), rhs)).reshape(-1, 2)
    return uv if rim_uv is not None else _keep_orientation(uv, F)


def slim_conformal(V: np.ndarray, F: np.ndarray, uv0: np.ndarray, iterations: int = 5, *, fixed=None,
                   fixed_uv=None) -> np.ndarray:
    """``(n, 2)``: SLIM iterations on the conformal energy from the flip-free layout ``uv0``.

    The rim is free unless ``fixed`` vertices are held at ``fixed_uv`` (libigl's soft constraints
    with a weight that makes them hard in practice). libigl's conformal energy returns NaN when
    triangles are already exactly conformal (seen on a filled cylinder); the exponential conformal
    energy is tried next, and the start itself is returned when both fail (it is flip-free).
    """
    import igl

    b = np.zeros(0, dtype=np.int64) if fixed is None else np.asarray(fixed, dtype=np.int64)
    bc = np.zeros((0, 2)) if fixed is None else np.ascontiguousarray(fixed_uv, dtype=np.float64)
    for energy in (igl.CONFORMAL, igl.EXP_CONFORMAL):
        data = igl.slim_precompute(np.asarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64),
                                   np.ascontiguousarray(uv0, dtype=np.float64), energy, b, bc, 1e10 if len(b) else 0.0)
        uv = np.asarray(igl.slim_solve(data, int(iterations)), dtype=np.float64)
        if np.isfinite(uv).all():
            return uv
    return np.array(uv0, dtype=np.float64, copy=True)


def repair_locally(V: np.ndarray, F: np.ndarray, uv: np.ndarray, bad_faces: np.ndarray, *, groups=None,
                   rings=(6, 12, 24, 48), iterations: int = 5, held=None):
    """Re-lay the neighbourhood of folded triangles, keeping the rest of a layout as it is.

    For growing ring counts: the faces within that many vertex rings of ``bad_faces`` form a patch;
    its boundary vertices stay where they are and its inside is re-embedded (mean-value Tutte with
    that boundary, then SLIM with the boundary held). A patch boundary is not convex, so Tutte's
    guarantee does not hold here and the result is checked: the first patch whose triangles all
    come out positive is taken.

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64
        A disc (holes filled).
    uv : (n, 2) float64
        The layout to repair (rows for vertices the patch never reaches may be anything finite).
    bad_faces : (k,) int64
    groups : (m,) int64, optional
        Faces of one group (a hole's fill fan) join a patch together (-1: no group), so a fill
        centre is never on a patch boundary.
    held : (h,) int64, optional
        Vertices never moved (the disc's rim: inside a patch it would have no neighbours on
        one side to hold it).
    rings : tuple of int
    iterations : int
        SLIM iterations inside the patch.

    Returns
    -------
    (n, 2) float64 or None
        The repaired layout, or None when no patch short of the whole mesh worked.
    """
    import scipy.sparse as sp

    F = np.asarray(F, dtype=np.int64)
    n, m = len(V), len(F)
    VF = sp.csr_matrix((np.ones(3 * m), (F.ravel(), np.repeat(np.arange(m), 3))), shape=(n, m))
    groups = np.full(m, -1, dtype=np.int64) if groups is None else np.asarray(groups, dtype=np.int64)
    region = np.zeros(m, dtype=bool)
    region[np.asarray(bad_faces, dtype=np.int64)] = True
    done = 0
    for k in rings:
        for _ in range(k - done):
            verts = np.zeros(n, dtype=bool)
            verts[F[region].ravel()] = True
            region = np.asarray(VF.T @ verts.astype(np.float64)).ravel() > 0
            region |= np.isin(groups, np.unique(groups[region & (groups >= 0)]))
        done = k
        if region.all():
            return None
        inside = np.zeros(n, dtype=bool)
        inside[F[region].ravel()] = True
        outside = np.zeros(n, dtype=bool)
        outside[F[~region].ravel()] = True
        keep = inside & outside  # the patch's boundary: held in place
        if held is not None:
            h = np.asarray(held, dtype=np.int64)
            keep[h] |= inside[h]
        verts = np.flatnonzero(inside)
        local = np.full(n, -1, dtype=np.int64)
        local[verts] = np.arange(len(verts))
        Fp = local[F[region]]
        rim = local[np.flatnonzero(keep)]
        try:
            uv0 = tutte(V[verts], Fp, rim, rim_uv=uv[keep])
        except (ValueError, RuntimeError):
            continue
        if not np.isfinite(uv0).all() or (signed_uv_areas(uv0, Fp) <= 0).any():
            continue
        patch = slim_conformal(V[verts], Fp, uv0, iterations, fixed=rim, fixed_uv=uv[keep])
        if (signed_uv_areas(patch, Fp) <= 0).any():
            continue
        out = np.array(uv, dtype=np.float64, copy=True)
        out[verts] = patch
        out[keep] = uv[keep]
        return out
    return None


def xatlas_charts(V: np.ndarray, F: np.ndarray, *, padding_px: int = 0, resolution: int = 0):
    """xatlas charts: ``(uv (k, 2), faces (m, 3), vertex_map (k,), chart (m,))``; faces in input order.

    ``padding_px``, ``resolution``: xatlas's packing padding (texels between charts) and atlas
    resolution (0: its default, from the texel density)."""
    import igl
    import xatlas

    if padding_px or resolution:
        atlas = xatlas.Atlas()
        atlas.add_mesh(np.ascontiguousarray(V, dtype=np.float32), np.ascontiguousarray(F, dtype=np.uint32))
        pack = xatlas.PackOptions()
        pack.padding, pack.resolution = int(padding_px), int(resolution)
        atlas.generate(pack_options=pack)
        vmap, faces, uv = atlas.get_mesh(0)
        # uvs come normalised by the atlas's width and height: back to one scale for u and v
        uv = uv * (np.array([atlas.width, atlas.height], dtype=np.float64) / max(atlas.width, atlas.height, 1))
    else:
        vmap, faces, uv = xatlas.parametrize(V.astype(np.float32), F.astype(np.uint32))
    faces = faces.astype(np.int64)
    vmap = vmap.astype(np.int64)
    if len(faces) != len(F) or not (vmap[faces] == F).all():
        # xatlas keeps the face order for a clean triangle mesh; the seam logic downstream relies on it
        raise InputError("donor", "xatlas reordered or dropped faces; use method='lscm'")
    _, chart = igl.facet_components(np.ascontiguousarray(faces))
    chart = np.asarray(chart, dtype=np.int64)
    # xatlas packs charts with (u, v) in a y-down image; a flip of v keeps CCW faces positive
    uv = _keep_orientation(uv.astype(np.float64), faces, axis=1)
    # ... but it may also lay single charts out mirrored (seen on an octahedron: 4 of 8 faces):
    # mirror those about their own box centre, which keeps them inside their packed rectangle
    area = signed_uv_areas(uv, faces)
    neg = np.bincount(chart, weights=(area < 0).astype(float), minlength=chart.max() + 1)
    tot = np.bincount(chart, minlength=chart.max() + 1)
    for c in np.flatnonzero(neg > tot / 2):
        vs = np.unique(faces[chart == c])
        lo, hi = uv[vs, 0].min(), uv[vs, 0].max()
        uv[vs, 0] = lo + hi - uv[vs, 0]
    return uv, faces, vmap, chart


def upright(uv: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Rotate the layout so the face stands upright (+x -> +u, +y -> +v) as seen from the front.

    The pinned pair leaves the rotation arbitrary; the best rotation onto the frontal (x, y)
    projection (orthogonal Procrustes with det = +1) makes texture maps readable like Fig. 4.
    """
    a = uv - uv.mean(0)
    b = V[:, :2] - V[:, :2].mean(0)
    U, _, Vt = np.linalg.svd(a.T @ b)
    R = U @ np.diag([1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return a @ R


def normalise(uv: np.ndarray) -> np.ndarray:
    """Scale and translate into [UV_PAD, 1 - UV_PAD]^2 keeping the aspect ratio, centred."""
    lo, hi = uv.min(0), uv.max(0)
    ext = float((hi - lo).max())
    if not ext > 0:
        raise InputError("uv", "layout collapsed to a point")
    s = (1 - 2 * UV_PAD) / ext
    return (uv - (lo + hi) / 2) * s + 0.5
