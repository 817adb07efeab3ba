"""Semantics of the synthetic template, generated from its parametric coordinates (paper II-C).

The synthetic face (:mod:`femtools.synth.head`) places its features at fixed canonical
coordinates, so the semantics follow from the same numbers:

* **49 inner landmarks**: canonical (x, y) targets on the brows, nose, eyes and lips of the mean
  face (:data:`INNER49_CANONICAL`); each is the nearest forward-facing template vertex, eyelid
  and inner-lip points restricted to the boundary loop of their opening (the opening has no
  vertices, so the lid margin *is* that loop). One optimal assignment
  (:func:`scipy.optimize.linear_sum_assignment`) keeps the 49 vertices distinct.
* **upper face**: vertices above a line under the nose base, rising at the sides in front of
  the ears so the jaw (ramus and masseter) is left out; the mouth and chin lie below it.
* **17 contour lines**: for each iBUG jaw point, ear to chin to ear, a vertex path along mesh
  edges from an anchor on the cheek front to one behind the silhouette: horizontal on the
  cheeks, running under the chin towards the neck at the chin. Anchors lie on two rounded
  curves in the (azimuth, elevation) parameter plane; the path follows the straight segment
  between them there (snapped samples joined by Dijkstra shortest paths on the edge graph).
"""

from __future__ import annotations

import numpy as np

from .schema import INNER49, INNER49_NAMES, Semantics

__all__ = ["INNER49_CANONICAL", "UPPER_FACE_FRONT_Y", "UPPER_FACE_SIDE_Y", "contour_anchors",
           "synthetic_semantics", "upper_face_mask"]

def _inner49_targets() -> dict[str, tuple[float, float]]:
    from ..synth.head import EYE_X, EYE_Y, MOUTH_HALF_WIDTH, MOUTH_Y
    from ..synth.semantics import EYE_HALF_AXES, MOUTH_HALF_HEIGHT

    a, b = EYE_HALF_AXES
    ex, ey = a * np.cos(np.radians(60)), b * np.sin(np.radians(60))
    t: dict[str, tuple[float, float]] = {}
    # brows: outer to inner, arching over the eye (brow ridge at y ~ 20 + 0.06 |x|)
    for side, s in (("right", -1.0), ("left", 1.0)):
        for nm, x, y in (("outer", 47.0, 15.5), ("outer_mid", 41.0, 19.5), ("mid", 34.0, 21.5),
                         ("inner_mid", 27.0, 21.0), ("inner", 20.0, 19.0)):
            t[f"{side}_brow_{nm}"] = (s * x, y)
        t[f"{side}_eye_outer"] = (s * (EYE_X + a), EYE_Y)
        t[f"{side}_eye_inner"] = (s * (EYE_X - a), EYE_Y)
        t[f"{side}_eye_upper_outer"] = (s * (EYE_X + ex), EYE_Y + ey)
        t[f"{side}_eye_upper_inner"] = (s * (EYE_X - ex), EYE_Y + ey)
        t[f"{side}_eye_lower_outer"] = (s * (EYE_X + ex), EYE_Y - ey)
        t[f"{side}_eye_lower_inner"] = (s * (EYE_X - ex), EYE_Y - ey)
    # nose: bridge from between the eyes to the tip, base along the nostrils
    for nm, y in (("nose_bridge_top", EYE_Y), ("nose_bridge_upper", -8.5), ("nose_bridge_lower", -19.0),
                  ("nose_tip", -29.0)):
        t[nm] = (0.0, y)
    for nm, x, y in (("nose_base_right_outer", -11.0, -35.0), ("nose_base_right", -5.5, -37.0),
                     ("subnasale", 0.0, -38.5), ("nose_base_left", 5.5, -37.0),
                     ("nose_base_left_outer", 11.0, -35.0)):
        t[nm] = (x, y)
    m, w = MOUTH_Y, MOUTH_HALF_WIDTH
    for nm, x, y in (("mouth_right_corner", -(w + 1.0), m), ("upper_lip_right_outer", -15.0, m + 4.5),
                     ("upper_lip_right_peak", -5.5, m + 7.5), ("upper_lip_top", 0.0, m + 6.5),
                     ("upper_lip_left_peak", 5.5, m + 7.5), ("upper_lip_left_outer", 15.0, m + 4.5),
                     ("mouth_left_corner", w + 1.0, m), ("lower_lip_left_outer", 16.0, m - 5.5),
                     ("lower_lip_left", 7.0, m - 8.5), ("lower_lip_bottom", 0.0, m - 9.0),
                     ("lower_lip_right", -7.0, m - 8.5), ("lower_lip_right_outer", -16.0, m - 5.5)):
        t[nm] = (x, y)
    h = MOUTH_HALF_HEIGHT * np.sqrt(1.0 - (10.0 / w) ** 2)
    for nm, x, y in (("upper_lip_inner_right", -10.0, m + h), ("upper_lip_inner", 0.0, m + MOUTH_HALF_HEIGHT),
                     ("upper_lip_inner_left", 10.0, m + h), ("lower_lip_inner_left", 10.0, m - h),
                     ("lower_lip_inner", 0.0, m - MOUTH_HALF_HEIGHT), ("lower_lip_inner_right", -10.0, m - h)):
        t[nm] = (x, y)
    return t


