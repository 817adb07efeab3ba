"""The procedural head surface: a radius function over directions from a head-centred point.

A point of the surface is given by two parameters, the azimuth ``theta`` (radians, 0 at the
front, positive towards +x, the subject's left) and the elevation ``phi`` (radians, positive
up), measured at :data:`CENTER`. The surface is star-shaped about that point:

    P(theta, phi) = CENTER + R(theta, phi) * d(theta, phi),
    d = (cos phi sin theta, sin phi, cos phi cos theta).

``R`` is a smooth base (front, side and back profile curves blended by a superellipse in the
horizontal direction) plus feature bumps (brows, eye sockets, nose, lips, chin, cheeks, ears)
written in *canonical face coordinates*: the (x, y, z) of the featureless mean base surface at
the same parameters. Because features live in parameter space, any sampling of the parameter
domain (the FaceWarehouse-layout grid, the BFM-layout donor scatter) is the same face, which is
what makes the two synthetic datasets registrable.

All lengths are millimetres in model axes (+y up, +z towards the viewer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "CENTER",
    "FaceParams",
    "MEAN_FACE",
    "PHI_RANGE_DEG",
    "THETA_MAX_DEG",
    "canonical_coords",
    "direction",
    "domain_limits",
    "face_surface",
]

#: Head-centred origin of the star-shaped parametrisation, mm (about mouth height, behind the face).
CENTER = np.array([0.0, -30.0, -10.0])
#: Half-range of the azimuth covered by the FaceWarehouse-like mask (behind the ears), degrees.
THETA_MAX_DEG = 102.0
#: Elevation range (front neck to top of forehead), degrees; the sides are trimmed by
#: :func:`domain_limits`.
PHI_RANGE_DEG = (-70.0, 60.0)

# Profile curves (elevation deg, radius mm) at the front (theta = 0), side (90 deg) and back
# (180 deg), read off a generic adult head of 152 mm width and 230 mm chin-to-crown height.
_FRONT = np.array([
    (-75.0, 134.0), (-71.6, 126.5), (-63.7, 117.0), (-52.9, 112.0), (-41.6, 116.0),
    (-32.6, 111.0), (-25.1, 106.0), (-16.7, 103.5), (-5.6, 102.5), (8.5, 101.0),
    (19.7, 103.0), (28.3, 114.0), (40.4, 129.5), (52.6, 143.0), (65.1, 153.0), (77.3, 158.9),
])
_SIDE = np.array([
    (-75.0, 150.0), (-66.6, 130.8), (-59.0, 105.0), (-48.3, 87.1), (-31.2, 77.2),
    (-7.9, 72.7), (21.5, 81.7), (42.6, 103.3), (57.5, 130.4), (69.2, 155.0), (79.7, 167.7),
])
_BACK = np.column_stack([_SIDE[:, 0], _SIDE[:, 1] * 1.12])


def _profile(table: np.ndarray, phi_deg: np.ndarray) -> np.ndarray:
    from scipy.interpolate import PchipInterpolator  # monotone: no overshoot between knots

    return PchipInterpolator(table[:, 0], table[:, 1], extrapolate=True)(phi_deg)


def direction(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Unit ray directions ``(n, 3)`` for parameters ``theta, phi`` (radians)."""
    c = np.cos(phi)
    return np.stack([c * np.sin(theta), np.sin(phi), c * np.cos(theta)], axis=-1)


