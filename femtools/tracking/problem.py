"""The per-frame objective of expression tracking (paper III-B): pose and ``beta`` at a fixed identity.

Unknowns ``x = [phi (3), t (3, mm), beta (K_exp)]``, the rotation ``R = expm([phi]x) R0`` about a
reference ``R0`` (the start of the frame: ``phi`` stays small, where the rotation's log is cheap
and regular; the absolute pose of a face seen from the front is a half turn); the rigid step
uses the first six only, ``beta`` fixed. The shape is ``S = E beta`` (:class:`~.rig.ExpressionRig`),
so ``dS/dbeta = E`` is a constant and every Jacobian below is exact without contracting the core.
Levenberg-Marquardt steps the rotation on the left, ``R <- expm([w]x) R``, as
:class:`femtools.fitting.energies.FrameProblem` does; the terms are its terms restricted to
``(pose, beta)`` plus the temporal prior:

- ``landmarks``: ``pi(R S_l + t) - u_l``, px, weight ``1 / sigma_px^2``;
- ``depth``: point-to-plane ``n . (R S_v + t - q)``, mm, between visible vertices and the depth
  sample on their ray (:meth:`~.rig.FrameData.depth_points`), ``n`` the posed model normal at
  the association, robust loss as IRLS weights;
- ``color`` (optional, ``color_weight > 0``): ``I(pi(X_v)) - a_v E(n_v)`` per RGB channel at the
  visible vertices, the albedo and the frame's SH lighting fixed; the Jacobian goes through the
  image gradient, the shading ``E(n_v)`` held at the association (it changes with the normal
  only, slowly against the image under it);
- ``prior_exp``: ``sqrt(lambda) (beta - mu) / sigma`` (paper eq. 4);
- ``smooth_beta``, ``smooth_pose``: the temporal prior towards the constant-velocity prediction,
  ``sqrt(w) (beta - beta_pred) / sigma``, and ``sqrt(w) log(R R_pred^T) / sigma_rad``,
  ``sqrt(w) (t - t_pred) / sigma_mm`` (its rotation Jacobian taken as the identity, exact at the
  prediction; LM accepts steps on the true cost).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.points import cross
from ..geometry.rotations import matrix_rotvec, retract_rotvec, rotvec_matrix
from ..solvers.lm import ResidualBlock, normal_equations, prior_block

__all__ = ["Prediction", "TrackProblem"]


@dataclass(frozen=True, eq=False)
class Prediction:
    """The constant-velocity prediction a temporal prior pulls towards, and its weights.

    Attributes
    ----------
    R : (3, 3) float64
    t : (3,) float64, mm
    beta : (K_exp,) float64
    w_beta, w_pose : float
        Weights (0: no prior), already divided by the square of the gap in frames.
    sigma_rad, sigma_mm : float
        Scales of the pose residual.
    """

    R: np.ndarray
    t: np.ndarray
    beta: np.ndarray
    w_beta: float = 0.0
    w_pose: float = 0.0
    sigma_rad: float = 1.0
    sigma_mm: float = 1.0


class TrackProblem:
    """Residual blocks of one frame at a fixed association (module docstring).

    Parameters
    ----------
    rig : ExpressionRig
    camera : Camera
        Colour camera.
    landmark_vertices : (m,) int64
        Vertices of the valid landmarks used.
    landmarks : (m, 2) float64, px
    pair_vertices : (j,) int64
        Vertices of the depth pairs.
    q, n : (j, 3) float64
        Depth points and plane normals (colour camera).
    w_landmark, w_depth : float
        ``1 / sigma^2`` of each term.
    depth_loss, depth_scale : str, float
        Robust loss of the depth term (:mod:`femtools.solvers.lm`).
    lambda_exp : float
    beta_fixed : (K_exp,) float64 or None
        The rigid step: ``x`` is the pose only and ``beta`` is this.
    prediction : Prediction or None
    color : dict or None
        ``vertices (c,)``, ``shading (c, 3)`` (``a_v E(n_v)``, the model colour), ``weight``
        (``color_weight / sigma^2``), ``loss``, ``scale``: the colour term.
    frame : FrameData or None
        The images (the colour term samples the RGB).
    R0 : (3, 3) float64 or None
        Reference rotation of ``phi`` (identity when None).
    """

    def __init__(self, rig, camera, landmark_vertices, landmarks, pair_vertices, q, n, *, w_landmark: float,
                 w_depth: float, depth_loss: str, depth_scale: float, lambda_exp: float,
                 beta_fixed: np.ndarray | None = None, prediction: Prediction | None = None,
                 color: dict | None = None, frame=None, R0: np.ndarray | None = None):
        self.rig, self.camera = rig, camera
        self.R0 = np.eye(3) if R0 is None else np.asarray(R0, dtype=np.float64)
        self.K = rig.K
        self.joint = beta_fixed is None
        self.n_params = 6 + (self.K if self.joint else 0)
        self.beta_fixed = None if beta_fixed is None else np.asarray(beta_fixed, dtype=np.float64)
        lv = np.asarray(landmark_vertices, dtype=np.int64)
        dv = np.asarray(pair_vertices, dtype=np.int64)
        cv = np.zeros(0, np.int64) if color is None else np.asarray(color["vertices"], np.int64)
        self.rows, inv = np.unique(np.concatenate([lv, dv, cv]), return_inverse=True)
        self.i_lm, self.i_d, self.i_c = inv[:lv.size], inv[lv.size:lv.size + dv.size], inv[lv.size + dv.size:]
        self.Er = rig.E3[self.rows]                          # (k, 3, K)
        self.Er2 = self.Er.reshape(-1, self.K)
        self.uv = np.asarray(landmarks, dtype=np.float64)
        self.q, self.n = q, n
        self.w_lm, self.w_d = float(w_landmark), float(w_depth)
        self.depth_loss, self.depth_scale = depth_loss, float(depth_scale)
        self.lambda_exp = float(lambda_exp)
        self.pred = prediction
        self.color, self.frame = color, frame
        self.cols_beta = slice(6, 6 + self.K)
        self._cache = None

    # ------------------------------------------------------------------ parameters
    def retract(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """``x + dx``, ``R <- expm([dw]x) R`` (about the same ``R0``)."""
        return retract_rotvec(x, dx)

    def rotation(self, x: np.ndarray) -> np.ndarray:
        """``R = expm([phi]x) R0``."""
        return rotvec_matrix(x[:3]) @ self.R0

    def beta(self, x: np.ndarray) -> np.ndarray:
        return x[6:] if self.joint else self.beta_fixed

    # ------------------------------------------------------------------ terms
    def blocks(self, x: np.ndarray, jacobian: bool = True) -> list:
        R, t, beta = self.rotation(x), x[3:6], self.beta(x)
        S = (self.Er2 @ beta).reshape(-1, 3)
        RS = S @ R.T
        X = RS + t
        out = []
        p = self.n_params
        if self.i_lm.size:
            Xl = X[self.i_lm]
            proj, Jp = self.camera.projection(Xl, jacobian)
            r = (proj - self.uv).ravel()
            J = None
            if jacobian:
                J = np.empty((len(Xl), 2, p))
                J[:, :, :3] = cross(RS[self.i_lm][:, None, :], Jp)   # -Jp [R s]x, row by row
                J[:, :, 3:6] = Jp
                if self.joint:
                    J[:, :, 6:] = np.matmul(Jp @ R, self.Er[self.i_lm])
                J = J.reshape(-1, p)
            out.append(ResidualBlock("landmarks", r, J, None, np.full(r.size, self.w_lm)))
        if self.i_d.size:
            Xp, RSp = X[self.i_d], RS[self.i_d]
            r = np.einsum("ij,ij->i", self.n, Xp - self.q)
            J = None
            if jacobian:
                J = np.empty((len(r), p))
                J[:, :3] = cross(RSp, self.n)
                J[:, 3:6] = self.n
                if self.joint:
                    J[:, 6:] = np.einsum("jd,jdk->jk", self.n @ R, self.Er[self.i_d])
            out.append(ResidualBlock("depth", r, J, None, np.full(r.size, self.w_d), self.depth_loss,
                                     self.depth_scale))
        if self.color is not None and self.i_c.size:
            out.append(self._color_block(X[self.i_c], RS[self.i_c], R, jacobian))
        if self.joint and self.lambda_exp > 0:
            out.append(prior_block("prior_exp", beta, self.rig.mu_beta, self.rig.sigma_beta, self.lambda_exp,
                                   self.cols_beta, jacobian=jacobian))
        pr = self.pred
        if pr is not None and self.joint and pr.w_beta > 0:
            out.append(prior_block("smooth_beta", beta, pr.beta, self.rig.sigma_beta, pr.w_beta, self.cols_beta,
                                   jacobian=jacobian))
        if pr is not None and pr.w_pose > 0:
            s = np.sqrt(pr.w_pose)
            r = np.concatenate([s * matrix_rotvec(R @ pr.R.T) / pr.sigma_rad, s * (t - pr.t) / pr.sigma_mm])
            J = None
            if jacobian:
                J = np.diag(np.concatenate([np.full(3, s / pr.sigma_rad), np.full(3, s / pr.sigma_mm)]))
            out.append(ResidualBlock("smooth_pose", r, J, slice(0, 6)))
        return out

    def _color_block(self, Xc, RSc, R, jacobian):
        c = self.color
        if jacobian:
            vals, grad = self.frame.colors(Xc, gradient=True)
        else:
            vals = self.frame.colors(Xc)
        ok = np.isfinite(vals).all(axis=1)
        vals = np.where(ok[:, None], vals, c["shading"])          # off the image: no residual
        r = (vals - c["shading"]).ravel()
        J = None
        if jacobian:
            p = self.n_params
            Jp = self.camera.projection(Xc, True)[1]
            G = np.where(ok[:, None, None], grad, 0.0) @ Jp             # (c, 3 rgb, 3 xyz): dI / dX
            J = np.empty((len(Xc), 3, p))
            J[:, :, :3] = cross(RSc[:, None, :], G)
            J[:, :, 3:6] = G
            if self.joint:
                J[:, :, 6:] = np.matmul(G @ R, self.Er[self.i_c])
            J = J.reshape(-1, p)
        return ResidualBlock("color", r, J, None, np.full(r.size, c["weight"]), c["loss"], c["scale"])

    def __call__(self, x: np.ndarray, jacobian: bool = True):
        """Normal equations at ``x``. The Jacobian is formed on every call and the result kept
        for the next call at the same ``x``: LM asks for the cost at a trial point and, when it
        accepts it (most steps of a warm-started frame), for the Jacobian there, and the
        Jacobians of one frame's few hundred rows cost less than a second evaluation."""
        key = x.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        ne = normal_equations(self.blocks(x, True), self.n_params)
        self._cache = (key, ne)
        return ne

    def posed(self, x: np.ndarray) -> np.ndarray:
        """Camera-frame positions of the problem's rows ``(k, 3)``, mm."""
        R = self.rotation(x)
        return (self.Er2 @ self.beta(x)).reshape(-1, 3) @ R.T + x[3:6]

    def residual_rms(self, x: np.ndarray) -> dict:
        """RMS of each block's raw residuals (px, mm, colour units) at ``x``."""
        return {b.name: float(np.sqrt(np.mean(b.r ** 2))) for b in self.blocks(x, jacobian=False) if b.r.size}
