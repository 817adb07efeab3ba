"""Stage 1 of the one-frame fit (paper III-A): pose, identity and expression from 2-D landmarks and
depth, "by minimizing an objective function similar to (4)".

One joint Levenberg-Marquardt on ``x = (pose, alpha, beta)`` (:mod:`.energies`: analytic
Jacobians, inner landmarks in px, the 17 face-contour landmarks point-to-line in px,
point-to-plane depth in mm with rejection and a robust loss, the Mahalanobis priors), inside a
short outer loop that re-associates the depth pairs and the contour vertices:

1. Start (:mod:`.init`): the mean face rigidly aligned to the depth-lifted landmarks (Umeyama),
   or by PnP without depth; ``alpha, beta`` at the prior means. Or a given start, e.g. the
   result of a coarser pyramid level: a level's vertices are rows of the full model, so its
   ``alpha, beta`` (and the pose) mean the same on every level and carry over unchanged.
2. Each round: synthesize the model at the current parameters, find the vertices the depth
   camera sees (:meth:`~femtools.geometry.raycast.Renderer.visible_vertices`), associate them
   projectively with the depth map (:mod:`.association`), pick the silhouette vertex of each
   contour line at the current fit (:class:`.contours.ContourSelector`, the rule
   ``femtools synth-frames`` places the contour landmarks by), then at most
   ``iterations_per_round`` LM steps on all unknowns together. The first rounds reject pairs
   beyond ``coarse_distance_mm`` (the rigid start of the mean face can be a centimetre off), the
   later ones at ``terms.depth_max_distance_mm`` (3 mm).
3. Stop when a round at the final rejection distance, after another one there, moved no model
   point by more than ``motion_tol_mm``, or its LM converged and fewer than ``association_tol``
   of the pairs changed; else after ``rounds`` rounds (a handful, not the hundreds of
   pose/shape alternations of registration step 1). The loop is :func:`.rounds.solve_rounds`;
   these rules are its :class:`~.rounds.RoundsCriteria`.

Without depth (none measured, or ``use_depth=False``) the rounds only re-pick the contour
vertices, which move over the surface as the pose changes: at most ``contour_rounds_no_depth``
LMs on landmarks, contours and priors, each followed by picking again at its result, stopping
as soon as that keeps every pick or returns to earlier ones (one LM when there is no contour
term). A fit started from a previous fit (tracking) starts from its picks, and by default makes
one round (the picks at its end start the next frame's fit). The landmark-only fit uses the
back-face visibility of the contour lines by default (:data:`LandmarksDepthOptions.contour_visibility`):
it touches only the rows of the 66 landmarks and the contour lines' one-ring, never the whole
mesh. The result says which terms were active.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from ..errors import InputError, OptionsError
from ..geometry.camera import Pose
from ..geometry.silhouette import GRAZING_COS
from ..options import opt
from .association import DepthMap, DepthPairs, associate_depth, subsample_pairs
from .contours import contour_landmarks, image_contour_normals, with_contour_mode
from .core_rows import CoreRows, contour_selector, fixed_contours, landmark_rows, model_rows
from .energies import FitTermsOptions, FrameProblem
from .init import MIN_LANDMARKS, RigidInit, inner_landmarks, rigid_init
from .params import pack, unpack
from .rounds import Correspondences, RoundsCriteria, solve_rounds

__all__ = ["LandmarksDepthOptions", "StageFit", "fit_landmarks_depth", "face_region"]


@dataclass(frozen=True, kw_only=True)
class LandmarksDepthOptions:
    """Options of stage 1 (landmarks + depth); why the defaults: docs/fit_defaults.md."""

    terms: FitTermsOptions = opt(FitTermsOptions(), "weights and robustness of the terms")
    use_depth: bool = opt(True, "fit the depth term when the frame has depth (false: landmarks and priors only)")
    rounds: int = opt(5, "most outer rounds (associate the depth pairs, then Levenberg-Marquardt steps)", min=1)
    iterations_per_round: int = opt(6, "most Levenberg-Marquardt steps between two associations", min=1)
    iterations_no_depth: int = opt(40, "most Levenberg-Marquardt steps of each round of a fit without depth", min=1)
    contour_rounds_no_depth: int = opt(
        2, "most rounds of a fit without depth: Levenberg-Marquardt on the current contour picks, then picking "
           "again at the result; it stops when the picks stay (or return to earlier ones)", min=1)
    contour_rounds_warm: int = opt(
        1, "the same for a fit started from a previous fit's picks (tracking: the last frame's end picks start "
           "this one)", min=1)
    contour_visibility: Literal["auto", "raycast", "backface"] = opt(
        "auto", "contour-line vertices seen when picking the silhouette vertex: raycast (synth-frames' rule), "
                "backface (a camera-facing triangle; the lines' one-ring only); auto: raycast with depth, else "
                "backface")
    contour_grazing_cos: float = opt(GRAZING_COS, "silhouette rule: |n . view| below which a contour vertex counts "
                                                  "as grazing (as synth-frames' landmarks_grazing_cos)", gt=0, lt=1)
    coarse_distance_mm: tuple[float, ...] = opt(
        (15.0, 6.0), "rejection distance of the first rounds, mm, before the terms' depth_max_distance_mm: the "
                     "rigid start of the mean face is often 5-10 mm off", gt=0)
    association_tol: float = opt(0.02, "converged when fewer than this fraction of the depth pairs changed "
                                       "between the last two rounds (and the round's LM converged)", min=0, lt=1)
    motion_tol_mm: float = opt(0.01, "or when a round at the final rejection distance moved no fitted model point "
                                     "by more than this, mm (pairs at the gate may flip from round to round)", min=0)
    tol: float = opt(1e-9, "relative tolerance of the LM cost-decrease, step and gradient tests", gt=0)
    tol_no_depth: float = opt(
        1e-3, "the relative cost-decrease tolerance without depth: a fall of 1e-3 of the landmark cost moves the fit "
              "by a fraction of its uncertainty", gt=0)

    def __post_init__(self):
        if min(self.rounds, self.iterations_per_round, self.iterations_no_depth, self.contour_rounds_no_depth,
               self.contour_rounds_warm) < 1:
            raise OptionsError("rounds, iterations_per_round, iterations_no_depth, contour_rounds_no_depth and "
                               "contour_rounds_warm must be >= 1")
        if self.contour_visibility not in ("auto", "raycast", "backface"):
            raise OptionsError(f"contour_visibility must be auto, raycast or backface, got {self.contour_visibility!r}")
        if not 0 < self.contour_grazing_cos < 1:
            raise OptionsError("contour_grazing_cos must be in (0, 1)")
        if any(not d > 0 for d in self.coarse_distance_mm):
            raise OptionsError("coarse_distance_mm must hold positive distances")
        if not (0 <= self.association_tol < 1 and self.tol > 0 and self.tol_no_depth > 0 and self.motion_tol_mm >= 0):
            raise OptionsError("association_tol must be in [0, 1), tol and tol_no_depth > 0 and motion_tol_mm >= 0")


@dataclass(frozen=True, eq=False)
class StageFit:
    """Result of :func:`fit_landmarks_depth`.

    Attributes
    ----------
    R : (3, 3) float64
        Model-to-colour-camera rotation.
    t : (3,) float64, mm
    alpha : (K_id,) float64
    beta : (K_exp,) float64
    energy_history : tuple of dict
        Each block's cost (chi^2 / 2, name -> float) at the start of each round and after each
        accepted LM step; ``round_starts`` says where each round begins.
    round_starts : tuple of int
    iterations : int
        LM steps tried, all rounds.
    rounds : int
    converged : bool
    reason : str
        ``"converged"`` (association stable, LM converged), ``"rounds"`` (out of rounds),
        ``"lm:<reason>"`` (a fit without depth: the last LM's own reason), ``"not_finite"``.
    seconds : float
    active_terms : tuple of str
        ``landmarks``, ``contours``, ``depth``, ``prior_id``, ``prior_exp`` (those that held residuals).
    n_depth_pairs : tuple of int
        Depth pairs kept in each round (before ``depth_max_pairs`` subsampling; empty without depth).
    landmark_rms_px : float
        RMS reprojection error of the valid inner landmarks at the end.
    depth_rms_mm : float
        RMS point-to-plane distance of the last round's pairs at the end (NaN without depth).
    init : RigidInit or None
        The rigid start (None when ``init`` was a previous fit).
    depth_pairs : DepthPairs or None
        The last round's depth correspondences (for residual maps; None without depth).
    timings : dict
        Seconds of ``init``, ``associate``, ``contours`` (picking the silhouette vertices) and ``solve``.
    contour_rms_px : float
        RMS point-to-line distance of the contour landmarks at the end (NaN without contours).
    contour_vertices : (17,) int64 or None
        The silhouette vertex of each contour line (vertices of the fitted model or level; -1:
        none), None without contours: without depth, picked at the final parameters (the last
        LM used them unless ``contour_changes[-1] > 0``, when the rounds ran out); with depth,
        the last round's. A fit started from this one (tracking) starts from them.
    contour_changes : tuple of int
        Lines whose pick changed at each re-selection after the first.
    focal : (float, float) or None
        With ``estimate_focal``: ``s = log(f / f0)`` at the end (``f0`` the frame camera's) and
        its standard deviation (:func:`.focal.focal_std`); None otherwise.
    contour_mode : {"silhouette", "fixed"}
        How the jaw landmarks were fitted (``terms.contour_mode``, ``auto`` resolved).
    """

    R: np.ndarray
    t: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    energy_history: tuple
    round_starts: tuple
    iterations: int
    rounds: int
    converged: bool
    reason: str
    seconds: float
    active_terms: tuple
    n_depth_pairs: tuple = ()
    landmark_rms_px: float = float("nan")
    depth_rms_mm: float = float("nan")
    init: RigidInit | None = None
    depth_pairs: DepthPairs | None = None
    timings: dict = field(default_factory=dict)
    contour_rms_px: float = float("nan")
    contour_vertices: np.ndarray | None = None
    contour_changes: tuple = ()
    focal: tuple | None = None
    contour_mode: str = "silhouette"

    @property
    def pose(self) -> Pose:
        return Pose(self.R, self.t)

    def vertices(self, model) -> np.ndarray:
        """Posed vertices ``(n, 3)`` mm in the colour camera of any level of the model (or the full
        model): the parameters carry over unchanged, as level vertices are rows of the full model."""
        return model.synthesize(self.alpha, self.beta) @ self.R.T + self.t

    def summary(self) -> dict:
        """JSON-ready figures (no arrays)."""
        last = self.energy_history[-1] if self.energy_history else {}
        return {"iterations": self.iterations, "rounds": self.rounds, "converged": self.converged,
                "reason": self.reason, "seconds": round(self.seconds, 4), "active_terms": list(self.active_terms),
                "n_depth_pairs": list(self.n_depth_pairs), "landmark_rms_px": self.landmark_rms_px,
                "depth_rms_mm": self.depth_rms_mm, "contour_rms_px": self.contour_rms_px,
                "contour_changes": list(self.contour_changes), "contour_mode": self.contour_mode,
                "energy": {k: float(v) for k, v in last.items()},
                "init": None if self.init is None else self.init.method}


def face_region(model, semantics) -> np.ndarray:
    """Vertices of the face proper, ``(n,) bool``: inside the outline of the 49 inner landmarks and
    the front ends of the 17 contour lines (brows to chin, cheek to cheek), seen from the front on
    the mean face, and facing forward (model +z). The region accuracy is reported on."""
    from ..geometry.surface import vertex_normals

    V = model.synthesize(model.mu_alpha, model.mu_beta)
    outline = np.concatenate([np.asarray(semantics.landmarks, np.int64),
                              np.array([c[0] for c in semantics.contours], np.int64)])
    inside = _in_convex_hull(V[outline, :2], V[:, :2])
    return inside & (vertex_normals(V, model.faces)[:, 2] > 0)


def _in_convex_hull(Q: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``(n,) bool``: the points ``P (n, 2)`` inside or on the convex hull of ``Q (k, 2)``.

    The hull by Andrew's monotone chain, then one half-plane test per edge. Hand-written: the
    same answer as ``scipy.spatial.Delaunay(Q).find_simplex(P) >= 0`` (tested), without importing
    ``scipy.spatial``, a sizeable part of ``femtools fit``'s start for a hull of 66 points
    (BENCHMARKS.md, "Time to a result", third pass).
    """
    pts = sorted(set(map(tuple, np.asarray(Q, np.float64).tolist())))

    def half(seq):
        out = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]

    H = np.array(half(pts) + half(pts[::-1]))  # counter-clockwise, no repeated corner
    if len(H) < 3:
        raise InputError("semantics", f"the face outline's {len(Q)} points are collinear on the mean face")
    E = np.roll(H, -1, axis=0) - H
    # cross(edge, p - corner) >= 0 for every edge: left of all, inside; a relative tolerance keeps
    # the corners and points on an edge inside, as Delaunay's does
    tol = 1e-10 * float(np.abs(H).max() + 1.0) ** 2
    cross = E[:, 0] * (P[:, None, 1] - H[:, 1]) - E[:, 1] * (P[:, None, 0] - H[:, 0])
    return (cross >= -tol).all(axis=1)


def _start(model, init):
    if isinstance(init, StageFit):
        return init.R, init.t, init.alpha, init.beta
    if isinstance(init, RigidInit):
        return init.R, init.t, model.mu_alpha, model.mu_beta
    raise InputError("init", f"expected a RigidInit or a StageFit, got {type(init).__name__}")


class _Rounds:
    """Stage 1's correspondences and problem (:func:`~.rounds.solve_rounds`' ``associate`` and
    ``make_problem``): the depth pairs and contour picks at the current parameters, then the
    :class:`~.energies.FrameProblem` at them. ``timings`` gathers ``associate`` and ``contours``."""

    def __init__(self, model, frame, L, semantics, o: LandmarksDepthOptions, init, has_depth: bool, timings: dict,
                 focal: bool = False, landmark_core: np.ndarray | None = None):
        from ..geometry.raycast import Renderer

        self.model, self.o, self.terms, self.has_depth, self.timings = model, o, o.terms, has_depth, timings
        self.landmark_core = landmark_core
        self.focal = focal
        self.cam = frame.color_camera
        self.lv = np.asarray(semantics.landmarks, np.int64)
        self.L = L
        self.active = set()
        # the contour term: only with detected contour points that have an image normal (fixed jaw
        # vertices, point-to-point: any detected point)
        U = contour_landmarks(frame) if self.terms.use_contours else None
        self.fixed = None
        if U is not None and self.terms.contour_mode == "fixed":
            self.fixed = fixed_contours(model, semantics, o.contour_grazing_cos)
        self.use_c = U is not None and len(semantics.contours) == len(U) and \
            bool(np.isfinite(U if self.fixed is not None else image_contour_normals(U)).any())
        self.U = U if self.use_c else None
        self.warm = False
        if self.use_c and self.fixed is None:
            t0 = time.perf_counter()
            self.selector = contour_selector(model, semantics, o.contour_grazing_cos)
            vis = o.contour_visibility
            self.visibility = vis if vis != "auto" else ("raycast" if has_depth else "backface")
            self.color_renderer = Renderer(self.cam, model.faces) if self.visibility == "raycast" else None
            timings["contours"] += time.perf_counter() - t0
            # a landmark-only fit started from a previous fit of this model (tracking) starts from its
            # picks, made at the parameters it ended with (vertices of another level fail the test)
            self.warm = not has_depth and isinstance(init, StageFit) and init.contour_vertices is not None and \
                self.selector.on_lines(init.contour_vertices)
            self.start_picks = np.array(init.contour_vertices, dtype=np.int64) if self.warm else None
        if has_depth:
            t0 = time.perf_counter()
            self.dmap = DepthMap.from_frame(frame)
            # visibility in the camera that measured the depth
            self.renderer = Renderer(self.dmap.camera, model.faces)
            timings["associate"] += time.perf_counter() - t0
        # where the problems gather their core rows (the depth pairs' are the model's)
        if has_depth:
            self.rows_from = model_rows(model)
        elif self.use_c and self.fixed is not None:
            self.rows_from = CoreRows(model, np.concatenate([self.lv, self.fixed[self.fixed >= 0]]))
        else:
            self.rows_from = self.selector.core_rows if self.use_c else landmark_rows(model, semantics)

    def pick(self, alpha, beta, R, t, V=None) -> np.ndarray:
        if self.fixed is not None:  # fixed jaw vertices: the same whatever the pose
            return self.fixed.copy()
        t0 = time.perf_counter()
        visible = None
        if self.visibility == "raycast":
            V = self.model.synthesize(alpha, beta) if V is None else V
            visible = self.color_renderer.visible_vertices(V, Pose(R, t))
        out = self.selector.select(alpha, beta, R, t, visibility=self.visibility, visible=visible, V=V)
        self.timings["contours"] += time.perf_counter() - t0
        return out

    def associate(self, x, k: int, gate_mm: float) -> Correspondences:
        R, t, alpha, beta = unpack(x, self.model)
        V = pairs = picks = None
        if self.has_depth:
            t0 = time.perf_counter()
            V = self.model.synthesize(alpha, beta)
            pairs = associate_depth(self.dmap, self.renderer, self.model, V, R, t, self.terms, gate_mm)
            self.timings["associate"] += time.perf_counter() - t0
        if self.use_c:
            picks = self.start_picks if k == 0 and self.warm else self.pick(alpha, beta, R, t, V)
        return Correspondences(depth=pairs, contours=picks)

    def problem(self, corr: Correspondences) -> FrameProblem:
        used, wd = (None, 1.0) if corr.depth is None else subsample_pairs(corr.depth, self.terms.depth_max_pairs)
        problem = FrameProblem(self.model, self.cam, self.lv, self.L, used, self.terms, depth_weight=wd,
                               contour_vertices=corr.contours, contour_landmarks=self.U, core_rows=self.rows_from,
                               landmark_core=self.landmark_core,
                               # without depth, the rows of the stored float32 core: LM's evaluations are
                               # GEMVs over ~66 rows, 3x faster in float32 (fits 0.02 mm from float64's)
                               widen_below=200 if self.has_depth else 0)
        self.active.update(problem.terms)
        if self.focal:
            from .focal import FocalProblem

            return FocalProblem(problem)
        return problem

    def criteria(self) -> RoundsCriteria:
        """With depth: the gate schedule, then the motion and association tests on two rounds at the
        final gate. Without: rounds only while the contour picks change (module docstring)."""
        o = self.o
        if self.has_depth:
            return RoundsCriteria(max_rounds=o.rounds, gates_mm=tuple(o.coarse_distance_mm),
                                  final_gate_mm=self.terms.depth_max_distance_mm, motion_tol_mm=o.motion_tol_mm,
                                  association_tol=o.association_tol, settle_rounds=1)
        if not self.use_c:
            return RoundsCriteria(max_rounds=1)
        # the picks at the fitted parameters are the next round's, and the fit's own at the end; the
        # same picks again are the problem LM solved, or a cycle (picks A give a fit that picks B,
        # whose fit picks A again), which more rounds would not leave
        return RoundsCriteria(max_rounds=o.contour_rounds_warm if self.warm else o.contour_rounds_no_depth,
                              stop_on_repeat=True, final_association=True)


def _focal_result(res) -> tuple[float, float]:
    """``(log(f / f0), its standard deviation)`` at the end of a fit with the focal unknown."""
    from .focal import focal_std

    return float(res.x[-1]), focal_std(res.problem, res.x)


def fit_landmarks_depth(model, frame, semantics, options: LandmarksDepthOptions | None = None, *,
                        init: RigidInit | StageFit | None = None, estimate_focal: bool = False, landmark_core=None) -> StageFit:
    """Fit pose, ``alpha`` and ``beta`` to a frame's landmarks and depth (module docstring).

    Parameters
    ----------
    model : BilinearModel
        The full model or a pyramid level's (``PyramidLevel.model()``).
    frame : Frame
        With inner landmarks (scheme ``inner49_contour17`` or ``ibug68``; their 17 contour
        landmarks, when present, feed the contour term); depth may be in its own camera
        (``depth_to_color``) or missing (all NaN).
    semantics : Semantics
        Of ``model``'s vertices (``.landmarks``: the 49 inner landmark vertices; ``.contours``:
        the 17 contour lines).
    options : LandmarksDepthOptions or None
    init : RigidInit or StageFit or None
        Start; None: :func:`.init.rigid_init`.
    estimate_focal : bool
        Fit the focal length too, as ``log(f / f0)`` from the frame camera's (:mod:`.focal`; a
        frame without depth only): the result's ``focal``.
    landmark_core : (3 * 49, K_id, K_exp) float or None
        On a pyramid level, the full model's landmark rows (:func:`~.energies.landmark_core`).

    Returns
    -------
    StageFit

    Raises
    ------
    InputError
        Fewer than 6 valid inner landmarks, semantics of another mesh, no landmarks.
    OptionsError
        ``estimate_focal`` on a frame fitted with depth.
    """
    from ..solvers.lm import LMOptions

    t_start = time.perf_counter()
    o = options or LandmarksDepthOptions()
    o = replace(o, terms=with_contour_mode(o.terms, frame))
    if not isinstance(o, LandmarksDepthOptions):
        raise OptionsError(f"options must be LandmarksDepthOptions, got {type(o).__name__}")
    if semantics.n_vertices != model.n_vertices:
        raise InputError("semantics", f"refer to {semantics.n_vertices} vertices but the model has "
                                      f"{model.n_vertices} (use the level's own semantics)")
    L = inner_landmarks(frame)
    if np.isfinite(L).all(axis=1).sum() < MIN_LANDMARKS:
        raise InputError(frame.source, f"fewer than {MIN_LANDMARKS} valid inner landmarks")
    has_depth = bool(o.use_depth and np.isfinite(frame.depth).any())
    if estimate_focal and has_depth:
        raise OptionsError("estimate_focal: the depth fixes the focal length; estimate it on a frame without depth")
    timings = {"init": 0.0, "associate": 0.0, "contours": 0.0, "solve": 0.0}
    rigid = None
    if init is None:
        rigid = init = rigid_init(model, frame, semantics, use_depth=has_depth)
        timings["init"] = rigid.seconds
    rounds = _Rounds(model, frame, L, semantics, o, init, has_depth, timings, estimate_focal, landmark_core)
    max_iter, ftol = (o.iterations_per_round, o.tol) if has_depth else (o.iterations_no_depth, o.tol_no_depth)
    x0 = pack(*_start(model, init))
    res = solve_rounds(rounds.associate, rounds.problem, np.append(x0, 0.0) if estimate_focal else x0,
                       criteria=rounds.criteria(), lm=LMOptions(max_iter=max_iter, ftol=ftol, xtol=o.tol, gtol=o.tol))
    timings["solve"] = res.timings["solve"]
    if has_depth:
        converged, reason = res.settled, "converged" if res.settled else res.reason
    else:  # a fit without depth converged when its last LM did
        converged, reason = res.lm.converged, "not_finite" if res.reason == "not_finite" else f"lm:{res.lm.reason}"
    R, t, alpha, beta = unpack(res.x, model)
    rms = res.problem.block_rms(res.x)
    picks = res.correspondences.contours
    return StageFit(R=R, t=np.array(t), alpha=np.array(alpha), beta=np.array(beta),
                    energy_history=res.energy_history, round_starts=res.round_starts, iterations=res.iterations,
                    rounds=res.rounds, converged=bool(converged), reason=reason,
                    seconds=time.perf_counter() - t_start,
                    active_terms=tuple(n for n in ("landmarks", "contours", "depth", "prior_id", "prior_exp")
                                       if n in rounds.active),
                    n_depth_pairs=res.n_depth_pairs, landmark_rms_px=rms.get("landmarks", float("nan")),
                    depth_rms_mm=rms.get("depth", float("nan")), init=rigid, depth_pairs=res.correspondences.depth,
                    timings=timings, contour_rms_px=rms.get("contours", float("nan")),
                    contour_vertices=None if picks is None else picks.copy(), contour_changes=res.contour_changes,
                    focal=_focal_result(res) if estimate_focal else None, contour_mode=o.terms.contour_mode)
