"""The tracked model: one pyramid level at a fixed identity, so the shape is linear in ``beta``.

With ``alpha`` fixed for a whole sequence (paper III-B), ``S = C x2 alpha x3 beta`` is
``E beta`` with ``E = C x2 alpha`` (``(3n, K_exp)``; :meth:`BilinearModel.expression_basis`).
Contracting the core with ``alpha`` once per sequence removes the identity mode from every
per-frame evaluation: one synthesis is a ``(3n, K_exp)`` matrix-vector product and ``dS/dbeta``
is ``E`` itself, a constant (at the 2K level a small fraction of the time of a contraction of
the core's rows with both weights: BENCHMARKS.md, "one-off measurements").

Also here, because the per-frame path needs them on every frame and must stay cheap:

- vertex normals from a sparse vertex-face incidence built once (:meth:`ExpressionRig.normals`);
- :class:`FrameData`: a frame's images prepared for per-vertex lookups, O(vertices) work per
  frame and nothing per pixel (no depth normals or point map of the whole image, unlike
  :class:`femtools.fitting.association.DepthMap`): bilinear depth in the depth camera with an
  edge test, bilinear colour and its image gradient in the colour camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry.camera import Camera, Pose

__all__ = ["ExpressionRig", "FrameData", "bilinear"]


class ExpressionRig:
    """A pyramid level of the model at a fixed identity (and albedo), linear in ``beta``.

    Parameters
    ----------
    level : FitLevel
        The level tracked (:meth:`femtools.fitting.build.FitBuild.level`).
    alpha : (K_id,) float64
        The identity, fixed for the sequence.
    albedo_coeffs : (M,) float64 or None
        Albedo coefficients (standard deviations) of the level's albedo model; None: its mean.
        Ignored when the level has no albedo model.

    Attributes
    ----------
    E : (3n, K_exp) float64
        ``C x2 alpha``: ``S.ravel() = E @ beta``, mm.
    E3 : (n, 3, K_exp) float64
        The same, per vertex.
    albedo : (n, 3) float64 or None
        Per-vertex albedo (not clipped, as the appearance fit models it).
    landmarks : (49,) int64
        The level's inner landmark vertices.
    upper : (n,) bool
        The upper face (paper II-C: no mouth, no jaw), for the rigid step.
    """

    def __init__(self, level, alpha: np.ndarray, albedo_coeffs: np.ndarray | None = None):
        from scipy.sparse import csr_matrix

        from ..fitting.appearance_linear import albedo_vertices

        m = level.model
        a = np.asarray(alpha, dtype=np.float64)
        if a.shape != (m.id_dims,) or not np.isfinite(a).all():
            raise InputError("alpha", f"expected ({m.id_dims},) finite identity weights, got {a.shape}")
        self.level, self.model, self.alpha = level, m, a.copy()
        self.n, self.K = m.n_vertices, m.exp_dims
        self.E = np.ascontiguousarray(m.expression_basis(a))
        self.E3 = self.E.reshape(self.n, 3, self.K)
        self.faces = np.asarray(m.faces, dtype=np.int64)
        f = self.faces.shape[0]
        self._inc = csr_matrix((np.ones(3 * f), (self.faces.ravel(), np.repeat(np.arange(f), 3))), shape=(self.n, f))
        self.landmarks = np.asarray(level.semantics.landmarks, dtype=np.int64)
        self.upper = level.semantics.upper_face_mask()
        self.face_region = np.asarray(level.face_region, dtype=bool)
        self.mu_beta = np.asarray(m.mu_beta, dtype=np.float64)
        self.sigma_beta = np.asarray(m.sigma_beta, dtype=np.float64)
        self.albedo = None
        self.albedo_coeffs = None
        if level.albedo is not None:
            self.albedo_coeffs = None if albedo_coeffs is None else np.asarray(albedo_coeffs, dtype=np.float64)
            self.albedo = albedo_vertices(level.albedo, self.albedo_coeffs)

    def shape(self, beta: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """``S (n, 3)`` mm in the model frame (or of ``rows`` only, ``(k, 3)``)."""
        b = np.asarray(beta, dtype=np.float64)
        if rows is None:
            return (self.E @ b).reshape(self.n, 3)
        return self.E3[rows] @ b

    def normals(self, V: np.ndarray) -> np.ndarray:
        """Area-weighted unit vertex normals ``(n, 3)`` of vertices ``V`` (any frame)."""
        from .problem import cross

        F = self.faces
        C = cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        N = self._inc @ C
        length = np.sqrt(np.einsum("ij,ij->i", N, N))[:, None]
        return np.divide(N, length, out=np.zeros_like(N), where=length > 0)

    def neutral(self, alpha: np.ndarray | None = None) -> np.ndarray:
        """The model's neutral expression (``U_exp[0]``, FaceWarehouse's shape 0) at ``alpha``
        (default the rig's), ``(n, 3)`` mm: what identity errors are measured on."""
        a = self.alpha if alpha is None else alpha
        return self.model.synthesize(a, self.model.U_exp[0])


def bilinear(img: np.ndarray, uv: np.ndarray, *, gradient: bool = False):
    """Bilinear samples of an image at pixel positions (OpenCV centres: pixel ``(0, 0)`` at ``(0, 0)``).

    Parameters
    ----------
    img : (h, w) or (h, w, c) float64
        NaN where missing (a sample with a NaN neighbour is NaN).
    uv : (k, 2) float64, px
        Positions; outside ``[0, w - 1] x [0, h - 1]`` (or NaN) the sample is NaN.
    gradient : bool
        Also return ``d value / d (u, v)`` of the bilinear interpolant.

    Returns
    -------
    values : (k,) or (k, c) float64
    grad : (k, 2) or (k, c, 2) float64, per px (only with ``gradient``)
    """
    h, w = img.shape[:2]
    u, v = uv[:, 0], uv[:, 1]
    with np.errstate(invalid="ignore"):
        inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u0 = np.where(inside, u, 0.0)
    v0 = np.where(inside, v, 0.0)
    c = np.minimum(np.floor(u0).astype(np.int64), w - 2)
    r = np.minimum(np.floor(v0).astype(np.int64), h - 2)
    fu, fv = u0 - c, v0 - r
    a, b, cc, d = img[r, c], img[r, c + 1], img[r + 1, c], img[r + 1, c + 1]
    if img.ndim == 3:
        fu, fv, ins = fu[:, None], fv[:, None], inside[:, None]
    else:
        ins = inside
    top = a + (b - a) * fu
    bot = cc + (d - cc) * fu
    val = np.where(ins, top + (bot - top) * fv, np.nan)
    if not gradient:
        return val
    du = (b - a) * (1 - fv) + (d - cc) * fv
    dv = bot - top
    return val, np.where(ins[..., None], np.stack([du, dv], axis=-1), np.nan)


@dataclass(frozen=True, eq=False)
class FrameData:
    """A frame prepared for the per-vertex lookups of one tracking step.

    Attributes
    ----------
    color_camera, depth_camera : Camera
    depth : (h_d, w_d) float64, mm
        In the depth camera, NaN missing.
    rgb : (h, w, 3) float64
    color_to_depth, depth_to_color : Pose
    edge_jump_mm : float
        A bilinear depth whose four pixels span more than this is dropped (a silhouette or a
        depth jump: the interpolated value lies on neither surface).
    """

    color_camera: Camera
    depth_camera: Camera
    depth: np.ndarray
    rgb: np.ndarray
    color_to_depth: Pose
    depth_to_color: Pose
    edge_jump_mm: float = 10.0

    @classmethod
    def from_frame(cls, frame, *, edge_jump_mm: float = 10.0) -> "FrameData":
        return cls(color_camera=frame.color_camera, depth_camera=frame.depth_camera, depth=frame.depth,
                   rgb=frame.rgb, color_to_depth=frame.depth_to_color.inverse(), depth_to_color=frame.depth_to_color,
                   edge_jump_mm=float(edge_jump_mm))

    def depth_points(self, X: np.ndarray) -> np.ndarray:
        """Depth points ``q (k, 3)`` mm (colour camera) where colour-camera points ``X`` project in
        the depth image: the bilinear depth back-projected on the point's own ray (the point and
        its depth sample differ only along the ray), NaN where none or across an edge."""
        cd, dc = self.color_to_depth, self.depth_to_color
        Xd = X @ cd.R.T + cd.t
        uv = self.depth_camera.projection(Xd)[0]                  # NaN behind the camera
        D = self.depth
        h, w = D.shape
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
        c = np.minimum(np.floor(np.where(inside, u, 0.0)).astype(np.int64), w - 2)
        r = np.minimum(np.floor(np.where(inside, v, 0.0)).astype(np.int64), h - 2)
        z4 = np.stack([D[r, c], D[r, c + 1], D[r + 1, c], D[r + 1, c + 1]], axis=1)
        with np.errstate(invalid="ignore"):
            ok = inside & (z4.max(axis=1) - z4.min(axis=1) <= self.edge_jump_mm)  # NaN fails too
        fu = np.where(ok, u - c, 0.0)
        fv = np.where(ok, v - r, 0.0)
        z = (z4[:, 0] * (1 - fu) + z4[:, 1] * fu) * (1 - fv) + (z4[:, 2] * (1 - fu) + z4[:, 3] * fu) * fv
        z = np.where(ok, z, np.nan)
        # the depth camera's point on the ray through Xd: Xd scaled to the measured z
        with np.errstate(invalid="ignore", divide="ignore"):
            qd = Xd * (z / Xd[:, 2])[:, None]
        return qd @ dc.R.T + dc.t

    def colors(self, X: np.ndarray, *, gradient: bool = False):
        """Bilinear RGB ``(k, 3)`` at the projections of colour-camera points ``X`` (and the
        gradient ``(k, 3, 2)`` per px with ``gradient``); NaN outside the image."""
        return bilinear(self.rgb, self.color_camera.projection(X)[0], gradient=gradient)
