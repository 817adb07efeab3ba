"""The flattening solvers behind :func:`femtools.uv.unwrap.unwrap_disc`.

- :func:`lscm`: least-squares conformal map of a disc (libigl; Levy et al. 2002, the paper's [11]),
  two rim vertices pinned far apart. Fast and near-conformal, but not guaranteed one-to-one.
- :func:`tutte`: Tutte's barycentric embedding of a disc, rim on a circle: one-to-one by Tutte's
  theorem (Floater 2003 for triangulations). Used only as the start of :func:`slim_conformal`.
- :func:`slim_conformal`: libigl's SLIM (Rabinovich et al. 2017) on a conformal (AMIPS-type)
  energy, which is infinite on a flipped triangle, so started from a flip-free layout it stays
  flip-free while it removes Tutte's distortion. The repair when LSCM folds triangles over.
- :func:`xatlas_charts`: xatlas's chart packer, for meshes that are no disc at all.

All return raw layouts (arbitrary scale and rotation); :func:`upright` and :func:`normalise` fix
them. Orientation: counter-clockwise faces get positive signed UV area.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .quality import signed_uv_areas

__all__ = ["lscm", "tutte", "slim_conformal", "xatlas_charts", "upright", "normalise", "UV_PAD"]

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


def tutte(V: np.ndarray, F: np.ndarray, rim: np.ndarray) -> np.ndarray:
    """``(n, 2)`` Tutte embedding: rim on the unit circle by arc length, uniform weights inside.

    Hand-written (one sparse solve) because libigl's ``harmonic`` uses cotangent weights, which
    are negative on obtuse triangles and lose Tutte's guarantee: it flipped 56 triangles of the
    filled ICT face where uniform weights flip none.
    """
    import igl
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    A = igl.adjacency_matrix(np.ascontiguousarray(F)).astype(np.float64).tocsr()
    n = A.shape[0]
    L = (sp.diags(np.asarray(A.sum(1)).ravel()) - A).tocsr()
    rim = np.asarray(rim, dtype=np.int64)
    inner = np.setdiff1d(np.arange(n), rim)
    uv = np.zeros((n, 2))
    uv[rim] = igl.map_vertices_to_circle(np.asarray(V, dtype=np.float64), rim)
    if len(inner):
        rhs = -(L[inner][:, rim] @ uv[rim])
        uv[inner] = np.asarray(spsolve(L[inner][:, inner].tocsc(), rhs)).reshape(-1, 2)
    return _keep_orientation(uv, F)


def slim_conformal(V: np.ndarray, F: np.ndarray, uv0: np.ndarray, iterations: int = 20) -> np.ndarray:
    """``(n, 2)``: SLIM iterations on the conformal energy from the flip-free layout ``uv0`` (free rim)."""
    import igl

    data = igl.slim_precompute(np.asarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64),
                               np.ascontiguousarray(uv0, dtype=np.float64), igl.CONFORMAL,
                               np.zeros(0, dtype=np.int64), np.zeros((0, 2)), 0.0)
    uv = np.asarray(igl.slim_solve(data, int(iterations)), dtype=np.float64)
    if not np.isfinite(uv).all():
        raise InputError("donor", "SLIM produced non-finite UVs (degenerate triangles?)")
    return uv


def xatlas_charts(V: np.ndarray, F: np.ndarray):
    """xatlas charts: ``(uv (k, 2), faces (m, 3), vertex_map (k,), chart (m,))``; faces in input order."""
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
