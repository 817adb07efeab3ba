"""Stage 5 of the one-frame fit (paper III-A): "identity and expression parameters are further
refined by fitting the color image with the fixed albedo texture".

Pose ``R, t``, identity ``alpha`` and expression ``beta`` are refined against the colour image with
the albedo and the SH lighting of the appearance stages fixed, keeping the landmark, depth and
prior terms of stage 1 (a :class:`~femtools.fitting.energies.FrameProblem`, composed, not changed).

The model colour is the renderer's: vertex ``v`` is shaded ``c_v = a_v * (Y(n_v) l)``
(:mod:`femtools.geometry.sh`; ``a_v`` the fixed albedo, ``l (nb, 3)`` in camera axes) with the posed
unit normal ``n_v = R m_v / |m_v|``, ``m_v = sum_f (S_b - S_a) x (S_c - S_a)`` over the triangles
around ``v``; a point inside a triangle mixes its corners' colours by its weights (Gouraud).

The colour term (one RGB residual per sample, ``observed - model``, colour units)
--------------------------------------------------------------------------------
Samples are made from the ray-cast renderer at the current shape and pose (visibility), from the
face region, seen at ``cos >= min_view_cos``; they are fixed during LM and made anew each round.

- ``pixel`` (default): each face pixel ``p`` keeps the triangle it sees; its ray meets that
  triangle at ``lam d_p = P_0 + b_1 (P_1 - P_0) + b_2 (P_2 - P_0)`` (a 3x3 solve per pixel), and
  ``r_p = I(p) - sum_c b_c c_c``. The image is never interpolated: the residual is exact at the
  truth of a noise-free render and does not jump when the samples are made anew. Moving the
  corners moves the hit, ``db = inv(A)[1:] dX`` with ``dX`` the motion of the point at fixed
  weights, and the colour along the triangle by ``(c_1 - c_0, c_2 - c_0) db``.
- ``point``: the surface point ``X`` a pixel saw stays fixed on the mesh (its weights), and
  ``r = I(pi(X)) - sum_c b_c c_c`` with ``I`` sampled bilinearly; Jacobian through the image
  gradient ``dI/du dpi/dX`` (Face2Face's form). The bilinear image differs from the continuous one
  between pixel centres, so the optimum moves with the samples (point samples ended at a clearly
  larger median error than pixel samples: BENCHMARKS.md, "fitting, stage 5", variants).
- ``vertex``: each visible vertex, as ``point`` (Face2Face's samples).

``dI/du`` is the exact derivative of the bilinear interpolant (the Jacobian is the residual's own
derivative, so Levenberg-Marquardt's model matches it); ``smooth_px`` blurs the image first.

Jacobian (analytic, in the increment ``(w, dt, dalpha, dbeta)`` of :meth:`FrameProblem.retract`)::

    dr = M [-[X - t]x, I, R dS/dalpha, R dS/dbeta]  -  sum_c b_c dc_c
    dc_v = a_v * l^T dY/dn ( -[n_v]x dw + R (I - n n^T) / |m_v| dm_v )

``M (3, 3)`` the change of ``r`` per camera-frame mm of the sample's motion at fixed vertex colours
(``dI/du dpi/dX`` for point and vertex samples, ``-(c_1 - c_0, c_2 - c_0) inv(A)[1:]`` for pixels),
``dS`` from the core (:func:`~femtools.solvers.lm.bilinear_jacobians`), ``dY/dn`` from
:func:`~femtools.geometry.sh.sh_basis_jacobian`, and ``dm_v = sum_f sum_i (S_{i+2} - S_{i+1}) x dS_i``
over each triangle's corners ``i``: a normal moves with its whole one-ring, whose core rows are
contracted with the samples'.

The robust loss acts on the RGB norm ``|r|`` (a highlight or a shadow spoils the three channels
together, as in the appearance fit) by IRLS: the term is a
:class:`~femtools.solvers.lm.GramBlock` with per-sample weights ``rho'(|r|^2 / s^2)``, so
its gradient is exact and LM never increases the cost.

Each round makes anew what LM keeps fixed, the samples and the depth pairs (stage 1's projective
association, :mod:`.association`, at ``terms.depth_max_distance_mm``), then takes at most
``iterations_per_round`` LM steps on all unknowns; it stops when a round moved 95 % of the samples
by at most ``motion_tol_mm`` (the loop is :func:`.rounds.solve_rounds`; each round's LM starts at
the last one's damping).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from ..errors import InputError, OptionsError
from ..geometry.camera import Pose
from ..geometry.points import cross
from ..geometry.rotations import skew, so3_left_jacobian
from ..model.bilinear import bilinear_jacobians
from ..options import opt
from ..solvers.lm import GramBlock, normal_equations
from ..solvers.losses import LOSSES, Loss, robust_rho
from .association import DepthMap, DepthPairs, associate_depth, subsample_pairs
from .contours import contour_landmarks
from .core_rows import core_subset, model_rows
from .energies import FitTermsOptions, FrameProblem
from .landmarks_depth import StageFit
from .params import pack, unpack
from .photometric_samples import ColorImage, ColorSamples, color_samples
from .rounds import Correspondences, RoundsCriteria, solve_rounds

__all__ = ["PhotometricOptions", "PhotometricProblem", "refine_photometric"]


@dataclass(frozen=True, kw_only=True)
class PhotometricOptions:
    """Options of the photometric refinement (stage 5); why the defaults: docs/fit_defaults.md."""

    color_sigma: float = opt(
        0.03, "standard deviation of a colour residual per channel, [0, 1] units (the weight is 1 / sigma^2): the "
              "sensor's noise and the appearance fit's error together", gt=0)
    loss: Loss = opt(
        "arctan", "robust loss on each sample's RGB residual norm (IRLS), against highlights, shadows, occluders and "
                  "samples across an occluding edge; arctan redescends fastest")
    loss_scale: float = opt(0.05, "inlier scale of the robust loss, colour units (RGB norm)", gt=0)
    smooth_px: float = opt(
        0.0, "standard deviation of a Gaussian blur of the colour image, px: smooths the image gradients of point and "
             "vertex samples, but biases the fit (the model colours are not blurred)", min=0, max=100)
    min_view_cos: float = opt(
        0.3, "sample only where the surface normal makes cos >= this with the ray to the camera (grazing pixels mix "
             "the background in)", min=-1, lt=1)
    samples: Literal["pixel", "point", "vertex"] = opt(
        "pixel", "what the colour term compares: pixel (a face pixel with the model where its ray meets its "
                 "triangle), point (a surface point, fixed on the mesh, with the image) or vertex (Face2Face's)")
    max_samples: int = opt(0, "at most this many samples per round, evenly spread, the weight scaled by all / kept; "
                              "0: all", min=0)
    normal_jacobian: bool = opt(
        True, "differentiate the shading through the vertex normals (their one-rings); false: only the motion of "
              "the sample (Face2Face's cheaper approximation)")
    landmark_weight: float = opt(1.0, "factor on the kept landmark term's weight (1 / terms_landmark_sigma_px^2); "
                                      "0 drops the term", min=0)
    depth_weight: float = opt(1.0, "factor on the kept depth term's weight (1 / terms_depth_sigma_mm^2); 0 drops it "
                                   "(colour alone pins depth and scale loosely)", min=0)
    rounds: int = opt(5, "most rounds (samples and depth pairs made anew, then Levenberg-Marquardt steps)", min=1)
    iterations_per_round: int = opt(4, "most Levenberg-Marquardt steps per round", min=1)
    motion_tol_mm: float = opt(
        0.15, "converged when a round moved 95 % of the samples' surface points by at most this, mm (a few at the "
              "silhouette and occluding edges change triangles every round)", min=0)
    tol: float = opt(1e-9, "relative tolerance of the LM cost-decrease, step and gradient tests", gt=0)
    occlusion_mm: float = opt(
        10.0, "drop a colour sample where the measured depth lies more than this in front of the model (an "
              "occluder, whose colour would pull the shape), mm; 0: keep them", min=0)
    albedo_smooth_mm: float = opt(
        0.0, "before the refinement, correct the fixed albedo by the image's smooth de-lit ratio (log colour over "
             "model colour, Gaussian-averaged over the surface with this standard deviation, mm); 0: off", min=0)

    def __post_init__(self):
        if not (self.color_sigma > 0 and self.loss_scale > 0):
            raise OptionsError("color_sigma and loss_scale must be > 0")
        if self.samples not in ("pixel", "point", "vertex"):
            raise OptionsError(f"samples must be pixel, point or vertex, got {self.samples!r}")
        if self.loss not in LOSSES:
            raise OptionsError(f"loss must be one of {', '.join(LOSSES)}, got {self.loss!r}")
        if not (self.smooth_px >= 0 and -1.0 <= self.min_view_cos < 1.0):
            raise OptionsError("smooth_px must be >= 0 and min_view_cos in [-1, 1)")
        if self.max_samples < 0 or min(self.landmark_weight, self.depth_weight) < 0:
            raise OptionsError("max_samples, landmark_weight and depth_weight must be >= 0")
        if self.rounds < 1 or self.iterations_per_round < 1:
            raise OptionsError("rounds and iterations_per_round must be >= 1")
        if not self.occlusion_mm >= 0:
            raise OptionsError("occlusion_mm must be >= 0 (0: off)")
        if not (self.motion_tol_mm >= 0 and self.tol > 0):
            raise OptionsError("motion_tol_mm must be >= 0 and tol > 0")



# ---------------------------------------------------------------------------------------- problem
class PhotometricProblem:
    """Stage-5 objective at fixed samples and depth pairs: a :class:`FrameProblem` plus the colour term.

    Parameters
    ----------
    base : FrameProblem
        Landmarks, depth and priors (their weights as built).
    image : ColorImage
        The frame's colour image in ``base.camera``.
    samples : ColorSamples
    albedo : (n, 3) float64
        Per-vertex albedo of the model (fixed).
    sh : (nb, 3) float64
        SH lighting, camera axes (fixed).
    options : PhotometricOptions
    widen_below : int
        Rows up to which the core is contracted in float64 (:func:`~.core_rows.core_subset`).
    """

    def __init__(self, base: FrameProblem, image: ColorImage, samples: ColorSamples, albedo: np.ndarray,
                 sh: np.ndarray, options: PhotometricOptions, *, widen_below: int = 200):
        from scipy.sparse import csr_matrix

        from ..geometry.sh import order_of

        m = base.model
        self.base, self.image, self.options, self.model, self.camera = base, image, options, m, base.camera
        self.n_params, self.sl_a, self.sl_b = base.n_params, base.sl_a, base.sl_b
        self.samples, self.kind = samples, samples.kind
        corners = np.asarray(samples.corners, dtype=np.int64)
        k, c = corners.shape
        self.U, local = np.unique(corners, return_inverse=True)  # the vertices whose colours are used
        self.local = local.reshape(k, c)
        # a sample is a weighted sum over its corners: one sparse (k, u) map carries positions,
        # colours and their Jacobians; in "pixel" samples its weights move with the ray's hit
        self._indptr, self._indices = np.arange(0, k * c + 1, c), self.local.ravel()
        self.B0 = self._bary(np.asarray(samples.bary, np.float64))
        if self.kind == "pixel":
            h, w = image.shape
            rows, cols = np.divmod(np.asarray(samples.pixels, np.int64), w)
            cam = base.camera
            self.rays = np.column_stack([(cols - cam.cx) / cam.fx, (rows - cam.cy) / cam.fy, np.ones(k)])
            self.observed = image.image.reshape(-1, 3)[samples.pixels]
        F = np.asarray(m.faces, dtype=np.int64)
        # the triangles around those vertices and their corners: the rows the normals depend on
        inc = csr_matrix((np.ones(F.size), (F.ravel(), np.repeat(np.arange(len(F)), 3))), shape=(m.n_vertices, len(F)))
        faces = np.unique(inc[self.U].indices)
        self.rows, inv = np.unique(np.concatenate([self.U, F[faces].ravel()]), return_inverse=True)
        self.i_u = inv[: self.U.size]
        self.f_local = inv[self.U.size:].reshape(-1, 3)
        self.inc = inc[self.U][:, faces].tocsr()  # (u, faces): sums face normals into vertex normals
        self.core = core_subset(m, self.rows, widen_below=widen_below)
        self.albedo = np.asarray(albedo, dtype=np.float64)[self.U]
        self.sh = np.asarray(sh, dtype=np.float64)
        self.order = order_of(self.sh.shape[0])
        self.w = float(samples.weight) / options.color_sigma ** 2
        self.terms = base.terms + (("photometric",) if k else ())
        self.cost_atol = base.cost_atol

    def _bary(self, b: np.ndarray):
        from scipy.sparse import csr_matrix

        return csr_matrix((b.ravel(), self._indices, self._indptr), shape=(len(self._indptr) - 1, self.U.size))

    # -------------------------------------------------------------- parameters (the base's)
    def unpack(self, x):
        return unpack(x, self.model)

    def retract(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        return self.base.retract(x, dx)

    # -------------------------------------------------------------- the colour term
    def _shape(self, x: np.ndarray, jacobian: bool):
        """``R, t``, the rows' shape ``S (r, 3)`` mm and, with ``jacobian``, ``dS / d(alpha, beta)`` vertex-major
        ``(r, 3, K_id + K_exp)`` float64 (the layout every product below reads row by row)."""
        R, t, alpha, beta = self.unpack(x)
        if not jacobian:
            A = bilinear_jacobians(self.core, None, beta)[1]
            return R, t, np.asarray(A @ np.asarray(alpha, A.dtype), np.float64).reshape(-1, 3), None
        S, dA, dB = bilinear_jacobians(self.core, alpha, beta)
        K1 = dA.shape[1]
        D = np.empty((S.size // 3, 3, K1 + dB.shape[1]))
        D[:, :, :K1] = dA.reshape(-1, 3, K1)
        D[:, :, K1:] = dB.reshape(-1, 3, dB.shape[1])
        return R, t, np.asarray(S, np.float64).reshape(-1, 3), D

    def photometric(self, x: np.ndarray, jacobian: bool = True):
        """Residuals ``r (k, 3)`` (observed minus model colour) of the samples at ``x``, and their
        Jacobian ``J (k, 3, p)`` in the increment (None without ``jacobian``)."""
        from ..geometry.sh import sh_basis, sh_basis_jacobian

        R, t, S, D = self._shape(x, jacobian)
        cam = self.camera
        fl = self.f_local
        Mv = self.inc @ cross(S[fl[:, 1]] - S[fl[:, 0]], S[fl[:, 2]] - S[fl[:, 0]])  # model frame, |.| ~ area
        norm = np.linalg.norm(Mv, axis=1, keepdims=True)
        n_m = Mv / norm
        n = n_m @ R.T
        col = self.albedo * (sh_basis(n, self.order) @ self.sh)   # per-vertex model colour (u, 3)
        Xu = S[self.i_u] @ R.T + t
        if self.kind == "pixel":
            # the pixel's ray meets its triangle at lam d = P0 + b1 (P1 - P0) + b2 (P2 - P0)
            P = Xu[self.local]
            A = np.stack([self.rays, P[:, 0] - P[:, 1], P[:, 0] - P[:, 2]], axis=2)
            y = np.linalg.solve(A, P[:, 0][:, :, None])[:, :, 0]
            B = self._bary(np.column_stack([1.0 - y[:, 1] - y[:, 2], y[:, 1], y[:, 2]]))
            r = self.observed - B @ col
            X = y[:, :1] * self.rays
        else:
            B = self.B0
            X = B @ Xu
            uv, Jp = cam.projection(X, jacobian)
            I, dI = self.image.sample(uv, jacobian)
            r = I - B @ col
        if not jacobian:
            return r, None
        k, p, u = len(r), self.n_params, self.U.size
        if self.kind == "pixel":
            # moving the corners moves the hit by db = inv(A)[1:] dX, dX the motion of the point
            # at fixed weights; the colour changes along the triangle by (col_1 - col_0, col_2 - col_0)
            Cl = col[self.local]
            Cg = np.stack([Cl[:, 1] - Cl[:, 0], Cl[:, 2] - Cl[:, 0]], axis=2)  # (k, 3, 2)
            M = -Cg @ np.linalg.inv(A)[:, 1:, :]                              # d r / d X, (k, 3, 3)
        else:
            M = dI @ Jp                                                       # colour per camera mm
        J = np.empty((k, 3, p))
        J[:, :, :3] = -M @ skew(X - t)
        J[:, :, 3:6] = M
        sh_ = slice(6, p)                                                     # alpha, then beta (params.pack)
        # the sample's motion: M R sum_c b_c dS_c, through its corners' rows (batched 3x3 products on
        # vertex-major rows: 4x faster than an einsum over gathered (K, k, 3) slabs, measured)
        Du = (B @ D[self.i_u].reshape(u, -1)).reshape(k, 3, -1)
        J[:, :, sh_] = (M @ R) @ Du
        if self.options.normal_jacobian:
            # per vertex: d colour / d n (camera axes) = a_c l_c^T dY/dn, then the normal's own
            # derivative: it turns with R, and moves with its one-ring through m_v
            G = self.albedo[:, :, None] * np.einsum("bc,vbj->vcj", self.sh, sh_basis_jacobian(n, self.order))
            Jv = np.empty((u, 3, p))
            Jv[:, :, :3] = -G @ skew(n)
            Jv[:, :, 3:6] = 0.0
            Q = G @ R @ ((np.eye(3) - n_m[:, :, None] * n_m[:, None, :]) / norm[:, :, None])
            E_opp = S[fl[:, [2, 0, 1]]] - S[fl[:, [1, 2, 0]]]                 # (faces, corner, 3): opposite edges
            # d m_f = sum_i [E_i]x dS(corner i), summed over each vertex's faces by inc
            dC = sum(skew(E_opp[:, i]) @ D[fl[:, i]] for i in range(3))       # (faces, 3, K)
            dm = (self.inc @ dC.reshape(len(fl), -1)).reshape(u, 3, -1)
            Jv[:, :, sh_] = Q @ dm
            J -= (B @ Jv.reshape(u, -1)).reshape(k, 3, p)
        return r, J

    def _photometric_block(self, x: np.ndarray, jacobian: bool) -> GramBlock:
        o = self.options
        r, J = self.photometric(x, jacobian)
        z = np.einsum("vc,vc->v", r, r) / o.loss_scale ** 2
        rho, drho = robust_rho(z, o.loss)
        cost = 0.5 * o.loss_scale ** 2 * self.w * float(rho.sum())
        if J is None:
            return GramBlock("photometric", cost)
        Jf = J.reshape(-1, self.n_params)
        WJ = Jf * np.repeat(self.w * drho, 3)[:, None]
        return GramBlock("photometric", cost, WJ.T @ r.ravel(), Jf.T @ WJ)

    # -------------------------------------------------------------- the whole objective
    def blocks(self, x: np.ndarray, jacobian: bool = True) -> list:
        out = self.base.blocks(x, jacobian)
        if len(self.samples):
            out.append(self._photometric_block(x, jacobian))
        return out

    def __call__(self, x: np.ndarray, jacobian: bool = True):
        return normal_equations(self.blocks(x, jacobian), self.n_params)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Every residual whitened, ``(m,)``: the base's, then ``sqrt(w) r`` of the colour term. Its
        ``1/2 |.|^2`` is the cost for linear losses (the ``scipy.optimize.least_squares`` oracle)."""
        own = np.sqrt(self.w) * self.photometric(x, False)[0].ravel()
        return np.concatenate([self.base.residuals(x), own]) if self.base.terms else own

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d residuals / d x`` ``(m, p)`` in the absolute parameters (rotation vector)."""
        J = np.sqrt(self.w) * self.photometric(x, True)[1].reshape(-1, self.n_params)
        J[:, :3] = J[:, :3] @ so3_left_jacobian(x[:3])
        return np.vstack([self.base.jacobian(x), J]) if self.base.terms else J

    def posed(self, x: np.ndarray) -> np.ndarray:
        """Camera-frame positions ``(k, 3)`` mm of the samples' surface points (at their first weights)."""
        R, t, S, _ = self._shape(x, False)
        return self.B0 @ (S[self.i_u] @ R.T + t)


