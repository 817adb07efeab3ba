"""The silhouette rule: the vertex each of the 17 face-contour lines gives (paper II-C, III-A).

The 17 jaw-contour landmarks of a 2-D detector (iBUG 1-17) do not sit on fixed model vertices:
they follow the face's outline in the image, which moves over the surface as the head turns.
The semantics give, for each contour landmark, an ordered vertex polyline running from the face
front towards the back of the head (the ear, or the neck for the chin); fitting and
``femtools synth-frames`` take the landmark's 3-D point on that line by one rule,
:func:`silhouette_vertices`, so synthetic landmarks and the fitter's contour term agree.

The rule, for one line, with the vertex positions ``X`` and unit normals ``n`` in camera
coordinates (OpenCV axes, the camera centre at the origin)::

    view_i = X_i / |X_i|                 unit vector from the camera centre to vertex i
    d_i    = n_i . view_i                < 0 facing the camera, 0 grazing, > 0 facing away
    C      = {i on the line : visible_i and d_i <= grazing_cos}
    G      = {i in C : |d_i| <= grazing_cos}                       near-grazing candidates
    pick   = argmin_{i in G} |d_i|                   if G is not empty (the silhouette)
             the candidate of C farthest along the line           otherwise ("outermost")
             -1                                                   if C is empty

"Outermost" is defined along the line, not in the image: the candidate with the largest
position in the line's vertex order (front to back). It is the fallback for a line whose
visible part ends before the surface turns away, as on the side of the face turned towards the
camera, where the mesh (or the visible part of it) stops before the silhouette would be; the
last visible vertex is then the point nearest to where the outline would be. Because ``view``
is the ray to each vertex (not the optical axis), the rule is exact under perspective and for
any yaw: a line on the subject's right can only give a vertex of its own polyline, so left and
right are never exchanged.

Visibility should come from the renderer (:meth:`femtools.geometry.raycast.Renderer.visible_vertices`);
``d_i <= grazing_cos`` additionally drops vertices seen from behind through the open edge of a
face mesh (a ray that reaches the inside of the mask sees a vertex "visible" but facing away).

The other convention, :func:`frontal_contour_vertices`: a 3-D-annotated landmark set (ICT-FaceKit's
and BFM's landmark vertex lists, 300W-LP / AFLW2000-3D) puts each jaw point on one fixed vertex,
whatever the pose. femtools takes that vertex, per line, as the rule's pick on the model's mean
face seen from straight ahead (orthographically, along model -z): the vertex on the outline of a
frontal face, where those annotations place their jaw points. It is derived from the mesh each
time it is needed (deterministic: the same mesh gives the same vertices), not stored in the
semantics.

It sits in geometry, below both of its users: the fitter's contour term
(:class:`femtools.fitting.contours.ContourSelector`) and the synthetic frames' landmarks
(``femtools synth-frames``).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["GRAZING_COS", "grazing_cosines", "silhouette_vertices", "frontal_contour_vertices", "carry_line_vertices",
           "pyramid_fixed_contours",
           "pad_lines", "pick",
           "pick_rows"]

#: Default ``|n . view|`` below which a vertex counts as near-grazing (about 14.5 degrees from
#: the silhouette): wider than the angular step between neighbouring contour vertices of the
#: model meshes (5-10 degrees), so a line that crosses the silhouette always has a candidate.
GRAZING_COS = 0.25


def grazing_cosines(V_cam: np.ndarray, normals_cam: np.ndarray) -> np.ndarray:
    """``d_i = n_i . X_i / |X_i|`` per vertex (see the module docstring).

    Parameters
    ----------
    V_cam : (n, 3) float64, mm
        Vertices in camera coordinates (OpenCV axes).
    normals_cam : (n, 3) float64
        Unit vertex normals in the same axes.

    Returns
    -------
    (n,) float64
        In [-1, 1]; negative where the vertex faces the camera, 0 at the camera centre.
    """
    V = np.asarray(V_cam, dtype=np.float64)
    N = np.asarray(normals_cam, dtype=np.float64)
    length = np.sqrt(np.einsum("ij,ij->i", V, V))
    dots = np.einsum("ij,ij->i", N, V)
    return np.divide(dots, length, out=np.zeros_like(dots), where=length > 0)


def _check(V_cam, normals_cam, visible) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    V = np.asarray(V_cam, dtype=np.float64)
    N = np.asarray(normals_cam, dtype=np.float64)
    vis = np.asarray(visible)
    if V.ndim != 2 or V.shape[1] != 3:
        raise InputError("V_cam", f"expected (n, 3) vertices, got shape {V.shape}")
    if N.shape != V.shape:
        raise InputError("normals_cam", f"expected {V.shape} like the vertices, got {N.shape}")
    if vis.shape != (V.shape[0],) or vis.dtype != bool:
        raise InputError("visible", f"expected ({V.shape[0]},) bool, got shape {vis.shape} dtype {vis.dtype}")
    if not (np.isfinite(V).all() and np.isfinite(N).all()):
        raise InputError("V_cam", "vertices or normals contain NaN or infinite values")
    return V, N, vis


def silhouette_vertices(V_cam: np.ndarray, normals_cam: np.ndarray, visible: np.ndarray, contours,
                        *, grazing_cos: float = GRAZING_COS) -> np.ndarray:
    """The vertex each contour line contributes as its 2-D contour landmark.

    Parameters
    ----------
    V_cam : (n, 3) float64, mm
        Posed vertices in camera coordinates (OpenCV axes, camera centre at the origin).
    normals_cam : (n, 3) float64
        Unit vertex normals in camera axes (outward: ``n_z < 0`` facing the camera).
    visible : (n,) bool
        Per-vertex visibility (from the renderer).
    contours : sequence of (k_i,) int arrays
        The contour polylines (17 for the semantics' ``contours``), each ordered from the face
        front towards the back of the head.
    grazing_cos : float
        ``|n . view|`` up to which a vertex counts as near-grazing (0 < grazing_cos < 1).

    Returns
    -------
    (len(contours),) int64
        The picked vertex of each line (module docstring), -1 where the line has no visible
        candidate.

    Raises
    ------
    InputError
        Shapes that disagree, non-finite input, a contour index out of range.
    """
    V, N, vis = _check(V_cam, normals_cam, visible)
    if not 0.0 < float(grazing_cos) < 1.0:
        raise InputError("grazing_cos", f"must be in (0, 1), got {grazing_cos}")
    lines = []
    for k, line in enumerate(contours):
        idx = np.asarray(line)
        if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
            raise InputError(f"contours[{k}]", f"expected a 1-d integer vertex array, got {idx.dtype} {idx.shape}")
        idx = idx.astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= V.shape[0]):
            raise InputError(f"contours[{k}]", f"vertex index out of range for {V.shape[0]} vertices")
        lines.append(idx)
    return pick(grazing_cosines(V, N), vis, pad_lines(lines), float(grazing_cos))


def frontal_contour_vertices(V_model: np.ndarray, faces: np.ndarray, contours, *,
                             grazing_cos: float = GRAZING_COS) -> np.ndarray:
    """The fixed vertex of each contour line: the silhouette rule on ``V_model`` seen from the front.

    The view is orthographic along model -z (the camera far in front of the face, model +z
    towards it), so ``d_i = -n_z``; a line vertex is seen when a triangle around it faces the
    viewer and so does every vertex before it along the line (the visibility test of
    :class:`femtools.fitting.contours.ContourSelector` without a renderer: a mean face seen from
    the front hides nothing but what turns away).

    Parameters
    ----------
    V_model : (n, 3) float64, mm
        The mesh in model axes (+y up, +z towards the viewer): the model's mean shape.
    faces : (m, 3) int
        Its triangles (CCW outward); only those around the line vertices matter.
    contours : sequence of (k_i,) int arrays
        The contour polylines, each from the face front backwards.
    grazing_cos : float
        As :func:`silhouette_vertices`.

    Returns
    -------
    (len(contours),) int64
        One vertex per line (-1 for a line none of whose vertices faces the front).
    """
    V = np.asarray(V_model, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or not np.isfinite(V).all():
        raise InputError("V_model", f"expected finite (n, 3) vertices, got shape {V.shape}")
    if not 0.0 < float(grazing_cos) < 1.0:
        raise InputError("grazing_cos", f"must be in (0, 1), got {grazing_cos}")
    lines = [np.asarray(c, dtype=np.int64) for c in contours]
    for k, idx in enumerate(lines):
        if idx.ndim != 1 or (idx.size and (idx.min() < 0 or idx.max() >= len(V))):
            raise InputError(f"contours[{k}]", f"expected a 1-d array of vertex indices below {len(V)}")
    C = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])   # 2 area x the face normal
    N = np.zeros_like(V)
    np.add.at(N, F.ravel(), np.repeat(C, 3, axis=0))                 # area-weighted, as the renderer's
    facing = np.zeros(len(V), bool)
    facing[F[C[:, 2] > 0].ravel()] = True                           # a triangle around it faces +z
    length = np.linalg.norm(N, axis=1)
    d = -N[:, 2] / np.where(length > 0, length, 1.0)
    pad = pad_lines(lines)
    valid = pad >= 0
    idx = np.where(valid, pad, 0)
    run = np.cumprod(facing[idx] | ~valid, axis=1).astype(bool) & valid
    return pick_rows(d[idx], run, pad, float(grazing_cos))


def carry_line_vertices(V_full: np.ndarray, vertices_full: np.ndarray, level_to_full) -> np.ndarray:
    """The vertex of a coarser mesh (a pyramid level) nearest to each of the full mesh's ``vertices_full``.

    The frontal rule is applied on the full mesh only: on a flat stretch of the jaw its pick moves
    by 15-20 mm between a mesh and its decimation, and a decimated line's vertices lie up to 8 mm
    apart, so a level takes, for each line, its vertex nearest (on ``V_full``) to the full mesh's
    (it need not lie on the level's line; it is within half the level's vertex spacing).

    Parameters
    ----------
    V_full : (n_full, 3) float64, mm
        The full mesh (the model's mean shape).
    vertices_full : (k,) int
        A full-mesh vertex per line (-1: none).
    level_to_full : (n,) int
        The full vertex of each level vertex.

    Returns
    -------
    (k,) int64
        Level vertex indices (-1 where ``vertices_full`` is -1).
    """
    V = np.asarray(V_full, dtype=np.float64)
    l2f = np.asarray(level_to_full, dtype=np.int64)
    vf = np.asarray(vertices_full, dtype=np.int64).ravel()
    if vf.size and vf.max() >= len(V) or l2f.size == 0 or l2f.min() < 0 or l2f.max() >= len(V):
        raise InputError("level_to_full", f"vertex indices outside the full mesh's {len(V)}")
    out = np.full(vf.size, -1, dtype=np.int64)
    ok = vf >= 0
    if ok.any():
        # 17 queries: every distance at once costs less than building a KD-tree (open3d's or
        # scipy's, whose import alone would be most of a build load: tests/test_fitting_face_region.py)
        L, Q = V[l2f], V[vf[ok]]
        d2 = (Q * Q).sum(1)[:, None] - 2.0 * Q @ L.T + (L * L).sum(1)[None, :]
        out[ok] = np.argmin(d2, axis=1)
    return out


def pyramid_fixed_contours(V_full: np.ndarray, faces: np.ndarray, contours, level_maps: dict, *,
                           grazing_cos: float = GRAZING_COS) -> dict:
    """The fixed jaw vertex of each contour line on a full mesh and its pyramid levels.

    The full mesh's frontal vertex of each line (:func:`frontal_contour_vertices`), moved to the
    nearest vertex of the coarsest level, so that every level of a nested pyramid holds that very
    vertex (:func:`carry_line_vertices`): a fit that moves from level to level, and
    ``femtools synth-frames`` at any level, put a line's fixed point at the same place on the face.

    Parameters
    ----------
    V_full : (n, 3) float64, mm
        The full model's mean shape.
    faces : (m, 3) int
    contours : sequence of (k_i,) int arrays
        The full mesh's contour lines.
    level_maps : dict of str -> (n_l,) int
        Each level's ``level_to_full`` by name (empty: no pyramid).

    Returns
    -------
    dict
        ``"full"`` and each level's name -> ``(len(contours),) int64`` (that mesh's indices, -1 none).
    """
    V = np.asarray(V_full, dtype=np.float64)
    full = frontal_contour_vertices(V, faces, contours, grazing_cos=grazing_cos)
    maps = {str(k): np.asarray(m, np.int64) for k, m in level_maps.items()}
    if maps:
        coarsest = maps[min(maps, key=lambda k: len(maps[k]))]
        full = np.where(full >= 0, coarsest[np.maximum(carry_line_vertices(V, full, coarsest), 0)], -1)
    return {"full": full, **{k: carry_line_vertices(V, full, m) for k, m in maps.items()}}


def pad_lines(lines) -> np.ndarray:
    """``(len(lines), longest)`` int64 of the lines' indices, -1 after each line's end."""
    width = max((len(x) for x in lines), default=0)
    pad = np.full((len(lines), max(width, 1)), -1, dtype=np.int64)
    for k, idx in enumerate(lines):
        pad[k, :len(idx)] = idx
    return pad


def pick(d: np.ndarray, vis: np.ndarray, pad: np.ndarray, grazing_cos: float) -> np.ndarray:
    """The rule of the module docstring on checked input: ``d`` and ``vis`` per vertex, ``pad`` the
    lines as :func:`pad_lines` indices into them; the one implementation :func:`silhouette_vertices`
    and :class:`ContourSelector` share (all lines at once)."""
    valid = pad >= 0
    idx = np.where(valid, pad, 0)
    return pick_rows(d[idx], valid & vis[idx], pad, grazing_cos)


def pick_rows(dk: np.ndarray, visk: np.ndarray, pad: np.ndarray, grazing_cos: float) -> np.ndarray:
    """:func:`pick` on the lines' gathered ``d`` and visibility, ``pad``-shaped."""
    cand = visk & (dk <= grazing_cos)
    near = cand & (np.abs(dk) <= grazing_cos)
    w = pad.shape[1]
    # ties go to the vertex farther along the line: the reversed argmin takes the last minimum
    last_min = w - 1 - np.argmin(np.where(near, np.abs(dk), np.inf)[:, ::-1], axis=1)
    outermost = w - 1 - np.argmax(cand[:, ::-1], axis=1)  # the last candidate along the line
    pos = np.where(near.any(axis=1), last_min, outermost)
    return np.where(cand.any(axis=1), pad[np.arange(len(pad)), pos], -1)
