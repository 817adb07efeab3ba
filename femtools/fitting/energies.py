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
  (:func:`~femtools.solvers.lm.bilinear_jacobians`). Missing (NaN) landmarks are skipped.
- ``contours``: point-to-line ``nhat_i . (pi(R S_v + t) - u_i)``, px, of the 17 face-contour
  landmarks ``u_i``: ``v_i`` is the silhouette vertex of contour line ``i`` (chosen by the caller,
  :class:`~femtools.fitting.contours.ContourSelector`, fixed during LM) and ``nhat_i`` the unit
  normal of the detected image contour at ``u_i``
  (:func:`~femtools.fitting.contours.image_contour_normals`), so the model point may slide along
  the contour (the outline has no fixed point: eos's and the paper's contour term). Jacobian
  ``nhat^T`` times the landmarks'. Missing landmarks, undefined normals and lines without a
  vertex (-1) are skipped. With ``contour_mode="fixed"`` (3-D-annotated landmarks: each jaw
  point one fixed vertex, :func:`~femtools.geometry.silhouette.frontal_contour_vertices`) the
  term is point-to-point instead, ``pi(R S_v + t) - u_i``, px, like the inner landmarks', with
  ``contour_sigma_px``; the caller then gives the fixed vertices.
- ``depth``: point-to-plane ``n . (R S_p + t - q)``, mm, between model points ``S_p`` (a vertex,
  or a barycentric combination of a triangle's corners) and back-projected depth points ``q``,
  associated projectively (:mod:`.association`). ``q`` and ``n`` are data, fixed between
  associations. Pairs whose plane distance exceeds
  ``depth_max_distance_mm`` (the paper's 3 mm) or whose normals differ by more than
  ``depth_max_normal_angle_deg`` are rejected; the rest carry a robust loss (Huber by default,
  as IRLS weights, :mod:`femtools.solvers.lm`).
- ``prior_id``, ``prior_exp``: Mahalanobis priors ``sqrt(lambda) (p - mu) / sigma`` (paper eq. 4).

The model is restricted to the vertex rows the terms touch (:func:`~.core_rows.core_subset`), so one
evaluation contracts a few thousand rows of the core, whatever the model's size.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import InputError, OptionsError
from ..geometry.camera import Camera
from ..geometry.rotations import retract_rotvec, skew, so3_left_jacobian
from ..model.bilinear import bilinear_jacobians
from ..options import check_fields, opt
from ..solvers.lm import NormalEquations, ResidualBlock, normal_equations, prior_block
from ..solvers.losses import LOSSES, Loss
from .association import DepthPairs
from .core_rows import CoreRows, core_subset
from .params import pack, param_slices, unpack

__all__ = ["CONTOUR_MODES", "FrameTermsOptions", "FitTermsOptions", "FrameProblem", "landmark_core", "whitened_jacobian"]

#: ``contour_mode`` values: ``auto`` is resolved per frame (:func:`~.contours.resolve_contour_mode`)
CONTOUR_MODES = ("auto", "silhouette", "fixed")

_EPS32 = float(np.finfo(np.float32).eps)


@dataclass(frozen=True, kw_only=True)
class FrameTermsOptions:
    """The terms every fit of a frame has, declared once: the one-frame fit's
    (:class:`FitTermsOptions`) and the tracker's (:class:`~femtools.tracking.options.TrackTermsOptions`)
    add their own to these (units in each help text)."""

    landmark_sigma_px: float = opt(
        2.0, "standard deviation of a 2-D landmark, px of a 640-px-wide image (scaled by width / 640); the landmark "
             "weight is 1 / sigma^2", gt=0)
    depth_sigma_mm: float = opt(
        1.5, "standard deviation of a point-to-plane depth residual, mm (Kinect v1 axial noise at 1 m); the depth "
             "weight is 1 / sigma^2", gt=0)
    depth_loss: Loss = opt(
        "huber", "robust loss of the depth term (scipy's definitions, as IRLS weights); cauchy redescends: it "
                 "resists an occluder inside the gate")
    depth_loss_scale_mm: float = opt(
        2.0, "inlier scale of the depth loss, mm (huber: residuals beyond it count linearly); ~1.35 depth_sigma_mm, "
             "Huber's 95%-efficiency constant", gt=0)
    depth_max_distance_mm: float = opt(
        3.0, "reject a depth pair whose point-to-plane distance exceeds this, mm (paper II-B: 3 mm)", gt=0)
    lambda_exp: float = opt(1.0, "weight of the expression prior (1: the model's Gaussian prior, against residuals "
                                 "whitened by their sigmas)", min=0)
    contour_mode: Literal["auto", "silhouette", "fixed"] = opt(
        "auto", "jaw landmarks: silhouette (on the outline: 2-D detectors) or fixed (vertices: 3-D annotations); "
                "auto: as the landmark file says, else silhouette")

    def __post_init__(self):
        check_fields(self)  # every numeric field's declared range, this class's and a subclass's
        if self.depth_loss not in LOSSES:
            raise OptionsError(f"depth_loss must be one of {', '.join(LOSSES)}, got {self.depth_loss!r}")
        if self.contour_mode not in CONTOUR_MODES:
            raise OptionsError(f"contour_mode must be one of {', '.join(CONTOUR_MODES)}, got {self.contour_mode!r}")

    def landmark_sigma_for(self, camera: Camera) -> float:
        """``landmark_sigma_px`` in the pixels of ``camera`` (scaled by its width / 640)."""
        return self.landmark_sigma_px * camera.width / 640.0


@dataclass(frozen=True, kw_only=True)
class FitTermsOptions(FrameTermsOptions):
    """Weights and robustness of the one-frame fit's terms (stages 1 and 5): the shared
    :class:`FrameTermsOptions`, the contours, how depth pairs are made, the identity prior."""

    use_contours: bool = opt(
        True, "fit the 17 face-contour landmarks (point-to-line, on the silhouette vertex of each contour line) "
              "when the frame has them")
    contour_sigma_px: float = opt(
        2.0, "standard deviation of a contour landmark across the image contour, px of a 640-px-wide image (scaled "
             "as landmark_sigma_px)", gt=0)
    depth_max_normal_angle_deg: float = opt(
        45.0, "reject a depth pair whose model and depth normals differ by more than this, degrees", gt=0, max=180)
    depth_association: Literal["pixel", "vertex"] = opt(
        "pixel", "depth pairs: pixel (each depth pixel with the model point its ray hits, KinectFusion's) or vertex "
                 "(each visible vertex with the depth where it projects, see depth_lookup)")
    depth_lookup: Literal["bilinear", "nearest"] = opt(
        "bilinear", "depth of a vertex (depth_association=vertex): bilinear (interpolated at its projection, on its "
                    "own ray) or nearest (the nearest pixel's centre: biased by the pixel footprint)")
    depth_normals: Literal["model", "depth"] = opt(
        "model", "normal of the point-to-plane residual: model (the posed model's, noise-free) or depth (the depth "
                 "map's finite differences)")
    depth_max_pairs: int = opt(
        0, "at most about this many depth pairs per association (a fixed hash of the pixel: the same ones each "
           "time), the depth weight scaled by all / kept; 0: all", min=0)
    lambda_id: float = opt(1.0, "weight of the identity prior (as lambda_exp)", min=0)

    def __post_init__(self):
        super().__post_init__()
        for name, allowed in (("depth_association", ("pixel", "vertex")), ("depth_lookup", ("bilinear", "nearest")),
                              ("depth_normals", ("model", "depth"))):
            if getattr(self, name) not in allowed:
                raise OptionsError(f"{name} must be {' or '.join(allowed)}, got {getattr(self, name)!r}")

    def contour_sigma_for(self, camera: Camera) -> float:
        """``contour_sigma_px`` in the pixels of ``camera`` (scaled by its width / 640)."""
        return self.contour_sigma_px * camera.width / 640.0


# ---------------------------------------------------------------------------------------- problem
def whitened_jacobian(blocks, n_params: int, phi: np.ndarray) -> np.ndarray:
    """The whitened residuals' Jacobian ``(m, n_params)`` of ``blocks`` (ResidualBlocks stepped in
    the tangent of the rotation) in the absolute parameters: the rotation columns mapped from the
    tangent to the rotation vector ``phi`` by the left Jacobian of SO(3)."""
    rows = []
    for b in blocks:
        J = np.zeros((b.r.size, n_params))
        J[:, b.cols if b.cols is not None else slice(None)] = b.J
        rows.append(np.sqrt(b.weights if b.weights is not None else 1.0)[..., None] * J)
    J = np.vstack(rows)
    J[:, :3] = J[:, :3] @ so3_left_jacobian(phi)
    return J


def landmark_core(full_model, landmark_vertices: np.ndarray) -> np.ndarray:
    """``(3k, K_id, K_exp) float64``: the full model's core rows of its ``landmark_vertices`` (``k``
    of them, x, y, z each), as :class:`FrameProblem`'s ``landmark_core`` takes them on any level of
    the same build (a level's vertices are rows of the full model: ``alpha, beta`` mean the same)."""
    v = np.asarray(landmark_vertices, np.int64).ravel()
    return np.ascontiguousarray(np.asarray(full_model.core_rows(v), np.float64).transpose(2, 0, 1))


def _landmark_ids(model, landmark_vertices, L: np.ndarray, landmark_core) -> np.ndarray:
    """The landmarks' problem row ids: their model vertices, or with ``landmark_core`` rows ``n..``
    after every model vertex (``np.unique`` sorts them last), checked against ``L (49, 2)``."""
    lv = np.asarray(landmark_vertices, dtype=np.int64).ravel()
    if L.shape != (lv.size, 2):
        raise InputError("landmarks", f"expected ({lv.size}, 2) landmarks, got {L.shape}")
    if landmark_core is None:
        return lv
    if landmark_core.shape != (3 * lv.size, model.id_dims, model.exp_dims):
        raise InputError("landmark_core", f"expected ({3 * lv.size}, {model.id_dims}, {model.exp_dims}) rows, "
                                          f"got {landmark_core.shape}")
    return model.n_vertices + np.arange(lv.size)


def _contour_points(model, options, contour_vertices, contour_landmarks, fixed: bool) -> tuple:
    """``(vertices (m,), points (m, 2) px, image normals (m, 2))`` of the contour term's usable points
    (none without both inputs or with ``use_contours`` off); ``fixed``: no image normal needed."""
    from .contours import image_contour_normals

    empty = (np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)))
    if not (options.use_contours and contour_vertices is not None and contour_landmarks is not None):
        return empty
    U = np.asarray(contour_landmarks, dtype=np.float64)
    cv = np.asarray(contour_vertices, dtype=np.int64).ravel()
    if U.shape != (cv.size, 2):
        raise InputError("contour_landmarks", f"expected ({cv.size}, 2) points, got {U.shape}")
    if cv.size and (cv.min() < -1 or cv.max() >= model.n_vertices):
        raise InputError("contour_vertices", f"indices outside [-1, {model.n_vertices})")
    N = image_contour_normals(U)
    if fixed:  # both coordinates count
        N = np.where(np.isfinite(U).all(axis=1)[:, None], 0.0, np.nan) + np.zeros_like(U)
    use = (cv >= 0) & np.isfinite(N).all(axis=1)
    return cv[use], U[use], N[use]


