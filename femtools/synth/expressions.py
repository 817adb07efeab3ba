"""47 expressions (0 neutral, 1..46 blendshapes like FaceWarehouse's), applied per identity.

An expression is a list of actions (a jaw rotation, localised displacements, eyelid motion,
motion along the surface normal). Every action is evaluated in the identity's own frame: the
anchors are that identity's landmark positions, the radii and displacements scale with its
face size, the jaw turns about its own pivot and normal motion follows its own normals. The
offset field of an expression therefore differs between identities, and the tensor is
genuinely bilinear-ish rather than neutral + a shared offset (tested).

Left/right (``_L``/``_R``) are the subject's: left is +x.
"""

from __future__ import annotations

import numpy as np

from .head import EYE_X, EYE_Y, MOUTH_Y
from .semantics import EYE_HALF_AXES, LANDMARKS
from .template import Template

__all__ = ["EXPRESSION_NAMES", "ExpressionRig"]

_LM = {name: i for i, (name, *_rest) in enumerate(LANDMARKS)}

# (name, actions). Displacements in mm for a face of mean size, radii (x, y, z) in mm.
# ("move", anchor, radii, (dx, dy, dz), mask) / ("jaw", radians) / ("jaw_shift", (dx,dy,dz))
# ("toward", anchor, radii, fraction, mask) / ("normal", anchor, radii, mm)
# ("lid", side, closure) / ("lowlid", side, raise)
_EXPRESSIONS: tuple = (
    ("neutral", ()),
    ("jaw_open", (("jaw", 0.2),)),
    ("mouth_stretch", (("move", "mouth_left_corner", (12, 12, 14), (5, -2, -1), None),
                       ("move", "mouth_right_corner", (12, 12, 14), (-5, -2, -1), None),
                       ("jaw", 0.05))),
    ("smile_L", (("move", "mouth_left_corner", (12, 11, 14), (5, 5.5, -3.5), None),
                 ("move", "cheek_L", (16, 12, 16), (1, 3, 1.5), None), ("lowlid", "L", 0.25))),
    ("smile_R", (("move", "mouth_right_corner", (12, 11, 14), (-5, 5.5, -3.5), None),
                 ("move", "cheek_R", (16, 12, 16), (-1, 3, 1.5), None), ("lowlid", "R", 0.25))),
    ("frown_L", (("move", "mouth_left_corner", (11, 11, 14), (1, -5.5, -0.5), None),)),
    ("frown_R", (("move", "mouth_right_corner", (11, 11, 14), (-1, -5.5, -0.5), None),)),
    ("dimple_L", (("move", "mouth_left_corner", (9, 9, 12), (2, 0, -4), None),)),
    ("dimple_R", (("move", "mouth_right_corner", (9, 9, 12), (-2, 0, -4), None),)),
    ("pucker", (("toward", "mouth_center", (26, 14, 20), 0.3, None),
                ("move", "mouth_center", (20, 12, 18), (0, 0, 7), None))),
    ("funnel", (("toward", "mouth_center", (26, 14, 20), 0.2, None),
                ("move", "mouth_center", (20, 12, 18), (0, 0, 6), None),
                ("move", "mouth_center", (18, 9, 16), (0, 3, 0), "upper_lip"),
                ("move", "mouth_center", (18, 9, 16), (0, -3.5, 0), "lower_lip"))),
    ("lip_press", (("move", "mouth_center", (20, 7, 14), (0, -1.2, -2), "upper_lip"),
                   ("move", "mouth_center", (20, 7, 14), (0, 1.5, -2), "lower_lip"))),
    ("upper_lip_raise_L", (("move", "upper_lip_L", (10, 9, 12), (0.5, 5, 0.5), "upper_lip"),)),
    ("upper_lip_raise_R", (("move", "upper_lip_R", (10, 9, 12), (-0.5, 5, 0.5), "upper_lip"),)),
    ("lower_lip_depress_L", (("move", "lower_lip_L", (10, 10, 12), (0.5, -5, 0.5), "lower_lip"),)),
    ("lower_lip_depress_R", (("move", "lower_lip_R", (10, 10, 12), (-0.5, -5, 0.5), "lower_lip"),)),
    ("mouth_left", (("move", "mouth_center", (26, 16, 22), (8, 0, -1), None),)),
    ("mouth_right", (("move", "mouth_center", (26, 16, 22), (-8, 0, -1), None),)),
    ("cheek_puff", (("normal", "cheek_puff_L", (17, 17, 20), 7.0),
                    ("normal", "cheek_puff_R", (17, 17, 20), 7.0))),
    ("cheek_squint_L", (("move", "cheek_L", (15, 12, 16), (0, 4, 1), None), ("lowlid", "L", 0.45))),
    ("cheek_squint_R", (("move", "cheek_R", (15, 12, 16), (0, 4, 1), None), ("lowlid", "R", 0.45))),
    ("brow_inner_up_L", (("move", "brow_inner_L", (12, 11, 14), (0, 7, 0.5), None),)),
    ("brow_inner_up_R", (("move", "brow_inner_R", (12, 11, 14), (0, 7, 0.5), None),)),
    ("brow_outer_up_L", (("move", "brow_outer_L", (13, 11, 14), (0, 7, 0), None),)),
    ("brow_outer_up_R", (("move", "brow_outer_R", (13, 11, 14), (0, 7, 0), None),)),
    ("brow_down_L", (("move", "brow_inner_L", (16, 10, 14), (-2, -5, 1), None),)),
    ("brow_down_R", (("move", "brow_inner_R", (16, 10, 14), (2, -5, 1), None),)),
    ("eye_blink_L", (("lid", "L", 0.92), ("lowlid", "L", 0.12))),
    ("eye_blink_R", (("lid", "R", 0.92), ("lowlid", "R", 0.12))),
    ("eye_squint_L", (("lid", "L", 0.15), ("lowlid", "L", 0.5))),
    ("eye_squint_R", (("lid", "R", 0.15), ("lowlid", "R", 0.5))),
    ("eye_wide_L", (("lid", "L", -0.3), ("move", "brow_outer_L", (16, 10, 14), (0, 2, 0), None))),
    ("eye_wide_R", (("lid", "R", -0.3), ("move", "brow_outer_R", (16, 10, 14), (0, 2, 0), None))),
    ("nose_sneer_L", (("move", "nose_left_ala", (8, 10, 10), (0.5, 4, 0.5), None),
                      ("move", "upper_lip_L", (10, 8, 10), (0, 2, 0), "upper_lip"))),
    ("nose_sneer_R", (("move", "nose_right_ala", (8, 10, 10), (-0.5, 4, 0.5), None),
                      ("move", "upper_lip_R", (10, 8, 10), (0, 2, 0), "upper_lip"))),
    ("chin_raise", (("move", "chin", (18, 14, 16), (0, 5, 2), None),
                    ("move", "mouth_center", (20, 9, 14), (0, 3, 2), "lower_lip"))),
    # A sideways jaw also drops and protrudes a little; without that, jaw_left would be exactly
    # -jaw_right and the expression mode would lose a rank.
    ("jaw_left", (("jaw_shift", (8, 0, 1.5)), ("jaw", 0.04))),
    ("jaw_right", (("jaw_shift", (-8, 0, 1.5)), ("jaw", 0.04))),
    ("jaw_forward", (("jaw_shift", (0, 0, 6)),)),
    ("lips_part", (("move", "mouth_center", (20, 8, 14), (0, 2, 0.5), "upper_lip"),
                   ("move", "mouth_center", (20, 8, 14), (0, -3, 0.5), "lower_lip"))),
    ("upper_lip_roll", (("move", "mouth_center", (20, 6, 12), (0, -1, -3), "upper_lip"),)),
    ("lower_lip_roll", (("move", "mouth_center", (20, 6, 12), (0, 1, -3), "lower_lip"),)),
    ("mouth_shrug_upper", (("move", "mouth_center", (22, 9, 14), (0, 3, 2), "upper_lip"),)),
    ("mouth_shrug_lower", (("move", "mouth_center", (22, 9, 14), (0, 2, 3), "lower_lip"),
                           ("move", "chin", (16, 12, 14), (0, 2, 1), None))),
    ("cheek_suck", (("normal", "cheek_puff_L", (13, 13, 16), -4.0),
                    ("normal", "cheek_puff_R", (13, 13, 16), -4.0))),
    ("jaw_open_wide", (("jaw", 0.34),
                       ("move", "mouth_left_corner", (12, 12, 14), (3, 0, -1), None),
                       ("move", "mouth_right_corner", (12, 12, 14), (-3, 0, -1), None))),
    ("smile_open", (("move", "mouth_left_corner", (12, 11, 14), (5, 5, -3), None),
                    ("move", "mouth_right_corner", (12, 11, 14), (-5, 5, -3), None),
                    ("jaw", 0.09))),
)