# ---------------------------------------------------------------------------------------- the rounds
class _Rounds:
    """The photometric rounds' correspondences and problem (:func:`~.rounds.solve_rounds`' ``associate``
    and ``make_problem``): the colour samples and depth pairs at the current parameters, then the
    :class:`PhotometricProblem` at them. ``timings`` gathers ``prepare``, ``visibility`` and ``associate``."""

    def __init__(self, level, frame, start, albedo, sh, region, o: PhotometricOptions, terms: FitTermsOptions,
                 pairs: DepthPairs | None, widen_below: int, landmark_core: np.ndarray | None = None):
        from ..geometry.raycast import Renderer
        from .init import inner_landmarks

        model = level.model
        self.model, self.albedo, self.sh, self.region, self.o = model, albedo, sh, region, o
        self.first_pairs, self.widen_below, self.active = pairs, widen_below, set()
        self.lv = np.asarray(level.semantics.landmarks, np.int64)
        self.landmark_core = landmark_core
        L = inner_landmarks(frame) if frame.landmarks is not None else np.full((self.lv.size, 2), np.nan)
        if o.landmark_weight == 0:
            L = np.full_like(L, np.nan)
        else:
            terms = replace(terms, landmark_sigma_px=terms.landmark_sigma_px / np.sqrt(o.landmark_weight))
        self.L, self.terms, self.cam = L, terms, frame.color_camera
        self.timings = {"prepare": 0.0, "visibility": 0.0, "associate": 0.0, "solve": 0.0}
        t0 = time.perf_counter()
        self.image = ColorImage(frame.rgb, o.smooth_px)
        self.renderer = Renderer(self.cam, model.faces)
        depth_seen = bool(np.isfinite(frame.depth).any())
        self.has_depth = bool(o.depth_weight > 0 and depth_seen)
        self.dmap = DepthMap.from_frame(frame) if depth_seen and (self.has_depth or o.occlusion_mm > 0) else None
        if self.has_depth:
            self.d_renderer = Renderer(self.dmap.camera, model.faces)
        self.timings["prepare"] = time.perf_counter() - t0
        # the contour term kept at the start's silhouette picks (a level's fit ends with them)
        picks = getattr(start, "contour_vertices", None)
        U = contour_landmarks(frame) if terms.use_contours and picks is not None else None
        self.picks, self.U = (None, None) if U is None else (picks, U)

    def associate(self, x, k: int, gate_mm: float) -> Correspondences:
        o, dmap = self.o, self.dmap
        R, t, alpha, beta = unpack(x, self.model)
        V = self.model.synthesize(alpha, beta)
        t0 = time.perf_counter()
        covered = (lambda X: dmap.in_front(X, o.occlusion_mm)) if dmap is not None and o.occlusion_mm > 0 else None
        samples = color_samples(self.renderer, V, Pose(R, t), self.region, kind=o.samples,
                                min_view_cos=o.min_view_cos, max_samples=o.max_samples, occluded=covered)
        self.timings["visibility"] += time.perf_counter() - t0
        pairs = None
        if self.has_depth:
            t0 = time.perf_counter()
            pairs = self.first_pairs if k == 0 and self.first_pairs is not None else \
                associate_depth(dmap, self.d_renderer, self.model, V, R, t, self.terms, gate_mm)
            self.timings["associate"] += time.perf_counter() - t0
        return Correspondences(depth=pairs, color=samples)

    def problem(self, corr: Correspondences) -> PhotometricProblem:
        used, wd = (None, 1.0) if corr.depth is None else subsample_pairs(corr.depth, self.terms.depth_max_pairs)
        # the depth pairs' core rows gathered from the model's vertex-major slabs (core_rows.model_rows)
        base = FrameProblem(self.model, self.cam, self.lv, self.L, used, self.terms, widen_below=self.widen_below,
                            depth_weight=wd * self.o.depth_weight, contour_vertices=self.picks,
                            contour_landmarks=self.U, core_rows=model_rows(self.model) if self.has_depth else None,
                            landmark_core=self.landmark_core)
        problem = PhotometricProblem(base, self.image, corr.color, self.albedo, self.sh, self.o,
                                     widen_below=self.widen_below)
        self.active.update(problem.terms)
        return problem