def _rows_with_landmarks(model, rows: np.ndarray, core_rows, landmark_core: np.ndarray, widen_below: int):
    """``(3k, K_id, K_exp)`` slabs of a problem's ``rows``: the model's for rows below ``n_vertices``,
    ``landmark_core``'s for the landmark rows after them (float64 up to ``widen_below`` rows, else the
    model rows' stored dtype)."""
    n = model.n_vertices
    real, virt = rows[rows < n], rows[rows >= n] - n
    pos = core_rows.positions(real) if core_rows is not None else None
    wide = rows.size <= widen_below
    if pos is not None:
        G = core_rows.gather(pos, np.float64 if wide else core_rows.slabs.dtype)
    else:
        G = core_subset(model, real, widen_below=widen_below if wide else 0).transpose(2, 0, 1)
    K1, K2 = model.id_dims, model.exp_dims
    lm = landmark_core.reshape(-1, 3, K1, K2)[virt].reshape(-1, K1, K2)
    return np.ascontiguousarray(np.concatenate([G, lm.astype(G.dtype, copy=False)]))


class FrameProblem:
    """Stage-1 objective at a fixed depth association: landmarks, contours, depth, priors.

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
        Rows up to which the core is contracted in float64 (:func:`~.core_rows.core_subset`).
    depth_weight : float
        Factor on the depth weight ``1 / depth_sigma_mm^2`` (``n_all / n_kept`` for a subsample of
        the pairs, :func:`subsample_pairs`, so that the term keeps its weight).
    contour_vertices : (17,) int64 or None
        The model vertex each contour line contributes (its silhouette vertex at the current
        fit, :class:`~femtools.fitting.contours.ContourSelector`), -1 for none (skipped).
    contour_landmarks : (17, 2) float64 or None, px
        The detected contour landmarks in line order, NaN rows missing (skipped). No contour
        term without both, or with ``options.use_contours`` false.
    core_rows : femtools.fitting.core_rows.CoreRows or None
        Where to gather the rows from when they are all in its set (the same values as from the
        model, without striding through its core).
    landmark_core : (3 * 49, K_id, K_exp) float or None
        The landmarks' own core rows, in ``landmark_vertices`` order (x, y, z per landmark), used
        instead of the model's rows of ``landmark_vertices``: a pyramid level's landmark vertex is
        the surviving vertex nearest the full model's, millimetres away on a coarse level, and the
        full model's rows put the landmark where it is (:func:`landmark_core`). Kept as extra
        problem rows after the model's vertices.
    """

    def __init__(self, model, camera: Camera, landmark_vertices: np.ndarray, landmarks: np.ndarray,
                 pairs: DepthPairs | None, options: FitTermsOptions, *, widen_below: int = 200,
                 depth_weight: float = 1.0, contour_vertices: np.ndarray | None = None,
                 contour_landmarks: np.ndarray | None = None, core_rows: CoreRows | None = None,
                 landmark_core: np.ndarray | None = None):
        L = np.asarray(landmarks, dtype=np.float64)
        lv = _landmark_ids(model, landmark_vertices, L, landmark_core)
        ok = np.isfinite(L).all(axis=1)
        self.model, self.camera, self.options = model, camera, options
        self.sl_a, self.sl_b, self.n_params = param_slices(model)
        self.uv = L[ok]
        # fixed jaw vertices: point-to-point (two rows per point), else point-to-line (one)
        self.c_fixed = getattr(options, "contour_mode", "silhouette") == "fixed"
        cv, self.uv_c, self.n_c = _contour_points(model, options, contour_vertices, contour_landmarks, self.c_fixed)
        self.pairs = pairs if pairs is not None and len(pairs) else None
        dv = self.pairs.vertex.ravel() if self.pairs is not None else np.zeros(0, np.int64)
        n_l, n_c = int(ok.sum()), cv.size
        self.rows, inv = np.unique(np.concatenate([lv[ok], cv, dv]), return_inverse=True)
        self.i_lm = inv[:n_l]
        self.i_c = inv[n_l:n_l + n_c]
        self.i_d = inv[n_l + n_c:].reshape(-1, self.pairs.vertex.shape[1]) if self.pairs is not None else None
        if self.i_d is not None:
            nc = self.i_d.shape[1]
            self._d_cols = (3 * self.i_d[:, :, None] + np.arange(3)).ravel()
            self._d_ptr = np.arange(0, 3 * nc * len(self.i_d) + 1, 3 * nc)
        self._G = self._last_A = self._last_eval = None
        pos = core_rows.positions(self.rows) if core_rows is not None else None
        if landmark_core is not None:
            self._G = _rows_with_landmarks(model, self.rows, core_rows, landmark_core, widen_below)
            self.core = self._G.transpose(1, 2, 0)
            pos = None
        elif pos is not None:
            # (3k, K_id, K_exp): float64 up to widen_below rows, else the stored dtype, as core_subset
            self._G = core_rows.gather(pos, np.float64 if self.rows.size <= widen_below else core_rows.slabs.dtype)
            self.core = self._G.transpose(1, 2, 0)
        else:
            self.core = core_subset(model, self.rows, widen_below=widen_below)
            if self.rows.size <= max(widen_below, 200):
                self._G = np.ascontiguousarray(self.core.transpose(2, 0, 1))
        self.w_lm = 1.0 / options.landmark_sigma_for(camera) ** 2
        self.w_c = 1.0 / options.contour_sigma_for(camera) ** 2
        self.w_d = float(depth_weight) / options.depth_sigma_mm ** 2
        # float32 rows round the shape at ~eps |S|: 4x that per residual is the cost below which
        # LM cannot compare two points (LMOptions.cost_atol; 0 in float64)
        self.cost_atol = 0.0
        if self.core.dtype == np.float32 and self.rows.size:
            S0 = core_rows.mean_shape[pos] if pos is not None else self.shape(model.mu_alpha, model.mu_beta)
            e = 4.0 * _EPS32 * float(np.sqrt(np.mean(S0 ** 2)))
            n_d = 0 if self.pairs is None else len(self.pairs)
            # landmarks: px per mm of a face at 500 mm or farther
            e_px2 = (camera.fx * e / 500.0) ** 2
            self.cost_atol = 0.5 * (n_d * self.w_d * e ** 2 + self.uv.size * self.w_lm * e_px2
                                    + (self.uv_c.size if self.c_fixed else len(self.uv_c)) * self.w_c * e_px2)
        self._i_img = np.concatenate([self.i_lm, self.i_c])
        # the problem row of each residual row: two per landmark (u, v), one per contour point (two fixed)
        c_rows = np.repeat(np.arange(n_c), 2) if self.c_fixed else np.arange(n_c)
        self._row_index = self._i_img[np.concatenate([np.repeat(np.arange(n_l), 2), n_l + c_rows])]
        # the priors' residual weights, as prior_block floors them
        self._priors = tuple(
            (mu, np.sqrt(lam) / np.maximum(np.asarray(sg, np.float64), 1e-12 * max(float(np.max(sg)), 1e-300))
             if lam > 0 else None, cols)
            for mu, sg, lam, cols in ((model.mu_alpha, model.sigma_alpha, options.lambda_id, self.sl_a),
                                      (model.mu_beta, model.sigma_beta, options.lambda_exp, self.sl_b)))
        self.terms = tuple(n for n, on in (("landmarks", self.uv.size > 0), ("contours", len(self.uv_c) > 0),
                                           ("depth", self.pairs is not None),
                                           ("prior_id", options.lambda_id > 0), ("prior_exp", options.lambda_exp > 0))
                           if on)

    # -------------------------------------------------------------- parameters
    def pack(self, R, t, alpha, beta) -> np.ndarray:
        return pack(R, t, alpha, beta)

    def unpack(self, x):
        return unpack(x, self.model)

    def retract(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """``x + dx`` with the rotation composed on the left: ``R <- expm([dw]x) R``."""
        return retract_rotvec(x, dx)

    def shape(self, alpha, beta) -> np.ndarray:
        """``S`` of the problem's rows, ``(k, 3)`` mm, model frame."""
        return self._contract(alpha, beta, False)[0].reshape(-1, 3)

    def _contract(self, alpha, beta, jacobian: bool, flat: bool = False):
        """``S (3k,)`` and, with ``jacobian``, ``C x3 beta (K_id, k, 3)`` and ``C x2 alpha (K_exp, k, 3)``
        (with ``flat``, the same as ``(3k, K_id)`` and ``(3k, K_exp)``)."""
        K1, K2 = self.model.id_dims, self.model.exp_dims
        if self._G is None:
            a = np.asarray(alpha, dtype=np.float64)
            b = np.asarray(beta, dtype=np.float64)
            if not jacobian:
                A = bilinear_jacobians(self.core, None, b)[1]
                return (A @ a.astype(A.dtype)).astype(np.float64), None, None
            S, At, Bt = bilinear_jacobians(self.core, a, b)
        else:
            S, At, Bt = self._contract_rows(alpha, beta, jacobian)
            if not jacobian:
                return S, None, None
        if flat:
            return S, At, Bt
        return S, At.T.reshape(K1, -1, 3), Bt.T.reshape(K2, -1, 3)

    def _contract_rows(self, alpha, beta, jacobian: bool):
        """``S (3k,)``, ``C x3 beta`` ``(3k, K_id)`` and ``C x2 alpha`` ``(3k, K_exp)`` (None without
        ``jacobian``), row-major float64.

        A core of up to ``max(widen_below, 200)`` rows is kept as ``(3k, K_id, K_exp)`` slabs, so
        that ``C x3 beta`` is one GEMV and ``C x2 alpha`` one stacked product (on a landmark
        fit's few rows the Python of the per-identity-slab loop of :func:`bilinear_jacobians`
        costs more than its arithmetic: BENCHMARKS.md, "one-off measurements"); the last
        ``C x3 beta`` is kept, as LM asks for the Jacobian at the point it has just evaluated.
        """
        K1, K2 = self.model.id_dims, self.model.exp_dims
        a = np.asarray(alpha, dtype=np.float64)
        b = np.asarray(beta, dtype=np.float64)
        if self._G is None:
            S, dA, dB = bilinear_jacobians(self.core, a, b)
            return S, np.ascontiguousarray(dA), (np.ascontiguousarray(dB) if jacobian else None)
        G = self._G
        key = b.tobytes()
        if self._last_A is None or self._last_A[0] != key:
            # in the rows' dtype (a float32 GEMV reads half the bytes: 3x faster), widened once:
            # the Jacobian's einsums on float32 operands cost 2.5x
            self._last_A = (key, (G.reshape(-1, K2) @ b.astype(G.dtype)).reshape(-1, K1).astype(np.float64))
        At = self._last_A[1]
        S = At @ a
        if not jacobian:
            return S, At, None
        return S, At, self._contract_alpha(a)

    def _contract_alpha(self, a) -> np.ndarray:
        """``C x2 alpha`` ``(3k, K_exp)`` float64 from the slabs (one stacked vector-matrix product)."""
        return np.matmul(np.asarray(a, self._G.dtype), self._G).astype(np.float64)

    # -------------------------------------------------------------- terms
    def blocks(self, x: np.ndarray, jacobian: bool = True) -> list[ResidualBlock]:
        """The residual blocks at ``x`` (Jacobians in the increment ``(w, dt, dalpha, dbeta)``)."""
        R, t, alpha, beta = self.unpack(x)
        o, m = self.options, self.model
        # At (3k, K_id): C x3 beta per row; Bt (3k, K_exp): C x2 alpha per row; A3, B3 the same as
        # (K, k, 3) views for the few rows of the landmark and contour terms
        S, At, Bt = self._contract(alpha, beta, jacobian, flat=True)
        K1, K2 = m.id_dims, m.exp_dims
        A3 = None if At is None else At.T.reshape(K1, -1, 3)
        B3 = None if Bt is None else Bt.T.reshape(K2, -1, 3)
        S = S.reshape(-1, 3)
        RS = S @ R.T
        X = RS + t
        out = []
        if self.uv.size:
            r, J = self._reprojection(X, RS, R, A3, B3, self.i_lm, jacobian)
            r = (r - self.uv).ravel()
            out.append(ResidualBlock("landmarks", r, None if J is None else J.reshape(-1, self.n_params), None,
                                     np.full(r.size, self.w_lm)))
        if len(self.uv_c):
            r, J = self._reprojection(X, RS, R, A3, B3, self.i_c, jacobian)
            if self.c_fixed:
                r = (r - self.uv_c).ravel()
                J = None if J is None else J.reshape(-1, self.n_params)
            else:
                # point-to-line: only the offset across the image contour counts
                r = np.einsum("mi,mi->m", self.n_c, r - self.uv_c)
                if J is not None:
                    J = np.einsum("mi,mip->mp", self.n_c, J)
            out.append(ResidualBlock("contours", r, J, None, np.full(r.size, self.w_c)))
        if self.pairs is not None:
            p, idx = self.pairs, self.i_d
            RSp = np.einsum("jc,jcd->jd", p.bary, RS[idx])                # R s of each model point
            r = np.einsum("ij,ij->i", p.n, RSp + t - p.q)
            J = None
            if jacobian:
                J = np.empty((len(r), self.n_params))
                J[:, :3] = np.cross(RSp, p.n)                             # n . (w x R s) = w . (R s x n)
                J[:, 3:6] = p.n
                from scipy.sparse import csr_matrix  # here: `femtools fit --help` need not import it

                mn = p.n @ R                                              # R^T n: the plane in the model frame
                # sum_c bary_c (R^T n)^T dS(vertex_c): one sparse (pairs, 3k) map of the Jacobian rows,
                # bary_c (R^T n)_d at row 3 vertex_c + d (measured: 9 ms where a gather and einsum per
                # corner took 35 ms for 21.7K pairs of the full model)
                Pm = csr_matrix(((p.bary[:, :, None] * mn[:, None, :]).ravel(), self._d_cols, self._d_ptr),
                                shape=(len(r), S.size))
                J[:, self.sl_a] = Pm @ At
                J[:, self.sl_b] = Pm @ Bt
            out.append(ResidualBlock("depth", r, J, None, np.full(r.size, self.w_d), o.depth_loss,
                                     o.depth_loss_scale_mm))
        if o.lambda_id > 0:
            out.append(prior_block("prior_id", alpha, m.mu_alpha, m.sigma_alpha, o.lambda_id, self.sl_a,
                                   jacobian=jacobian))
        if o.lambda_exp > 0:
            out.append(prior_block("prior_exp", beta, m.mu_beta, m.sigma_beta, o.lambda_exp, self.sl_b,
                                   jacobian=jacobian))
        return out

    def _reprojection(self, X, RS, R, A3, B3, idx, jacobian: bool):
        """``pi(X[idx])`` ``(m, 2)`` px and its Jacobian ``(m, 2, p)`` in the increment (or None)."""
        Xl = X[idx]
        uv, Jp = self.camera.projection(Xl, jacobian)             # Jp (m, 2, 3) px/mm
        if not jacobian:
            return uv, None
        J = np.empty((len(Xl), 2, self.n_params))
        J[:, :, :3] = -Jp @ skew(RS[idx])                         # d/dw of R s: -[R s]x
        J[:, :, 3:6] = Jp
        M = Jp @ R                                                # (m, 2, 3): d pi / d s
        J[:, :, self.sl_a] = np.einsum("mij,kmj->mik", M, A3[:, idx])
        J[:, :, self.sl_b] = np.einsum("mij,kmj->mik", M, B3[:, idx])
        return uv, J

    def __call__(self, x: np.ndarray, jacobian: bool = True) -> NormalEquations:
        if self.pairs is None:
            return self._image_normal_equations(x, jacobian)
        return normal_equations(self.blocks(x, jacobian), self.n_params)

    def _image_normal_equations(self, x: np.ndarray, jacobian: bool) -> NormalEquations:
        """:func:`normal_equations` of :meth:`blocks` without depth, fused: the landmark and contour
        rows projected together, ``J^T W J`` as one product, the priors added on the diagonal (on
        a landmark fit's few rows the generic path's Python per evaluation costs more than its
        arithmetic: BENCHMARKS.md, "one-off measurements"; tested equal to it)."""
        key = x.tobytes()
        if self._last_eval is not None and self._last_eval[0] == key:
            # LM asks for the Jacobian at the point whose cost it has just evaluated
            R, alpha, beta, S, At, RS, Jp, r_l, r_c, costs, r_p, cost = self._last_eval[1]
        else:
            R, t, alpha, beta = self.unpack(x)
            S, At, _ = self._contract_rows(alpha, beta, False)
            RS = S.reshape(-1, 3) @ R.T
            Xi = RS[self._i_img] + t
            # the Jacobian of the projection with it: LM asks for it at most points it evaluates
            uv, Jp = self.camera.projection(Xi, True)
            n_l = len(self.uv)
            r_l = (uv[:n_l] - self.uv).ravel()
            r_c = (uv[n_l:] - self.uv_c).ravel() if self.c_fixed else \
                np.einsum("mi,mi->m", self.n_c, uv[n_l:] - self.uv_c)
            costs, r_p = {}, []
            if n_l:
                costs["landmarks"] = 0.5 * self.w_lm * float(r_l @ r_l)
            if len(r_c):
                costs["contours"] = 0.5 * self.w_c * float(r_c @ r_c)
            for name, p, (mu, w, cols) in zip(("prior_id", "prior_exp"), (alpha, beta), self._priors):
                if w is not None:
                    r_p.append((w, w * (p - mu), cols))
                    costs[name] = 0.5 * float(r_p[-1][1] @ r_p[-1][1])
            cost = sum(costs.values())
            self._last_eval = (key, (R, alpha, beta, S, At, RS, Jp, r_l, r_c, costs, r_p, cost))
        if not jacobian:
            return NormalEquations(cost, None, None, dict(costs))
        n_l = len(self.uv)
        Bt = self._contract_alpha(alpha) if self._G is not None else self._contract_rows(alpha, beta, True)[2]
        # one row of the whitened Jacobian per residual: q^T dX/dx with q the row of d pi / dX
        # (a contour row: nhat^T d pi / dX), and dX/dx = [-[R s]x, I, R C x3 beta, R C x2 alpha]
        sl, sc = np.sqrt(self.w_lm), np.sqrt(self.w_c)
        Q = np.empty((2 * n_l + len(r_c), 3))
        np.multiply(Jp[:n_l].reshape(-1, 3), sl, out=Q[:2 * n_l])   # Jp (m, 2, 3) px/mm
        if self.c_fixed:
            np.multiply(Jp[n_l:].reshape(-1, 3), sc, out=Q[2 * n_l:])
        else:
            nc = sc * self.n_c
            Q[2 * n_l:] = nc[:, :1] * Jp[n_l:, 0] + nc[:, 1:] * Jp[n_l:, 1]
        rows = self._row_index
        v = RS[rows]
        Jw = np.empty((len(Q), self.n_params))
        Jw[:, 0] = v[:, 1] * Q[:, 2] - v[:, 2] * Q[:, 1]          # (R s) x q: d/dw of q . (R s)
        Jw[:, 1] = v[:, 2] * Q[:, 0] - v[:, 0] * Q[:, 2]
        Jw[:, 2] = v[:, 0] * Q[:, 1] - v[:, 1] * Q[:, 0]
        Jw[:, 3:6] = Q
        QR = Q @ R                                                # q^T R: the row in the model frame
        k = S.size // 3
        Jw[:, self.sl_a] = np.einsum("rj,rjk->rk", QR, At.reshape(k, 3, -1)[rows])
        Jw[:, self.sl_b] = np.einsum("rj,rjk->rk", QR, Bt.reshape(k, 3, -1)[rows])
        rw = np.concatenate([sl * r_l, sc * r_c])
        H = Jw.T @ Jw
        g = Jw.T @ rw
        for w, r, cols in r_p:
            H.flat[cols.start * (self.n_params + 1):cols.stop * (self.n_params + 1):self.n_params + 1] += w * w
            g[cols] += w * r
        return NormalEquations(cost, g, H, costs)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Every residual whitened, ``sqrt(w) r`` stacked ``(m,)`` (landmarks, contours, depth, priors).

        With ``depth_loss="linear"`` the cost is ``1/2 |residuals|^2``, what
        ``scipy.optimize.least_squares`` minimises; a robust depth loss is scipy's same loss
        with ``f_scale = depth_loss_scale_mm / depth_sigma_mm``, applied to every residual.
        """
        return np.concatenate([np.sqrt(b.weights if b.weights is not None else 1.0) * b.r
                               for b in self.blocks(x, jacobian=False)])

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d residuals / d x`` ``(m, p)`` in the absolute parameters (rotation vector ``phi``)."""
        return whitened_jacobian(self.blocks(x, jacobian=True), self.n_params, x[:3])

    def block_rms(self, x: np.ndarray) -> dict:
        """RMS residual of each block with residuals at ``x`` (name -> float, the block's unit)."""
        if self.pairs is None:  # the fused evaluation's residuals (cached when LM has just evaluated x)
            self._image_normal_equations(x, False)
            r_l, r_c, _, r_p = self._last_eval[1][7:11]
            named = [("landmarks", r_l), ("contours", r_c)] + [
                (n, r) for n, (_, r, _) in zip([n for n, (_, w, _) in zip(("prior_id", "prior_exp"), self._priors)
                                                if w is not None], r_p)]
        else:
            named = [(b.name, b.r) for b in self.blocks(x, jacobian=False)]
        return {n: float(np.sqrt(np.mean(r ** 2))) for n, r in named if r.size}

    def posed(self, x: np.ndarray) -> np.ndarray:
        """Camera-frame positions of the problem's rows ``(k, 3)``, mm."""
        R, t, alpha, beta = self.unpack(x)
        return self.shape(alpha, beta) @ R.T + t
