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

It sits in geometry, below both of its users: the fitter's contour term
(:class:`femtools.fitting.contours.ContourSelector`) and the synthetic frames' landmarks
(``femtools synth-frames``).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["GRAZING_COS", "grazing_cosines", "silhouette_vertices", "pad_lines", "pick", "pick_rows"]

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