# ---------------------------------------------------------------------------------------- the stage
def refine_photometric(level, frame, start, albedo: np.ndarray, sh: np.ndarray,
                       options: PhotometricOptions | None = None, *, terms: FitTermsOptions | None = None,
                       pairs: DepthPairs | None = None, widen_below: int = 200, landmark_core=None) -> StageFit:
    """Refine pose, ``alpha`` and ``beta`` against the colour image, albedo and lighting fixed.

    Parameters
    ----------
    level : FitLevel
        ``model``, ``semantics`` (``.landmarks``: the 49 inner landmark vertices), ``face_region``
        (the sample region) and ``faces`` of the level fitted.
    frame : Frame
        Colour image (its camera is the fit's), depth (may be all NaN: no depth term), inner
        landmarks (may be missing: no landmark term).
    start : object with ``R (3, 3)``, ``t (3,) mm``, ``alpha``, ``beta`` (e.g. a :class:`StageFit`)
    albedo : (n, 3) float64
        Per-vertex albedo of the level (``appearance_linear.albedo_vertices(level.albedo, c)``).
    sh : (nb, 3) float64
        SH lighting in camera axes (``AppearanceFit.sh``), order 1 or 2.
    options : PhotometricOptions or None
    terms : FitTermsOptions or None
        Sigmas, robustness and association of the kept landmark, depth and prior terms (stage
        1's); their weights are multiplied by ``options.landmark_weight`` / ``depth_weight``.
    pairs : DepthPairs or None
        Depth pairs for the first round (e.g. ``start.depth_pairs``, made at the start's
        geometry); None: associated anew. Later rounds always re-associate.
    widen_below : int
        Core rows contracted in float64 up to this count (:func:`~.core_rows.core_subset`).
    landmark_core : (3 * 49, K_id, K_exp) float or None
        On a pyramid level, the full model's landmark rows (:func:`~.energies.landmark_core`).

    Returns
    -------
    StageFit
        ``active_terms`` with ``"photometric"``; ``energy_history`` per block (``photometric``:
        the colour term's cost); ``timings``: ``prepare`` (image), ``visibility``,
        ``associate``, ``solve`` seconds.
    """
    from ..geometry.sh import order_of
    from ..solvers.lm import LMOptions

    t_start = time.perf_counter()
    o = options if options is not None else PhotometricOptions()
    if not isinstance(o, PhotometricOptions):
        raise OptionsError(f"options must be PhotometricOptions, got {type(o).__name__}")
    terms = terms if terms is not None else FitTermsOptions()
    model = level.model
    n = model.n_vertices
    A = np.asarray(albedo, dtype=np.float64)
    if A.shape != (n, 3) or not np.isfinite(A).all():
        raise InputError("albedo", f"expected ({n}, 3) finite per-vertex albedo of the level, got {A.shape}")
    L_sh = np.asarray(sh, dtype=np.float64)
    if L_sh.ndim != 2 or L_sh.shape[1] != 3 or not np.isfinite(L_sh).all():
        raise InputError("sh", f"expected finite (nb, 3) SH coefficients, got {L_sh.shape}")
    order_of(L_sh.shape[0])
    region = np.asarray(level.face_region, bool)
    if region.shape != (n,):
        raise InputError("face_region", f"expected ({n},) bool, got {region.shape}")
    rounds = _Rounds(level, frame, start, A, L_sh, region, o, terms, pairs, widen_below, landmark_core)
    res = solve_rounds(rounds.associate, rounds.problem, pack(start.R, start.t, start.alpha, start.beta),
                       lm=LMOptions(max_iter=o.iterations_per_round, ftol=o.tol, xtol=o.tol, gtol=o.tol),
                       criteria=RoundsCriteria(max_rounds=o.rounds, final_gate_mm=rounds.terms.depth_max_distance_mm,
                                               motion_tol_mm=o.motion_tol_mm, motion_percentile=95.0),
                       # the next round starts at this round's final damping, not at mu0: with point samples
                       # a second round from mu0 spent all its steps raising the damping again (measured)
                       carry_damping=True)
    rounds.timings["solve"] = res.timings["solve"]
    converged = res.settled and res.lm.converged
    # a round that moved nothing ended the rounds: converged if LM's own tests say so, else no step helps
    reason = ("converged" if converged else "stalled") if res.settled else res.reason
    R, t, alpha, beta = unpack(res.x, model)
    rms = {b.name: float(np.sqrt(np.mean(b.r ** 2))) for b in res.problem.base.blocks(res.x, jacobian=False)
           if b.r.size}
    order = ("landmarks", "depth", "prior_id", "prior_exp", "photometric")
    return StageFit(R=R, t=np.array(t), alpha=np.array(alpha), beta=np.array(beta),
                    energy_history=res.energy_history, round_starts=res.round_starts, iterations=res.iterations,
                    rounds=res.rounds, converged=bool(converged), reason=reason,
                    seconds=time.perf_counter() - t_start,
                    active_terms=tuple(n for n in order if n in rounds.active), n_depth_pairs=res.n_depth_pairs,
                    landmark_rms_px=rms.get("landmarks", float("nan")), depth_rms_mm=rms.get("depth", float("nan")),
                    init=None, depth_pairs=res.correspondences.depth, timings=rounds.timings)


