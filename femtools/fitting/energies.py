"""Residual blocks of the one-frame RGB-D fit (paper III-A, stage 1) with analytic Jacobians.

Unknowns, one vector ``x = [phi (3), t (3, mm), alpha (K_id), beta (K_exp)]`` (:data:`POSE`,
:func:`param_slices`): the model-to-colour-camera pose ``X = R(phi) S + t`` with ``phi`` a rotation
vector, and the bilinear weights of ``S = C x2 alpha x3 beta`` (paper eq. 3). Levenberg-Marquardt
steps the rotation on the left, ``R <- expm([w]x) R`` (:meth:`FrameProblem.retract`), so the
Jacobians of :meth:`FrameProblem.blocks` are in the increment ``(w, dt, dalpha, dbeta)`` at ``x``;
:meth:`FrameProblem.jacobian` maps them to the absolute ``phi`` (the left Jacobian of SO(3)) for
``scipy.optimize.least_squares``, the test oracle and timing baseline.

Terms (units of the residuals; each block weighted by ``1 / sigma^2``, so costs are chi^2 / 2):

- ``landmarks``: perspective reprojection ``pi(R S_l + t) - u_l`` of the 49 inner landmarks, px;
  ``d pi / dX`` from :meth:`~femtools.geometry.camera.Camera.project_jacobian`, chained with the
  pose Jacobian ``[-[R s]x, I]`` and ``R dS/dalpha``, ``R dS/dbeta``
  (:func:`~femtools.model.gauss_newton.bilinear_jacobians`). Missing (NaN) landmarks are skipped.
- ``depth``: point-to-plane ``n . (R S_p + t - q)``, mm, between model points ``S_p`` (a vertex,
  or a barycentric combination of a triangle's corners) and back-projected depth points ``q``,
  associated projectively (:mod:`.association`). ``q`` and ``n`` are data, fixed between
  associations. Pairs whose plane distance exceeds
  ``depth_max_distance_mm`` (the paper's 3 mm) or whose normals differ by more than
  ``depth_max_normal_angle_deg`` are rejected; the rest carry a robust loss (Huber by default,
  as IRLS weights, :mod:`femtools.model.gauss_newton`).
- ``prior_id``, ``prior_exp``: Mahalanobis priors ``sqrt(lambda) (p - mu) / sigma`` (paper eq. 4).

The model is restricted to the vertex rows the terms touch (:func:`core_subset`), so one
evaluation contracts a few thousand rows of the core, whatever the model's size.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import InputError, OptionsError
from ..geometry.camera import Camera
from ..model.gauss_newton import (
    NormalEquations,
    ResidualBlock,
    bilinear_jacobians,
    normal_equations,
    prior_block,
    rotate_update,
    skew,
)
from ..options import opt
from .association import DepthPairs

__all__ = ["FitTermsOptions", "POSE", "param_slices", "pack", "unpack", "so3_left_jacobian", "core_subset",
           "FrameProblem"]

#: columns of the pose in ``x``: rotation vector (3), translation (3, mm)
POSE = slice(0, 6)
_LOSSES = ("huber", "cauchy", "soft_l1", "linear")


@dataclass(frozen=True, kw_only=True)
class FitTermsOptions:
    """Weights and robustness of the stage-1 terms (units in each help text)."""

    landmark_sigma_px: float = opt(
        2.0, "standard deviation of a 2-D landmark, px of a 640-px-wide image (scaled by width / 640): a "
             "detector's error on a face at ~1 m; the landmark weight is 1 / sigma^2 per px^2")
    depth_sigma_mm: float = opt(
        1.5, "standard deviation of a point-to-plane depth residual, mm: Kinect v1 axial noise at 1 m; the "
             "depth weight is 1 / sigma^2 per mm^2")
    depth_loss: Literal["huber", "cauchy", "soft_l1", "linear"] = opt(
        "huber", "robust loss of the depth term (scipy's definitions, applied as IRLS weights): huber is as "
                 "accurate as linear on Kinect noise; cauchy (redescending) resists an occluder or outlier blob "
                 "inside the gate (an 8 mm bump: 0.4 mm median error against 2.2 huber, 3.9 linear)")
    depth_loss_scale_mm: float = opt(
        2.0, "inlier scale of the robust loss, mm (Huber: residuals beyond it count linearly); ~1.35 sigma, "
             "Huber's 95%-efficiency constant")
    depth_max_distance_mm: float = opt(
        3.0, "reject a depth pair whose point-to-plane distance exceeds this, mm (paper II-B: 3 mm)")
    depth_max_normal_angle_deg: float = opt(
        45.0, "reject a depth pair whose model and depth normals differ by more than this, degrees")
    depth_association: Literal["pixel", "vertex"] = opt(
        "pixel", "projective association: each depth pixel with the model point its ray hits (ray cast, "
                 "KinectFusion's), or each visible model vertex with the depth where it projects "
                 "(depth_lookup); pixel is exact at the truth on noise-free frames where vertex has a "
                 "0.1-0.4 mm chord bias at 160x120, and converges more often on Kinect-noise frames "
                 "(benchmarks/bench_fit_stage1.py)")
    depth_lookup: Literal["bilinear", "nearest"] = opt(
        "bilinear", "depth point of a vertex: the depth interpolated at its exact projection, on its own ray, or "
                    "the nearest pixel's centre (biased on a curved face by the pixel footprint)")
    depth_normals: Literal["model", "depth"] = opt(
        "model", "normal of the point-to-plane residual: the posed model's (interpolated) normal, or the depth "
                 "map's finite-difference normal; measured on Kinect-noise frames at 160x120: about equal on "
                 "the default model (median 1.40 vs 1.37 mm, p95 2.83 vs 2.95 mm), model better on the small "
                 "one (median 0.79 vs 0.90 mm); the model's is noise-free and needs no measured neighbours")
    depth_max_pairs: int = opt(
        0, "at most this many depth pairs per association, an even subsample of the pixels with the weight "
           "scaled by all / kept; 0: all (measured at 640x480, ~6400 pairs: 3000 cost 0.1 mm of median "
           "vertex error for a 10-25% shorter fit, benchmarks/bench_fit_stage1.py)")
    lambda_id: float = opt(1.0, "weight of the identity prior (1: the Gaussian prior of the model against "
                                "residuals whitened by their sigmas)")
    lambda_exp: float = opt(1.0, "weight of the expression prior (as lambda_id)")

    def __post_init__(self):
        if not (self.landmark_sigma_px > 0 and self.depth_sigma_mm > 0 and self.depth_loss_scale_mm > 0):
            raise OptionsError("landmark_sigma_px, depth_sigma_mm and depth_loss_scale_mm must be > 0")
        if self.depth_loss not in _LOSSES:
            raise OptionsError(f"depth_loss must be one of {', '.join(_LOSSES)}, got {self.depth_loss!r}")
        if self.depth_association not in ("pixel", "vertex"):
            raise OptionsError(f"depth_association must be pixel or vertex, got {self.depth_association!r}")
        if self.depth_lookup not in ("bilinear", "nearest"):
            raise OptionsError(f"depth_lookup must be bilinear or nearest, got {self.depth_lookup!r}")
        if self.depth_normals not in ("model", "depth"):
            raise OptionsError(f"depth_normals must be model or depth, got {self.depth_normals!r}")
        if not (self.depth_max_distance_mm > 0 and 0 < self.depth_max_normal_angle_deg <= 180):
            raise OptionsError("depth_max_distance_mm must be > 0 and depth_max_normal_angle_deg in (0, 180]")
        if self.depth_max_pairs < 0:
            raise OptionsError("depth_max_pairs must be >= 0")
        if min(self.lambda_id, self.lambda_exp) < 0:
            raise OptionsError("lambda_id and lambda_exp must be >= 0")

    def landmark_sigma_for(self, camera: Camera) -> float:
        """``landmark_sigma_px`` in the pixels of ``camera`` (scaled by its width / 640)."""
        return self.landmark_sigma_px * camera.width / 640.0


# ---------------------------------------------------------------------------------------- layout
def param_slices(model) -> tuple[slice, slice, int]:
    """``(alpha columns, beta columns, number of parameters)`` of ``x`` for ``model``."""
    K1, K2 = model.id_dims, model.exp_dims
    return slice(6, 6 + K1), slice(6 + K1, 6 + K1 + K2), 6 + K1 + K2


def pack(R, t, alpha, beta) -> np.ndarray:
    """``x`` of a pose and weights."""
    from scipy.spatial.transform import Rotation

    return np.concatenate([Rotation.from_matrix(np.asarray(R, float)).as_rotvec(), np.asarray(t, float).ravel(),
                           np.asarray(alpha, float).ravel(), np.asarray(beta, float).ravel()])


def unpack(x: np.ndarray, model):
    """``R (3, 3), t (3,), alpha, beta`` of ``x``."""
    from scipy.spatial.transform import Rotation

    sa, sb, _ = param_slices(model)
    return Rotation.from_rotvec(x[:3]).as_matrix(), x[3:6], x[sa], x[sb]


def so3_left_jacobian(phi: np.ndarray) -> np.ndarray:
    """``J_l(phi)`` with ``expm([phi + d]x) = expm([J_l d]x) expm([phi]x)`` to first order; ``(3, 3)``."""
    phi = np.asarray(phi, dtype=np.float64)
    th = float(np.linalg.norm(phi))
    K = skew(phi)
    if th < 1e-6:  # series: I + K/2 + K^2/6
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return np.eye(3) + (1.0 - np.cos(th)) / th ** 2 * K + (th - np.sin(th)) / th ** 3 * (K @ K)


def core_subset(model, vertices: np.ndarray, *, widen_below: int = 200) -> np.ndarray:
    """The core's rows of ``vertices``, ``(K_id, K_exp, 3k)``, C-contiguous.

    Up to ``widen_below`` vertices (a landmark set) the rows are widened to float64
    (``model.core_rows``, exact arithmetic); above, they stay in the core's float32 (~1e-7
    relative, 1e-5 mm on a face): a contraction streams the rows from memory, so float32 halves
    its time (measured: 8.8 ms per evaluation in float64 for 1400 rows of a 50 x 25 core).
    """
    v = np.asarray(vertices, dtype=np.int64).ravel()
    if v.size <= widen_below:
        # C order: fancy indexing of the last axis may leave the copy strided, and every
        # contraction would then copy it again (measured: 3 ms of 10 per evaluation at 2K x 75 dims)
        return np.ascontiguousarray(model.core_rows(v))
    if v.min() < 0 or v.max() >= model.n_vertices:
        raise InputError("vertices", f"indices outside [0, {model.n_vertices})")
    return np.ascontiguousarray(model.core[:, :, (3 * v[:, None] + np.arange(3)).ravel()])


# ---------------------------------------------------------------------------------------- problem
class FrameProblem:
    """Stage-1 objective at a fixed depth association: landmarks, depth, priors.

    Parameters
    ----------
    model : BilinearModel
        The fitted model (full or a pyramid level: a level's vertices are rows of the full
        model, so ``alpha, beta`` mean the same on every level).
    camera : Camera
        Colour camera (the landmarks' image).
    landmark_vertices : (49,) int64
        Model vertex of each inner landmark (``Semantics.landmarks``).
    landmarks : (49, 2) float64, px
        Observed landmarks, NaN rows missing (skipped).
    pairs : DepthPairs or None
        Depth correspondences (None or empty: no depth term).
    options : FitTermsOptions
    widen_below : int
        Rows up to which the core is contracted in float64 (:func:`core_subset`).
    depth_weight : float
        Factor on the depth weight ``1 / depth_sigma_mm^2`` (``n_all / n_kept`` for a subsample of
        the pairs, :func:`subsample_pairs`, so that the term keeps its weight).
    """

    def __init__(self, model, camera: Camera, landmark_vertices: np.ndarray, landmarks: np.ndarray,
                 pairs: DepthPairs | None, options: FitTermsOptions, *, widen_below: int = 200,
                 depth_weight: float = 1.0):
        L = np.asarray(landmarks, dtype=np.float64)
        lv = np.asarray(landmark_vertices, dtype=np.int64).ravel()
        if L.shape != (lv.size, 2):
            raise InputError("landmarks", f"expected ({lv.size}, 2) landmarks, got {L.shape}")
        ok = np.isfinite(L).all(axis=1)
        self.model, self.camera, self.options = model, camera, options
        self.sl_a, self.sl_b, self.n_params = param_slices(model)
        self.uv = L[ok]
        self.pairs = pairs if pairs is not None and len(pairs) else None
        dv = self.pairs.vertex.ravel() if self.pairs is not None else np.zeros(0, np.int64)
        self.rows, inv = np.unique(np.concatenate([lv[ok], dv]), return_inverse=True)
        self.i_lm = inv[: int(ok.sum())]
        self.i_d = inv[int(ok.sum()):].reshape(-1, self.pairs.vertex.shape[1]) if self.pairs is not None else None
        self.core = core_subset(model, self.rows, widen_below=widen_below)
        self.w_lm = 1.0 / options.landmark_sigma_for(camera) ** 2
        self.w_d = float(depth_weight) / options.depth_sigma_mm ** 2
        # float32 rows round the shape at ~eps |S|: 4x that per residual is the cost below which
        # LM cannot compare two points (LMOptions.cost_atol; 0 in float64)
        self.cost_atol = 0.0
        if self.core.dtype == np.float32 and self.rows.size:
            S0 = self.shape(model.mu_alpha, model.mu_beta)
            e = 4.0 * float(np.finfo(np.float32).eps) * float(np.sqrt(np.mean(S0 ** 2)))
            n_d = 0 if self.pairs is None else len(self.pairs)
            # landmarks: px per mm of a face at 500 mm or farther
            self.cost_atol = 0.5 * (n_d * self.w_d * e ** 2 + self.uv.size * self.w_lm * (camera.fx * e / 500.0) ** 2)
        self.terms = tuple(n for n, on in (("landmarks", self.uv.size > 0), ("depth", self.pairs is not None),
                                           ("prior_id", options.lambda_id > 0), ("prior_exp", options.lambda_exp > 0))
                           if on)

    # -------------------------------------------------------------- parameters
    def pack(self, R, t, alpha, beta) -> np.ndarray:
        return pack(R, t, alpha, beta)

    def unpack(self, x):
        return unpack(x, self.model)

    def retract(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """``x + dx`` with the rotation composed on the left: ``R <- expm([dw]x) R``."""
        from scipy.spatial.transform import Rotation

        y = x + dx
        y[:3] = Rotation.from_matrix(rotate_update(Rotation.from_rotvec(x[:3]).as_matrix(), dx[:3])).as_rotvec()
        return y

    def shape(self, alpha, beta) -> np.ndarray:
        """``S`` of the problem's rows, ``(k, 3)`` mm, model frame."""
        A = bilinear_jacobians(self.core, None, beta)[1]
        return (A @ np.asarray(alpha, A.dtype)).astype(np.float64).reshape(-1, 3)

    # -------------------------------------------------------------- terms
    def blocks(self, x: np.ndarray, jacobian: bool = True) -> list[ResidualBlock]:
        """The residual blocks at ``x`` (Jacobians in the increment ``(w, dt, dalpha, dbeta)``)."""
        R, t, alpha, beta = self.unpack(x)
        o, m = self.options, self.model
        if jacobian:
            S, dA, dB = bilinear_jacobians(self.core, alpha, beta)
            S = S.reshape(-1, 3)
            A3 = dA.T.reshape(m.id_dims, -1, 3)   # (K_id, k, 3): C x3 beta per row
            B3 = dB.T.reshape(m.exp_dims, -1, 3)  # (K_exp, k, 3): C x2 alpha per row
        else:
            S = self.shape(alpha, beta)
        RS = S @ R.T
        X = RS + t
        out = []
        if self.uv.size:
            Xl = X[self.i_lm]
            r = (self.camera.project(Xl) - self.uv).ravel()
            J = None
            if jacobian:
                Jp = self.camera.project_jacobian(Xl)                     # (m, 2, 3) px/mm
                J = np.empty((len(Xl), 2, self.n_params))
                J[:, :, :3] = -Jp @ skew(RS[self.i_lm])                   # d/dw of R s: -[R s]x
                J[:, :, 3:6] = Jp
                M = Jp @ R                                                # (m, 2, 3): d pi / d s
                J[:, :, self.sl_a] = np.einsum("mij,kmj->mik", M, A3[:, self.i_lm])
                J[:, :, self.sl_b] = np.einsum("mij,kmj->mik", M, B3[:, self.i_lm])
                J = J.reshape(-1, self.n_params)
            out.append(ResidualBlock("landmarks", r, J, None, np.full(r.size, self.w_lm)))
        if self.pairs is not None:
            p, idx = self.pairs, self.i_d
            RSp = np.einsum("jc,jcd->jd", p.bary, RS[idx])                # R s of each model point
            r = np.einsum("ij,ij->i", p.n, RSp + t - p.q)
            J = None
            if jacobian:
                J = np.empty((len(r), self.n_params))
                J[:, :3] = np.cross(RSp, p.n)                             # n . (w x R s) = w . (R s x n)
                J[:, 3:6] = p.n
                mn = p.n @ R                                              # R^T n: the plane in the model frame
                J[:, self.sl_a] = 0.0
                J[:, self.sl_b] = 0.0
                for c in range(idx.shape[1]):                             # sum_c bary_c dS(vertex_c)
                    bn = mn * p.bary[:, c:c + 1]
                    J[:, self.sl_a] += np.einsum("jd,kjd->jk", bn, A3[:, idx[:, c]])
                    J[:, self.sl_b] += np.einsum("jd,kjd->jk", bn, B3[:, idx[:, c]])
            out.append(ResidualBlock("depth", r, J, None, np.full(r.size, self.w_d), o.depth_loss,
                                     o.depth_loss_scale_mm))
        if o.lambda_id > 0:
            out.append(prior_block("prior_id", alpha, m.mu_alpha, m.sigma_alpha, o.lambda_id, self.sl_a,
                                   jacobian=jacobian))
        if o.lambda_exp > 0:
            out.append(prior_block("prior_exp", beta, m.mu_beta, m.sigma_beta, o.lambda_exp, self.sl_b,
                                   jacobian=jacobian))
        return out

    def __call__(self, x: np.ndarray, jacobian: bool = True) -> NormalEquations:
        return normal_equations(self.blocks(x, jacobian), self.n_params)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Every residual whitened, ``sqrt(w) r`` stacked ``(m,)`` (landmarks, depth, priors).

        With ``depth_loss="linear"`` the cost is ``1/2 |residuals|^2``, what
        ``scipy.optimize.least_squares`` minimises; a robust depth loss is scipy's same loss
        with ``f_scale = depth_loss_scale_mm / depth_sigma_mm``, applied to every residual.
        """
        return np.concatenate([np.sqrt(b.weights if b.weights is not None else 1.0) * b.r
                               for b in self.blocks(x, jacobian=False)])

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d residuals / d x`` ``(m, p)`` in the absolute parameters (rotation vector ``phi``)."""
        rows = []
        for b in self.blocks(x, jacobian=True):
            J = np.zeros((b.r.size, self.n_params))
            J[:, b.cols if b.cols is not None else slice(None)] = b.J
            rows.append(np.sqrt(b.weights if b.weights is not None else 1.0)[..., None] * J)
        J = np.vstack(rows)
        J[:, :3] = J[:, :3] @ so3_left_jacobian(x[:3])
        return J

    def posed(self, x: np.ndarray) -> np.ndarray:
        """Camera-frame positions of the problem's rows ``(k, 3)``, mm."""
        R, t, alpha, beta = self.unpack(x)
        return self.shape(alpha, beta) @ R.T + t