def base_radius(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Featureless head radius ``(n,)`` mm: profiles blended by a horizontal superellipse."""
    phi_deg = np.degrees(phi)
    rf, rs, rb = (_profile(t, phi_deg) for t in (_FRONT, _SIDE, _BACK))
    ct, st = np.cos(theta), np.abs(np.sin(theta))
    r_fb = np.where(ct >= 0, rf, rb)
    # a flatter forehead and a rounder jaw: the exponent grows with elevation
    p = 2.0 + 0.5 * np.clip((phi_deg - 5.0) / 40.0, 0.0, 1.0)
    return ((np.abs(ct) / r_fb) ** p + (st / rs) ** p) ** (-1.0 / p)


def canonical_coords(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Canonical face coordinates ``(n, 3)`` mm: the featureless mean base surface point.

    Features, holes, landmarks and segments are all placed in these coordinates, so they are
    tied to parameter space and not to a particular mesh.
    """
    theta = np.asarray(theta, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    return CENTER + base_radius(theta, phi)[..., None] * direction(theta, phi)


def domain_limits(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest elevation (radians) of the face mask at azimuth ``theta``.

    The lower edge rises towards the sides (the neck is covered at the front only), like the
    FaceWarehouse mask.
    """
    t = np.degrees(np.asarray(theta, dtype=np.float64)) / THETA_MAX_DEG
    return np.radians(PHI_RANGE_DEG[0] + 14.0 * t**2), np.radians(PHI_RANGE_DEG[1] - 4.0 * t**2)


@dataclass(frozen=True)
class FaceParams:
    """Shape parameters of one face, mm unless stated; defaults are the mean face.

    Identities (:mod:`femtools.synth.identity`) are made by replacing fields.
    """

    width: float = 1.0  #: x scale about CENTER
    length: float = 1.0  #: y scale about CENTER
    depth: float = 1.0  #: z scale about CENTER
    jaw_width: float = 1.0  #: extra x scale of the lower face
    eye_x: float = 33.0  #: eye centre distance from the midline
    eye_socket: float = 10.0  #: depth of the eye sockets
    brow: float = 5.0  #: brow ridge height
    nose_tip_y: float = -30.0  #: nose tip height
    nose_width: float = 1.0  #: scale of the nose width and alae spacing
    nose_height: float = 19.0  #: nose tip projection
    nose_bridge: float = 3.0  #: extra height of the upper bridge
    cheekbone: float = 5.0  #: zygomatic prominence
    cheek: float = 3.0  #: cheek fullness
    lips: float = 1.0  #: lip fullness (scale of lip bumps)
    mouth_width: float = 1.0  #: scale of the mouth width (a lateral warp)
    chin: float = 5.0  #: chin prominence
    chin_y: float = -95.0  #: chin height
    forehead: float = 0.0  #: forehead slope: z shift of the upper forehead
    ear: float = 1.0  #: ear size
    residual: tuple = ()  #: coefficients of the smooth residual field (mm), see identity.py


MEAN_FACE = FaceParams()

#: Eye opening centre (distance from the midline, height), mouth line height and half width in
#: canonical coordinates, mm. Identities move them with warps, never in parameter space.
EYE_X = 33.0
EYE_Y = 2.0
MOUTH_Y = -59.0
MOUTH_HALF_WIDTH = 25.0


def _g(u: np.ndarray) -> np.ndarray:
    return np.exp(-0.5 * u * u)


def _bump(X, Y, x0, y0, sx, sy):
    return _g((X - x0) / sx) * _g((Y - y0) / sy)


def _smoothstep(x, a, b):
    t = np.clip((x - a) / (b - a), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def feature_radius(C: np.ndarray, fp: FaceParams) -> np.ndarray:
    """Radial feature displacement ``(n,)`` mm at canonical coordinates ``C (n, 3)``."""
    X, Y, Z = C[..., 0], C[..., 1], C[..., 2]
    front = _smoothstep(Z, 10.0, 45.0)  # face features only where the surface faces forward
    ax = np.abs(X)
    r = np.zeros_like(X)

    # forehead, brows, temples
    r += fp.brow * np.exp(-((ax - 8.0) / 42.0) ** 4) * _g((Y - (20.0 + 0.06 * ax)) / 6.5)
    r += 1.5 * _bump(X, Y, 0.0, 14.0, 8.0, 6.0)
    r += -3.0 * _bump(ax, Y, 62.0, 28.0, 10.0, 14.0)

    # eye sockets with the eyeball (lids) bulging inside them
    ex = EYE_X
    r += -fp.eye_socket * _bump(ax, Y, ex, EYE_Y + 1.0, 16.0, 11.0)
    r += 6.5 * _bump(ax, Y, ex, EYE_Y, 11.0, 7.5)
    r += 1.2 * _bump(ax, Y, ex + 1.0, EYE_Y + 8.5, 11.0, 2.2)  # upper lid fold
    ru = np.hypot((ax - ex) / 13.0, (Y - EYE_Y) / 5.0)
    r += -1.6 * np.exp(-(((ru - 1.0) / 0.35) ** 2)) * (ru < 1.6)  # lids tuck in at the opening

    # nose: a ridge from the root to the tip, widening downwards, with tip, alae and nostrils
    y_root, y_tip = EYE_Y + 6.0, fp.nose_tip_y
    t = np.clip((y_root - Y) / (y_root - y_tip), 0.0, 1.0)
    w = (6.0 + 5.0 * t) * fp.nose_width
    prof = np.where(Y > y_tip, t**0.85, np.exp(-(((Y - y_tip) / 6.0) ** 2)))
    prof = prof * np.where(Y > y_root, np.exp(-(((Y - y_root) / 8.0) ** 2)), 1.0)
    bridge = fp.nose_bridge * np.sin(np.pi * t) * (Y > y_tip)
    r += (fp.nose_height * prof + bridge) * np.exp(-np.abs(X / w) ** 2.2)
    r += 3.5 * _bump(X, Y, 0.0, y_tip + 1.0, 6.0 * fp.nose_width, 5.0)
    r += 4.5 * _bump(ax, Y, 12.5 * fp.nose_width, y_tip - 3.0, 4.5, 4.5)
    r += -2.5 * _bump(ax, Y, 6.5 * fp.nose_width, y_tip - 8.0, 3.0, 2.0)
    r += -1.2 * _bump(ax, Y, 17.5 * fp.nose_width, y_tip - 2.0, 2.5, 5.0)  # alar crease

    # cheeks and the nasolabial fold (a groove from the ala to beyond the mouth corner)
    r += fp.cheekbone * _bump(ax, Y, 48.0, -12.0, 13.0, 10.0)
    r += fp.cheek * _bump(ax, Y, 38.0, -38.0, 15.0, 13.0)
    s = np.clip((Y - (y_tip - 5.0)) / (MOUTH_Y - 12.0 - (y_tip - 5.0)), 0.0, 1.0)
    fold_x = 20.0 + 14.0 * s
    r += -1.0 * _g((ax - fold_x) / 4.0) * (Y < y_tip - 2.0) * (Y > MOUTH_Y - 14.0)

    # lips: philtrum, upper and lower vermilion, a parting line, corners, sulcus, chin
    L = fp.lips
    r += 3.0 * L * _bump(X, Y, 0.0, MOUTH_Y + 9.0, 17.0, 5.5)
    r += -1.2 * _bump(X, Y, 0.0, MOUTH_Y + 13.0, 2.5, 5.0)
    r += 0.8 * _bump(ax, Y, 5.0, MOUTH_Y + 12.0, 1.8, 5.0)
    lipx = np.exp(-(ax / 21.0) ** 4)
    r += 4.0 * L * lipx * _g((Y - (MOUTH_Y + 3.0)) / 2.6)
    r += 5.0 * L * np.exp(-(ax / 19.0) ** 4) * _g((Y - (MOUTH_Y - 5.0)) / 3.6)
    r += -4.0 * np.exp(-(ax / 24.0) ** 6) * _g((Y - MOUTH_Y) / 1.3)
    r += -2.5 * _bump(ax, Y, MOUTH_HALF_WIDTH, MOUTH_Y, 3.0, 3.0)
    r += -3.0 * _bump(X, Y, 0.0, MOUTH_Y - 15.0, 18.0, 4.0)
    r += fp.chin * _bump(X, Y, 0.0, fp.chin_y, 15.0, 10.0)
    r = r * front

    # ears: a raised plateau with a helix rim and a concha, on both sides
    side = _smoothstep(ax, 55.0, 68.0)
    k = fp.ear
    er = np.hypot((Z + 18.0) / (15.0 * k), (Y - 5.0) / (30.0 * k))
    ec = np.hypot((Z + 14.0) / (7.0 * k), (Y - 0.0) / (10.0 * k))
    ear = 13.0 * np.exp(-((er / 0.95) ** 6)) + 5.0 * np.exp(-(((er - 0.82) / 0.12) ** 2))
    ear += -6.0 * np.exp(-(ec**2)) - 2.0 * _bump(Z, Y, -20.0, 18.0, 5.0, 6.0)
    r += side * ear * (Z < 20.0)

    # forehead slope acts along z below
    return r


def face_surface(theta: np.ndarray, phi: np.ndarray, fp: FaceParams = MEAN_FACE,
                 residual: np.ndarray | None = None) -> np.ndarray:
    """Surface points ``(n, 3) float64`` mm of face ``fp`` at parameters ``theta, phi``.

    Parameters
    ----------
    theta, phi : (n,) float64, radians
    fp : FaceParams
    residual : (n,) float64, mm, optional
        Extra radial displacement (the identity's smooth random residual).
    """
    theta = np.asarray(theta, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    d = direction(theta, phi)
    C = CENTER + base_radius(theta, phi)[..., None] * d
    R = base_radius(theta, phi) + feature_radius(C, fp)
    if residual is not None:
        R = R + residual
    P = CENTER + R[..., None] * d
    X, Y = C[..., 0], C[..., 1]
    front = _smoothstep(C[..., 2], 10.0, 45.0)
    # lateral warps keep the holes attached to their features: eye spacing and mouth width move
    # the surface, not the features over a fixed surface
    eye_w = _g((np.abs(X) - EYE_X) / 14.0) * _g((Y - EYE_Y) / 14.0) * front
    P[..., 0] += np.sign(X) * (fp.eye_x - EYE_X) * eye_w
    mouth_w = np.exp(-(np.abs(X) / 34.0) ** 4) * _g((Y - MOUTH_Y) / 12.0) * front
    P[..., 0] += X * (fp.mouth_width - 1.0) * mouth_w
    P[..., 2] += fp.forehead * _smoothstep(Y, 25.0, 95.0) * front
    lower = _smoothstep(-Y, 20.0, 70.0)
    Q = P - CENTER
    Q[..., 0] *= fp.width * (1.0 + (fp.jaw_width - 1.0) * lower)
    Q[..., 1] *= fp.length
    Q[..., 2] *= fp.depth
    return CENTER + Q