def smooth_albedo_correction(level, frame, start, albedo: np.ndarray, sh: np.ndarray, sigma_mm: float, *,
                             min_view_cos: float = 0.3, prior: float = 1.0) -> np.ndarray:
    """``(n, 3)`` albedo in [0, 1]: ``albedo`` times the image's smooth de-lit ratio at the start's geometry.

    At each visible face-region vertex (seen at ``cos >= min_view_cos``) the log ratio of the image's
    colour at its projection to the model's (``albedo * E(n)``) is averaged over the surface with
    Gaussian weights of ``sigma_mm`` (model-frame distances; ``prior`` the weight of a zero ratio, so
    that a vertex far from data keeps its albedo). A smooth albedo field outside the albedo model's
    span would otherwise be paid for by the shape in the refinement; a smooth correction leaves it
    the detail finer than ``sigma_mm``, where the colour holds the surface's tangential position.
    """
    from ..geometry import sh as shm
    from ..geometry.camera import Pose
    from ..geometry.raycast import Renderer
    from ..geometry.surface import vertex_normals
    from .photometric_samples import ColorImage

    model, cam = level.model, frame.color_camera
    R, t = np.asarray(start.R, np.float64), np.asarray(start.t, np.float64)
    V = model.synthesize(start.alpha, start.beta)
    X, N = V @ R.T + t, vertex_normals(V, model.faces) @ R.T
    cos = -np.einsum("ij,ij->i", N, X) / np.linalg.norm(X, axis=1)
    seen = Renderer(cam, model.faces).visible_vertices(V, Pose(R, t)) & np.asarray(level.face_region, bool)
    seen &= cos >= min_view_cos
    model_rgb = np.asarray(albedo, np.float64)[seen] * shm.irradiance(N[seen], sh)
    image_rgb = ColorImage(frame.rgb).sample(cam.project(X[seen]), gradient=False)[0]
    ok = (model_rgb > 0.02).all(axis=1) & (image_rgb > 0.01).all(axis=1) & (image_rgb < 0.99).all(axis=1)
    logr = np.log(np.clip(image_rgb[ok] / model_rgb[ok], 0.25, 4.0))
    src = V[seen][ok]
    region = np.flatnonzero(level.face_region)
    d2 = np.sum((V[region, None, :] - src[None, :, :]) ** 2, axis=2)
    w = np.exp(-0.5 * d2 / sigma_mm ** 2)
    out = np.array(albedo, dtype=np.float64)
    out[region] *= np.exp((w @ logr) / (w.sum(axis=1) + prior)[:, None])
    return np.clip(out, 0.0, 1.0)