#: Expression names in tensor order (index 0 is neutral).
EXPRESSION_NAMES: tuple[str, ...] = tuple(name for name, _ in _EXPRESSIONS)
assert len(EXPRESSION_NAMES) == 47


def _smoothstep(x, a, b):
    t = np.clip((x - a) / (b - a), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


class ExpressionRig:
    """The topology-bound part of the expressions: fixed per-vertex fields of a template.

    Built once per template (which parts are upper lip or lower jaw, where the lid edges
    are); :meth:`apply` then poses any identities of that template.

    Parameters
    ----------
    template : Template
    """

    def __init__(self, template: Template):
        C = template.canonical
        X, Y = C[:, 0], C[:, 1]
        ax = np.abs(X)
        front = _smoothstep(C[:, 2], 10.0, 45.0)
        self.template = template
        # jaw: below a line from the mouth corners to below the ears; sharp at the lip parting
        # (the lower lip moves, the upper does not), soft over the cheeks and the neck
        t = np.clip((ax - 24.0) / 46.0, 0.0, 1.0)
        y_cut = MOUTH_Y + t * (-28.0 - MOUTH_Y)
        h = 0.5 + 9.0 * t
        jaw = (1.0 / (1.0 + np.exp(-(y_cut - Y) / h))) * _smoothstep(Y, -165.0, -120.0)
        # zero the far tail (< 1e-4, a few micrometres of motion) so the jaw has a compact
        # support and posing touches only the lower face
        self.jaw = np.where(jaw < 1e-4, 0.0, jaw)
        lip_band = np.exp(-((ax / 30.0) ** 4)) * front
        self.masks = {
            "upper_lip": lip_band * (Y > MOUTH_Y),
            "lower_lip": lip_band * (Y < MOUTH_Y),
        }
        # eyelids: how far each vertex moves when the lid closes fully (upper: the whole
        # opening height at its column; lower: its depth below the eye line), fading away
        # from the lid edge
        a, b = EYE_HALF_AXES
        self.upper_lid, self.lower_lid = {}, {}
        for side, sign in (("L", 1.0), ("R", -1.0)):
            u = (X * sign - EYE_X) / a
            edge = b * np.sqrt(np.clip(1.0 - u * u, 0.0, None))
            spread = np.exp(-np.clip(np.abs(u) - 1.0, 0.0, None) ** 2 / 0.08)
            on_side = (X * sign > 0) * front
            above = np.clip(Y - EYE_Y - edge, 0.0, None)
            below = np.clip(EYE_Y - edge - Y, 0.0, None)
            self.upper_lid[side] = 2.0 * edge * np.exp(-((above / 7.0) ** 2)) * spread * on_side * (Y > EYE_Y)
            self.lower_lid[side] = edge * np.exp(-((below / 5.0) ** 2)) * spread * on_side * (Y < EYE_Y)
        tri = template.triangles()
        self._tri = tri
        from scipy.sparse import csr_matrix

        n, m = template.n_vertices, len(tri)
        rows = tri.ravel()
        cols = np.repeat(np.arange(m), 3)
        self._v_of_f = csr_matrix((np.ones(3 * m), (rows, cols)), shape=(n, m))

    def frame(self, V0: np.ndarray) -> dict:
        """Anchors ``(I, 3)`` and size ``(I,)`` of identities ``V0 (I, n, 3)`` mm."""
        L = V0[:, self.template.landmarks]  # (I, 26, 3)
        g = lambda name: L[:, _LM[name]]  # noqa: E731
        eye_L = 0.25 * (g("left_eye_inner") + g("left_eye_outer") + g("left_eye_upper") + g("left_eye_lower"))
        eye_R = 0.25 * (g("right_eye_inner") + g("right_eye_outer") + g("right_eye_upper") + g("right_eye_lower"))
        mouth = 0.5 * (g("upper_lip_inner") + g("lower_lip_inner"))
        size = 0.5 * (np.linalg.norm(eye_L - eye_R, axis=1) / (2 * EYE_X)
                      + (g("nose_root")[:, 1] - mouth[:, 1]) / (EYE_Y + 6.0 - MOUTH_Y))
        s = size[:, None]
        up = np.array([0.0, 1.0, 0.0])
        fw = np.array([0.0, 0.0, 1.0])
        xL = np.array([1.0, 0.0, 0.0])
        a = {
            "mouth_center": mouth,
            "mouth_left_corner": g("mouth_left_corner"),
            "mouth_right_corner": g("mouth_right_corner"),
            "upper_lip_L": 0.5 * (g("upper_lip_top") + g("mouth_left_corner")),
            "upper_lip_R": 0.5 * (g("upper_lip_top") + g("mouth_right_corner")),
            "lower_lip_L": 0.5 * (g("lower_lip_bottom") + g("mouth_left_corner")),
            "lower_lip_R": 0.5 * (g("lower_lip_bottom") + g("mouth_right_corner")),
            "nose_left_ala": g("nose_left_ala"),
            "nose_right_ala": g("nose_right_ala"),
            "chin": g("lower_lip_bottom") - 28.0 * s * up,
            "cheek_L": g("left_eye_lower") - 17.0 * s * up + 4.0 * s * xL,
            "cheek_R": g("right_eye_lower") - 17.0 * s * up - 4.0 * s * xL,
            "cheek_puff_L": g("mouth_left_corner") + 13.0 * s * xL + 8.0 * s * up - 6.0 * s * fw,
            "cheek_puff_R": g("mouth_right_corner") - 13.0 * s * xL + 8.0 * s * up - 6.0 * s * fw,
            "brow_inner_L": g("left_eye_inner") + 14.0 * s * up + 3.0 * s * xL,
            "brow_inner_R": g("right_eye_inner") + 14.0 * s * up - 3.0 * s * xL,
            "brow_outer_L": g("left_eye_outer") + 13.0 * s * up - 3.0 * s * xL,
            "brow_outer_R": g("right_eye_outer") + 13.0 * s * up + 3.0 * s * xL,
        }
        # the jaw turns about the temporomandibular joints, just in front of the ear canals
        tmj = 0.5 * (g("left_ear_front") + g("right_ear_front"))
        a["jaw_pivot"] = tmj + s * np.array([0.0, -2.0, 4.0])
        eye_h = {"L": (g("left_eye_upper")[:, 1] - g("left_eye_lower")[:, 1]) / (2 * EYE_HALF_AXES[1]),
                 "R": (g("right_eye_upper")[:, 1] - g("right_eye_lower")[:, 1]) / (2 * EYE_HALF_AXES[1])}
        return {"anchors": a, "size": size, "eye_height": eye_h}

    def normals(self, V0: np.ndarray, sub: np.ndarray | None = None) -> np.ndarray:
        """Unit vertex normals ``(I, k, 3) float32`` (area weighted) of ``V0 (I, n, 3)``.

        ``sub`` selects the vertices (default all); only the triangles around them are used.
        """
        A = self._v_of_f if sub is None else self._v_of_f[sub]
        used = np.unique(A.indices)
        A = A[:, used]
        tri = self._tri[used]
        fn = np.cross(V0[:, tri[:, 1]] - V0[:, tri[:, 0]], V0[:, tri[:, 2]] - V0[:, tri[:, 0]])
        I, m = fn.shape[:2]
        vn = (A @ fn.transpose(1, 0, 2).reshape(m, I * 3)).reshape(-1, I, 3).transpose(1, 0, 2)
        return (vn / np.maximum(np.linalg.norm(vn, axis=2, keepdims=True), 1e-12)).astype(np.float32)

    def apply(self, V0: np.ndarray, expressions=None, gains: np.ndarray | None = None,
              out: np.ndarray | None = None) -> np.ndarray:
        """Pose identities ``V0 (I, n, 3)`` mm; returns ``(I, E, n, 3) float32`` mm.

        Parameters
        ----------
        V0 : (I, n, 3) float, mm
            Neutral faces of the identities on this rig's template.
        expressions : sequence of int, optional
            Indices into :data:`EXPRESSION_NAMES` (default all 47).
        gains : (I, 4) float, optional
            Each person's expressiveness of the mouth, jaw, eyes and brows (multiplies the
            motion of those actions; default 1): people do not smile alike.
        """
        V0 = np.asarray(V0, dtype=np.float64)
        I = V0.shape[0]
        G = np.ones((I, 4)) if gains is None else np.asarray(gains, dtype=np.float64)
        if G.shape != (I, 4):
            raise ValueError(f"gains must have shape ({I}, 4), got {G.shape}")
        # a fifth, constant column: full blinks close every eye whatever the person's style
        G = np.concatenate([G, np.ones((I, 1))], axis=1).astype(np.float32)[:, None, None, :]
        idx = range(len(EXPRESSION_NAMES)) if expressions is None else list(expressions)
        fr = self.frame(V0)
        self._supports = {}  # supports depend on where these identities are
        s = fr["size"][:, None, None].astype(np.float32)
        P = V0.astype(np.float32)
        if out is None:
            out = np.empty((V0.shape[0], len(idx), V0.shape[1], 3), dtype=np.float32)
        for k, e in enumerate(idx):
            D = out[:, k]
            D[...] = P
            for act in _EXPRESSIONS[e][1]:
                sub = self._support(act, V0)
                Ps = P[:, sub]
                kind = act[0]
                if kind == "jaw":
                    d = self._jaw(Ps, sub, fr["anchors"]["jaw_pivot"], act[1])
                elif kind == "jaw_shift":
                    d = self.jaw[sub][None, :, None] * (s * np.asarray(act[1], np.float32))
                elif kind in ("move", "toward", "normal"):
                    c = fr["anchors"][act[1]].astype(np.float32)[:, None, :]
                    r = np.asarray(act[2], np.float32) * s
                    w = np.exp(-0.5 * np.sum(((Ps - c) / r) ** 2, axis=2))[..., None]
                    if kind == "move":
                        if act[4] is not None:
                            w = w * self.masks[act[4]][sub][None, :, None]
                        d = w * (s * np.asarray(act[3], np.float32))
                    elif kind == "toward":
                        d = act[3] * w * ((c - Ps) * np.array([1.0, 0.3, 0.0], np.float32))
                    else:
                        d = (act[3] * w) * s * self.normals(V0, sub)
                else:  # eyelids
                    side, amount = act[1], act[2]
                    hgt = fr["eye_height"][side].astype(np.float32)[:, None]
                    d = np.zeros_like(Ps)
                    if kind == "lid":
                        f = self.upper_lid[side][sub][None, :]
                        d[..., 1] = -amount * hgt * f
                        d[..., 2] = abs(amount) * 0.15 * hgt * f
                    else:
                        d[..., 1] = amount * hgt * self.lower_lid[side][sub][None, :]
                D[:, sub] += G[..., _region(act)] * d
        return out

    def _support(self, act, V0: np.ndarray) -> np.ndarray:
        """Vertices an action can move (weights above ~1e-6), cached per action.

        Evaluating the Gaussians only there is what keeps 150 x 47 poses at a few seconds;
        the support is taken on the mean of the identities with radii inflated by 25 %, which
        covers the identities' spread in position and size (weights outside stay < 1e-5).
        """
        key = repr(act)
        if key in self._supports:
            return self._supports[key]
        kind = act[0]
        if kind in ("jaw", "jaw_shift"):
            sub = np.nonzero(self.jaw > 0.0)[0]
        elif kind == "lid":
            sub = np.nonzero(self.upper_lid[act[1]] > 1e-7)[0]
        elif kind == "lowlid":
            sub = np.nonzero(self.lower_lid[act[1]] > 1e-7)[0]
        else:
            Vm = V0.mean(axis=0, keepdims=True)
            c = self.frame(Vm)["anchors"][act[1]][0]
            q = np.sum(((Vm[0] - c) / (1.25 * np.asarray(act[2], float))) ** 2, axis=1)
            sub = np.nonzero(q < 15.0)[0]
        self._supports[key] = sub
        return sub

    def _jaw(self, P: np.ndarray, sub: np.ndarray, pivot: np.ndarray, angle: float) -> np.ndarray:
        """Offsets ``(I, k, 3)`` of a jaw rotation by ``angle`` rad about each identity's pivot."""
        c, sn = np.cos(angle), np.sin(angle)
        q = P - pivot.astype(np.float32)[:, None, :]
        D = np.zeros_like(P)
        D[..., 1] = (c - 1.0) * q[..., 1] - sn * q[..., 2]
        D[..., 2] = sn * q[..., 1] + (c - 1.0) * q[..., 2]
        return self.jaw[sub][None, :, None].astype(np.float32) * D


def _region(act) -> int:
    """Gain column of an action: 0 mouth, 1 jaw, 2 eyes, 3 brows, 4 none (full blinks)."""
    if act[0] in ("jaw", "jaw_shift"):
        return 1
    if act[0] == "lid" and act[2] >= 0.9:
        return 4
    if act[0] in ("lid", "lowlid"):
        return 2
    anchor = act[1]
    if anchor.startswith("brow"):
        return 3
    return 0