#: Canonical (x, y) mm of the 49 inner landmarks on the mean synthetic face (+x: subject's left).
#: Eyelid points are the opening's ellipse at +-60 deg from the corners; the lips follow the
#: vermilion bumps of ``head.feature_radius`` (upper lip top MOUTH_Y + 7, lower bottom - 9).
INNER49_CANONICAL: dict[str, tuple[float, float]] = _inner49_targets()
#: Upper-face cut (canonical y, mm): under the nose base at the front ...
UPPER_FACE_FRONT_Y = -42.0
#: ... rising to this height in front of and behind the ears, which leaves out the jaw.
UPPER_FACE_SIDE_Y = -22.0
#: Azimuths (deg) over which the cut rises from the front to the side height.
_CUT_THETA = (45.0, 80.0)
#: Contour anchor curves in the (azimuth, elevation) plane, degrees: centre elevation, inner
#: (cheek front) and outer (behind the silhouette) half-axes, and the outer curve's superellipse
#: exponent (squarer, so the jaw-angle lines also reach behind the silhouette).
_CONTOUR_PHI0 = 12.0
_CONTOUR_INNER = (40.0, 39.0)
_CONTOUR_OUTER = (88.0, 74.0, 3.0)
#: Canonical z above which a vertex faces forward (as in ``synth.semantics``).
_FRONT_Z = 20.0


