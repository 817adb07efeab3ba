"""Facial semantics of the synthetic face, in canonical face coordinates (mm).

One rule places them on any sampling of the parameter domain: the eye and mouth openings are
ellipses, the 26 landmarks of the paper (Sec. II-B: 8 eyes, 4 nose, 6 mouth, 8 ears) are the
vertices nearest to fixed canonical points, and the 4 BFM segments are regions. The template
and the donor use the same functions, so their landmarks mark the same places.
"""

from __future__ import annotations

import numpy as np

from .head import EYE_X, EYE_Y, MOUTH_HALF_WIDTH, MOUTH_Y

__all__ = [
    "EYE_HALF_AXES",
    "MOUTH_HALF_HEIGHT",
    "LANDMARKS",
    "SEGMENT_NAMES",
    "hole_mask",
    "landmark_vertices",
    "segment_labels",
]

#: Half axes (x, y) of each eye opening, mm.
EYE_HALF_AXES = (12.5, 4.6)
#: Half height of the mouth opening (the lips part slightly), mm.
MOUTH_HALF_HEIGHT = 1.3

_EL, _ER = EYE_X, -EYE_X  # subject's left eye is at +x
_EA, _EB = EYE_HALF_AXES
_EAR_Z, _EAR_Y = -18.0, 5.0

#: The 26 landmarks: (name, group, side, canonical (x, y, z) or None for z).
#: ``side`` selects which sheet of the surface to search: "front" (faces +z) or the ear side.
LANDMARKS: tuple[tuple[str, str, str, tuple[float, float, float]], ...] = (
    ("right_eye_outer", "eyes", "front", (_ER - _EA, EYE_Y, 0.0)),
    ("right_eye_inner", "eyes", "front", (_ER + _EA, EYE_Y, 0.0)),
    ("right_eye_upper", "eyes", "front", (_ER, EYE_Y + _EB, 0.0)),
    ("right_eye_lower", "eyes", "front", (_ER, EYE_Y - _EB, 0.0)),
    ("left_eye_inner", "eyes", "front", (_EL - _EA, EYE_Y, 0.0)),
    ("left_eye_outer", "eyes", "front", (_EL + _EA, EYE_Y, 0.0)),
    ("left_eye_upper", "eyes", "front", (_EL, EYE_Y + _EB, 0.0)),
    ("left_eye_lower", "eyes", "front", (_EL, EYE_Y - _EB, 0.0)),
    ("nose_root", "nose", "front", (0.0, EYE_Y + 6.0, 0.0)),
    ("nose_tip", "nose", "front", (0.0, -29.0, 0.0)),
    ("nose_right_ala", "nose", "front", (-17.0, -34.0, 0.0)),
    ("nose_left_ala", "nose", "front", (17.0, -34.0, 0.0)),
    ("mouth_right_corner", "mouth", "front", (-MOUTH_HALF_WIDTH, MOUTH_Y, 0.0)),
    ("mouth_left_corner", "mouth", "front", (MOUTH_HALF_WIDTH, MOUTH_Y, 0.0)),
    ("upper_lip_top", "mouth", "front", (0.0, MOUTH_Y + 7.0, 0.0)),
    ("upper_lip_inner", "mouth", "front", (0.0, MOUTH_Y + MOUTH_HALF_HEIGHT, 0.0)),
    ("lower_lip_inner", "mouth", "front", (0.0, MOUTH_Y - MOUTH_HALF_HEIGHT, 0.0)),
    ("lower_lip_bottom", "mouth", "front", (0.0, MOUTH_Y - 9.0, 0.0)),
    ("right_ear_top", "ears", "right", (0.0, _EAR_Y + 27.0, _EAR_Z - 2.0)),
    ("right_ear_bottom", "ears", "right", (0.0, _EAR_Y - 27.0, _EAR_Z + 2.0)),
    ("right_ear_front", "ears", "right", (0.0, _EAR_Y - 4.0, _EAR_Z + 13.0)),
    ("right_ear_back", "ears", "right", (0.0, _EAR_Y + 4.0, _EAR_Z - 13.0)),
    ("left_ear_top", "ears", "left", (0.0, _EAR_Y + 27.0, _EAR_Z - 2.0)),
    ("left_ear_bottom", "ears", "left", (0.0, _EAR_Y - 27.0, _EAR_Z + 2.0)),
    ("left_ear_front", "ears", "left", (0.0, _EAR_Y - 4.0, _EAR_Z + 13.0)),
    ("left_ear_back", "ears", "left", (0.0, _EAR_Y + 4.0, _EAR_Z - 13.0)),
)

#: Segment names by label, in the order the paper lists BFM's segmentation (Sec. I).
SEGMENT_NAMES = ("eyes", "nose", "mouth", "rest")


def _eye_radius(C: np.ndarray) -> np.ndarray:
    """Elliptic radius of the nearer eye opening (1 on the boundary), ``(n,)``."""
    return np.hypot((np.abs(C[:, 0]) - EYE_X) / _EA, (C[:, 1] - EYE_Y) / _EB)


def _mouth_radius(C: np.ndarray) -> np.ndarray:
    return np.hypot(C[:, 0] / MOUTH_HALF_WIDTH, (C[:, 1] - MOUTH_Y) / MOUTH_HALF_HEIGHT)


def hole_mask(C: np.ndarray) -> np.ndarray:
    """Whether canonical points ``C (n, 3)`` lie inside an eye or the mouth opening (front only)."""
    front = C[:, 2] > 20.0
    return front & ((_eye_radius(C) < 1.0) | (_mouth_radius(C) < 1.0))


def segment_labels(C: np.ndarray) -> np.ndarray:
    """BFM-style segment label ``(n,) int8`` (index into :data:`SEGMENT_NAMES`) of each point."""
    X, Y, Z = C[:, 0], C[:, 1], C[:, 2]
    front = Z > 20.0
    lab = np.full(len(C), 3, dtype=np.int8)
    eyes = np.hypot((np.abs(X) - EYE_X) / 21.0, (Y - EYE_Y - 2.0) / 13.0) < 1.0
    nose = (np.abs(X) < 11.0 + 0.45 * np.clip(EYE_Y - Y, 0.0, None)) & (Y < EYE_Y + 10.0) & (Y > -41.0)
    mouth = np.hypot(X / 33.0, (Y - MOUTH_Y + 1.0) / 15.0) < 1.0
    lab[front & mouth] = 2
    lab[front & nose & ~(front & eyes)] = 1
    lab[front & eyes] = 0
    return lab


def landmark_vertices(C: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
    """Vertex index ``(26,) int64`` of each landmark on a sampling with canonical coords ``C``.

    Front landmarks are the nearest vertex in (x, y) among forward-facing points; ear
    landmarks the nearest in (y, z) on that side. ``keep`` (bool ``(n,)``) excludes vertices
    (e.g. inside the holes) from the search.
    """
    keep = np.ones(len(C), dtype=bool) if keep is None else np.asarray(keep, dtype=bool)
    out = np.empty(len(LANDMARKS), dtype=np.int64)
    for i, (name, _group, side, (x, y, z)) in enumerate(LANDMARKS):
        if side == "front":
            ok = keep & (C[:, 2] > 20.0)
            d2 = (C[:, 0] - x) ** 2 + (C[:, 1] - y) ** 2
        else:
            sign = 1.0 if side == "left" else -1.0
            ok = keep & (sign * C[:, 0] > 50.0)
            d2 = (C[:, 1] - y) ** 2 + (C[:, 2] - z) ** 2
        d2 = np.where(ok, d2, np.inf)
        out[i] = int(np.argmin(d2))
    return out