def upper_face_mask(C: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Whether each vertex is in the upper face, ``(n,) bool``.

    Parameters
    ----------
    C : (n, 3) float64, mm
        Canonical coordinates.
    theta : (n,) float64, radians
        Azimuth of each vertex.
    """
    a = np.abs(np.degrees(theta))
    t = np.clip((a - _CUT_THETA[0]) / (_CUT_THETA[1] - _CUT_THETA[0]), 0.0, 1.0)
    t = t * t * (3.0 - 2.0 * t)
    cut = UPPER_FACE_FRONT_Y + (UPPER_FACE_SIDE_Y - UPPER_FACE_FRONT_Y) * t
    return C[:, 1] > cut


def contour_anchors() -> tuple[np.ndarray, np.ndarray]:
    """Inner and outer anchor parameters of the 17 contours, each ``(17, 2)`` (theta, phi) deg.

    Contour k sits at angle ``psi = -90 + 11.25 k`` deg (subject's right ear, chin, left ear) on
    an ellipse (inner) and a superellipse (outer) about (0, ``_CONTOUR_PHI0``).
    """
    psi = np.radians(np.linspace(-90.0, 90.0, 17))
    s, c = np.sin(psi), np.cos(psi)
    a_in, b_in = _CONTOUR_INNER
    a_out, b_out, p = _CONTOUR_OUTER
    inner = np.column_stack([a_in * s, _CONTOUR_PHI0 - b_in * c])
    e = 2.0 / p
    outer = np.column_stack([a_out * np.sign(s) * np.abs(s) ** e, _CONTOUR_PHI0 - b_out * np.abs(c) ** e])
    return inner, outer


def _hole_loops(F: np.ndarray, C: np.ndarray) -> dict[str, np.ndarray]:
    """Boundary-loop vertices of the right eye, left eye and mouth openings."""
    import igl

    from ..synth.head import EYE_X, EYE_Y, MOUTH_Y

    centres = {"right_eye": (-EYE_X, EYE_Y), "left_eye": (EYE_X, EYE_Y), "mouth": (0.0, MOUTH_Y)}
    out: dict[str, np.ndarray] = {}
    for loop in igl.boundary_loop_all(np.ascontiguousarray(F, dtype=np.int64)):
        loop = np.asarray(loop, dtype=np.int64)
        m = C[loop].mean(axis=0)
        for key, (x, y) in centres.items():
            if m[2] > _FRONT_Z and np.hypot(m[0] - x, m[1] - y) < 8.0:
                out[key] = loop
    missing = sorted(set(centres) - set(out))
    if missing:
        raise ValueError(f"template has no boundary loop for the {', '.join(missing)} opening(s)")
    return out


def _landmarks(C: np.ndarray, F: np.ndarray, used: np.ndarray) -> np.ndarray:
    from scipy.optimize import linear_sum_assignment

    loops = _hole_loops(F, C)
    n = len(C)
    on = {k: np.zeros(n, dtype=bool) for k in loops}
    for k, loop in loops.items():
        on[k][loop] = True
    front = used & (C[:, 2] > _FRONT_Z)
    cost = np.empty((len(INNER49), n))
    for i, (name, _group, _ib) in enumerate(INNER49):
        x, y = INNER49_CANONICAL[name]
        allowed = front.copy()
        if "_eye_" in name:
            allowed &= on["right_eye" if name.startswith("right") else "left_eye"]
        elif "_inner" in name and "lip" in name:
            allowed &= on["mouth"]
        elif name.startswith(("upper_lip", "lower_lip")):
            allowed &= ~on["mouth"]
        d2 = (C[:, 0] - x) ** 2 + (C[:, 1] - y) ** 2
        # forbidden vertices cost more than any allowed one, so they are never chosen
        cost[i] = np.where(allowed, d2, 1e12)
    rows, cols = linear_sum_assignment(cost)
    if np.any(cost[rows, cols] >= 1e12):
        bad = INNER49_NAMES[int(rows[np.argmax(cost[rows, cols])])]
        raise ValueError(f"no template vertex available for landmark {bad!r}")
    out = np.empty(len(INNER49), dtype=np.int64)
    out[rows] = cols
    return out


def _contours(theta_deg, phi_deg, C, F, used, samples: int = 200) -> tuple:
    from scipy.spatial import cKDTree

    from .paths import connect_path, edge_graph

    graph = edge_graph(F, len(C), C)
    inner, outer = contour_anchors()
    idx = np.flatnonzero(used)
    # azimuth distances shrink with cos(elevation) on the sphere of directions
    def plane(th, ph):
        return np.column_stack([th * np.cos(np.radians(ph)), ph])

    tree = cKDTree(plane(theta_deg[idx], phi_deg[idx]))
    out = []
    for a, b in zip(inner, outer):
        # Dense samples of the straight anchor-to-anchor segment in the parameter plane, snapped
        # to vertices and joined along edges. One Dijkstra path between the two anchors would
        # be shorter but wanders: on a grid whose quads are split along one diagonal, shortest
        # paths bend differently on the two sides of the face.
        t = np.linspace(0.0, 1.0, samples)[:, None]
        p = (1 - t) * a + t * b
        _d, j = tree.query(plane(p[:, 0], p[:, 1]), k=1)
        out.append(connect_path(graph, idx[j]))
    return tuple(out)


def synthetic_semantics(template, F=None, *, segments: bool = True, mesh: str = "synthetic template") -> Semantics:
    """Semantics of the synthetic FaceWarehouse-layout template.

    Parameters
    ----------
    template : femtools.synth.template.Template
        From :func:`femtools.synth.template.build_template`.
    F : (m, 3) int64, optional
        The triangles the contours must follow (the model bundle's ``faces``; a triangulation of
        the template quads). Default: ``template.triangles()``.
    segments : bool
        Attach the synthetic BFM-style segments (:func:`femtools.synth.semantics.segment_labels`)
        as binary labels; the ``semantics`` stage replaces them with the transferred segments
        when a transfer directory is given.
    mesh : str
        Recorded in the document.

    Returns
    -------
    Semantics
        ``source="synthetic"``.
    """
    from ..synth.semantics import SEGMENT_NAMES, segment_labels

    C = np.asarray(template.canonical, dtype=np.float64)
    F = template.triangles() if F is None else np.asarray(F, dtype=np.int64)
    n = len(C)
    used = np.zeros(n, dtype=bool)
    used[F.ravel()] = True
    theta_deg, phi_deg = np.degrees(template.theta), np.degrees(template.phi)
    upper = np.flatnonzero(upper_face_mask(C, template.theta) & used)
    kw = {}
    if segments:
        kw = dict(segment_names=SEGMENT_NAMES, segment_labels=segment_labels(C))
    return Semantics(
        n_vertices=n, upper_face=upper, landmarks=_landmarks(C, F, used),
        contours=_contours(theta_deg, phi_deg, C, F, used), source="synthetic", mesh=mesh,
        provenance={"generator": "femtools.semantics.synthetic", "template_vertices": n,
                    "upper_face_cut_y_mm": [UPPER_FACE_FRONT_Y, UPPER_FACE_SIDE_Y],
                    "segments": "synthetic binary" if segments else None},
        **kw,
    )
