"""Streaming expression tracking (paper III-B): one frame at a time, identity and albedo fixed.

:class:`Tracker` holds the sequence's state: the level of the model contracted with the identity
(:class:`~.rig.ExpressionRig`), the last two tracked frames (for the prediction) and the last
lighting. :meth:`Tracker.push` fits one frame:

1. **Predict** the pose and ``beta`` at the frame's number by constant velocity from the last
   two tracked frames (by frame number, so a gap of ``g`` frames is extrapolated ``g + 1``
   steps), and start there (warm start). Without a history (the first frame, after a lost frame
   or a gap longer than ``lost.max_gap``) the start is the rigid alignment of the current shape
   to the depth-lifted landmarks (:func:`femtools.fitting.init.rigid_init`).
2. **Associate** (each round): the visible vertices of the posed model with the depth sample on
   their ray (:meth:`~.rig.FrameData.depth_points`), rejected beyond the gate (3 mm; when fewer
   than ``lost.min_depth_fraction`` of them pass at the start, the prediction is off by more than
   the gate, and the rounds take the wider gates of a re-initialisation instead).
3. **Rigid step** (first round): the pose alone from the upper face's landmarks and depth pairs,
   ``beta`` held at the start (paper II-C: the upper face moves least with expression).
4. **Pose and beta** jointly by Levenberg-Marquardt (:class:`~.problem.TrackProblem`), with the
   temporal prior towards the prediction when its weights are on. Steps 2-4 are the rounds of
   :func:`femtools.fitting.rounds.solve_rounds`.
5. **Lighting**: first-order SH (the appearance options' order) by robust linear least squares
   on the visible face vertices' colours with the albedo fixed, started from the last frame's
   (:func:`femtools.fitting.appearance.fit_lighting`); then, with ``terms.color_weight > 0``, a
   last LM pass with the colour term added.
6. **Lost?** Fewer than ``lost.min_landmarks`` landmarks (not fitted), a landmark RMS, depth RMS
   or inlier fraction beyond the thresholds: the frame is fitted again from a rigid start on its
   landmarks without the temporal prior (status ``reinit``); if that fails too, it is flagged
   ``lost`` and the next frame starts afresh. Nothing lost is carried silently.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..geometry.camera import Pose
from ..geometry.rotations import matrix_rotvec, rotvec_matrix
from .identity import Identity, fit_identity_first
from .options import TrackOptions
from .problem import Prediction, TrackProblem
from .rig import ExpressionRig, FrameData

__all__ = ["FrameTrack", "Tracker", "STATUSES"]

#: per-frame status: tracked from the prediction; re-initialised from landmarks (first frame,
#: after a loss or a long gap, or after a failed check); lost (too few landmarks or failed twice)
STATUSES = ("tracked", "reinit", "lost")


@dataclass(frozen=True, eq=False)
class FrameTrack:
    """The result of one :meth:`Tracker.push`.

    Attributes
    ----------
    frame : int
        Source frame number.
    status : str
        One of :data:`STATUSES`.
    reason : str
        Why a frame was re-initialised or lost (``""`` when tracked): ``start`` (the first
        frame), ``lost`` (after a lost frame), ``gap`` (after a gap longer than ``lost.max_gap``),
        ``reset``; or the failed test: ``landmarks`` (too few), ``landmark_rms``, ``depth_rms``,
        ``depth_fraction``.
    R : (3, 3) float64
        Model-to-colour-camera rotation (NaN when lost without a fit).
    t : (3,) float64, mm
    beta : (K_exp,) float64
    sh : (nb, 3) float64
        SH lighting (NaN when not fitted).
    gap : int
        Frame numbers missing since the previous frame pushed.
    n_landmarks, n_depth_pairs : int
    landmark_rms_px : float
        In px of the frame's own image.
    depth_rms_mm : float
        RMS point-to-plane distance of the visible vertices within the first re-initialisation gate.
    depth_fraction : float
        Fraction of the visible vertices with a depth sample that passed the final gate.
    iterations : int
        LM steps tried, all steps.
    energy : dict
        Each block's cost (chi^2 / 2) at the end.
    timings : dict
        Milliseconds: ``associate``, ``rigid``, ``solve``, ``lighting``, ``color``, ``total`` (the
        frame's tracking, without ``identity``: the identity fit when it ran on this frame).
    """

    frame: int
    status: str
    reason: str
    R: np.ndarray
    t: np.ndarray
    beta: np.ndarray
    sh: np.ndarray
    gap: int = 0
    n_landmarks: int = 0
    n_depth_pairs: int = 0
    landmark_rms_px: float = float("nan")
    depth_rms_mm: float = float("nan")
    depth_fraction: float = float("nan")
    iterations: int = 0
    energy: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

    @property
    def fitted(self) -> bool:
        return bool(np.isfinite(self.t).all())

    def vertices(self, rig_or_model, alpha=None) -> np.ndarray:
        """Posed vertices ``(n, 3)`` mm (colour camera) of a rig, or of any level of the model
        (or the full model) with ``alpha``: the parameters mean the same on every level."""
        if isinstance(rig_or_model, ExpressionRig):
            S = rig_or_model.shape(self.beta)
        else:
            S = rig_or_model.synthesize(alpha, self.beta)
        return S @ self.R.T + self.t

    def record(self) -> dict:
        """One JSON-ready line of ``frames.jsonl`` (no arrays but the parameters)."""
        def f(x):
            return None if not np.isfinite(x) else round(float(x), 6)
        return {"frame": self.frame, "status": self.status, "reason": self.reason, "gap": self.gap,
                "rotvec": [f(v) for v in (matrix_rotvec(self.R) if self.fitted else np.full(3, np.nan))],
                "t_mm": [f(v) for v in self.t], "beta": [f(v) for v in self.beta],
                "sh": [[f(v) for v in row] for row in self.sh], "n_landmarks": self.n_landmarks,
                "n_depth_pairs": self.n_depth_pairs, "landmark_rms_px": f(self.landmark_rms_px),
                "depth_rms_mm": f(self.depth_rms_mm), "depth_fraction": f(self.depth_fraction),
                "iterations": self.iterations, "energy": {k: f(v) for k, v in self.energy.items()},
                "timings_ms": {k: round(float(v), 3) for k, v in self.timings.items()}}


@dataclass
class _State:
    frame: int
    R: np.ndarray
    t: np.ndarray
    beta: np.ndarray


@dataclass(frozen=True, eq=False)
class TrackPairs:
    """One association of the tracker (:meth:`Tracker._associate`): the depth pairs kept, and the
    candidates, positions and normals the lighting, the colour term and the final figures read.

    Attributes
    ----------
    v : (j,) int64
        Vertices of the pairs kept (within the gate and the ray gate).
    q : (j, 3) float64, mm
        Their depth samples (colour camera).
    n : (j, 3) float64
        Their posed unit model normals (colour camera): the residuals' plane normals.
    X : (n, 3) float64, mm
        Every posed vertex of the rig (colour camera).
    N : (n, 3) float64
        Every posed unit vertex normal (colour camera).
    Nm : (n, 3) float64
        Every unit vertex normal in the model frame (a frame's later associations reuse them).
    cand : (c,) int64
        The candidates: vertices facing the camera (in the depth region, visible when ray-cast).
    d : (c,) float64, mm
        Each candidate's point-to-plane distance to its depth sample (NaN without one).
    has : (c,) bool
        Candidates with a depth sample.
    q_all : (c, 3) float64, mm
        The candidates' depth samples (NaN where none).
    """

    v: np.ndarray
    q: np.ndarray
    n: np.ndarray
    X: np.ndarray
    N: np.ndarray
    Nm: np.ndarray
    cand: np.ndarray
    d: np.ndarray
    has: np.ndarray
    q_all: np.ndarray

    def __len__(self) -> int:
        return int(self.v.size)

    @property
    def n_candidates(self) -> int:
        """Candidates with a depth sample (what the first round's gate is measured against)."""
        return int(self.has.sum())

    @property
    def keys(self) -> np.ndarray:
        """``(j,) int64``: the pairs' vertices (:class:`~femtools.fitting.rounds.Correspondences`)."""
        return self.v


@dataclass(frozen=True, eq=False)
class FrameFit:
    """The fit of one frame (:meth:`Tracker._fit`), before the lost-frame tests.

    Attributes
    ----------
    R : (3, 3) float64
        Model-to-colour-camera rotation.
    t : (3,) float64, mm
    beta : (K_exp,) float64
    sh : (nb, 3) float64
        SH lighting (NaN, ``(4, 3)``, when none was fitted).
    n_pairs : int
        Depth pairs of the final association.
    landmark_rms_px : float
        RMS 2-D distance of the landmarks fitted to their model points, px of the frame's image.
    depth_rms_mm : float
        RMS point-to-plane distance of the candidates within the first re-initialisation gate
        (NaN when none).
    depth_fraction : float
        Fraction of the candidates with a depth sample that passed the final gate.
    iterations : int
        LM steps tried, all steps.
    energy : dict
        Each block's cost (chi^2 / 2) at the end.
    has_depth : bool
        Some candidate had a depth sample (else the depth tests do not apply).
    """

    R: np.ndarray
    t: np.ndarray
    beta: np.ndarray
    sh: np.ndarray
    n_pairs: int
    landmark_rms_px: float
    depth_rms_mm: float
    depth_fraction: float
    iterations: int
    energy: dict
    has_depth: bool


class Tracker:
    """Track a sequence frame by frame (module docstring): ``Tracker(build, options).push(frame)``.

    Parameters
    ----------
    build : FitBuild
        The build (:func:`femtools.fitting.build.load_fit_build`); its level ``options.level``
        is tracked.
    options : TrackOptions or None
    identity : Identity or None
        The identity and albedo; None: fitted on the first frame pushed that has enough
        landmarks (``options.identity`` ``"first"``, the paper). A stream cannot look ahead for
        keyframes: with ``options.identity`` ``"keyframes"`` give the identity
        (:func:`~.keyframes.fit_identity_keyframes` on frames collected first).

    Attributes
    ----------
    identity : Identity or None
    rig : ExpressionRig or None
        The level at the identity (set with it).
    """

    def __init__(self, build, options: TrackOptions | None = None, *, identity: Identity | None = None):
        from ..stage import resolve_options

        self.options = resolve_options(options, TrackOptions)
        self.build = build
        self.level = build.level(self.options.level)
        self.identity = None
        self.rig = None
        self._history: list[_State] = []
        self._restart = "start"  # the reason of the next re-initialisation from landmarks
        self._sh = None
        self._last_frame = None
        self._shape = None  # (h, w) of the first frame's images
        self.identity_seconds = 0.0
        if identity is not None:
            self.set_identity(identity)
        elif self.options.identity == "keyframes":
            from ..errors import OptionsError

            raise OptionsError("identity keyframes: a streaming Tracker needs the keyframe identity given "
                               "(fit_identity_keyframes), or use track(), which picks the keyframes")

    # ------------------------------------------------------------------ identity
    def set_identity(self, identity: Identity) -> None:
        """Track with ``identity`` from now on (contracts the level's core with its ``alpha``)."""
        self.identity = identity
        self.rig = ExpressionRig(self.level, identity.alpha, identity.albedo_coeffs)
        if identity.sh and identity.sh[0] is not None:
            self._sh = np.array(identity.sh[0])

    def reset(self, reason: str = "reset") -> None:
        """Forget the motion history: the next frame starts from its landmarks (its status
        ``reinit`` with ``reason``)."""
        self._history.clear()
        self._restart = reason

    # ------------------------------------------------------------------ one frame
    def push(self, frame) -> FrameTrack:
        """Track one frame (module docstring); frames must come in increasing frame number.

        Raises
        ------
        InputError
            A frame number not after the previous one, or images of another size than the
            first frame's (the cameras of a sequence are fixed).
        """
        from ..fitting.init import inner_landmarks

        t_start = time.perf_counter()
        o = self.options
        shape = (frame.rgb.shape[:2], frame.depth.shape)
        if self._shape is None:
            self._shape = shape
        elif shape != self._shape:
            raise InputError(frame.source, f"frame {frame.index}: images are {shape[0][::-1]} colour / "
                                           f"{shape[1][::-1]} depth, the sequence's first frame had "
                                           f"{self._shape[0][::-1]} / {self._shape[1][::-1]}")
        if self._last_frame is not None and frame.index <= self._last_frame:
            raise InputError(frame.source, f"frame {frame.index} after frame {self._last_frame}: frames must "
                                           "come in increasing frame number")
        gap = 0 if self._last_frame is None else frame.index - self._last_frame - 1
        self._last_frame = frame.index
        L = inner_landmarks(frame) if frame.landmarks is not None else np.full((49, 2), np.nan)
        ok = np.isfinite(L).all(axis=1)
        if ok.sum() < o.lost.min_landmarks:
            self.reset("lost")
            return self._lost(frame.index, gap, "landmarks", int(ok.sum()), t_start)
        identity_ms = 0.0
        if self.rig is None:
            t0 = time.perf_counter()
            self.set_identity(fit_identity_first(self.level, frame, o, build=self.build))
            identity_ms = (time.perf_counter() - t0) * 1e3
            self.identity_seconds += identity_ms / 1e3
        fd = FrameData.from_frame(frame, edge_jump_mm=o.terms.edge_jump_mm)
        hist = self._history
        if hist and frame.index - hist[-1].frame - 1 > o.lost.max_gap:
            hist.clear()
            self._restart = "gap"
        reason = self._restart
        timings = dict.fromkeys(("associate", "rigid", "solve", "lighting", "color"), 0.0)
        status, fit = "reinit", None
        if hist:
            fit = self._fit(fd, L, ok, self._predict(frame.index), o.rounds, (), timings)
            reason = self._check(fit, frame)
            status = "reinit" if reason else "tracked"
        if status == "reinit":
            failed = "start"
            if self.identity is not None and frame.index in self.identity.frames:
                # an identity frame: start from the identity fit's own pose and expression
                j = self.identity.frames.index(frame.index)
                fit = self._fit(fd, L, ok, None, o.rounds, (), timings,
                                start=(self.identity.R[j], self.identity.t[j], self.identity.beta[j]))
                failed = self._check(fit, frame)
            if failed:
                fit = self._fit(fd, L, ok, None, o.reinit_rounds, o.terms.reinit_distance_mm, timings,
                                start=self._rigid_start(frame))
                failed = self._check(fit, frame)
            if failed:
                status, reason = "lost", failed
        if status == "lost":
            self.reset("lost")
        else:
            if status == "reinit":
                hist.clear()  # the motion before a re-initialisation is not trusted for the velocity
            hist.append(_State(frame.index, fit.R, fit.t, fit.beta))
            del hist[:-2]
        # the identity fit is not tracking: its time is kept apart
        timings["total"] = (time.perf_counter() - t_start) * 1e3 - identity_ms
        if identity_ms:
            timings["identity"] = identity_ms
        return FrameTrack(frame=frame.index, status=status, reason="" if status == "tracked" else reason,
                          R=fit.R, t=fit.t, beta=fit.beta, sh=fit.sh, gap=gap, n_landmarks=int(ok.sum()),
                          n_depth_pairs=fit.n_pairs, landmark_rms_px=fit.landmark_rms_px,
                          depth_rms_mm=fit.depth_rms_mm, depth_fraction=fit.depth_fraction,
                          iterations=fit.iterations, energy=fit.energy, timings=timings)

    # ------------------------------------------------------------------ helpers
    def _lost(self, number, gap, reason, n_lm, t_start) -> FrameTrack:
        K = self.level.model.exp_dims
        nb = 4 if self.options.appearance.order == 1 else 9
        nan = np.nan
        return FrameTrack(frame=number, status="lost", reason=reason, R=np.full((3, 3), nan), t=np.full(3, nan),
                          beta=np.full(K, nan), sh=np.full((nb, 3), nan), gap=gap, n_landmarks=n_lm,
                          timings={"total": (time.perf_counter() - t_start) * 1e3})

    def _predict(self, number: int) -> Prediction:
        o, h = self.options, self._history
        last = h[-1]
        steps = number - last.frame
        R, t, beta = last.R, last.t, last.beta
        if len(h) == 2:
            prev = h[0]
            s = steps / (last.frame - prev.frame)
            R = rotvec_matrix(s * matrix_rotvec(last.R @ prev.R.T)) @ last.R
            t = last.t + s * (last.t - prev.t)
            beta = last.beta + s * (last.beta - prev.beta)
        # the prediction's uncertainty grows with the frames it spans: its weight falls as 1 / steps^2
        return Prediction(R=R, t=t, beta=beta, w_beta=o.smooth_beta / steps ** 2, w_pose=o.smooth_pose / steps ** 2,
                          sigma_rad=np.radians(o.smooth_sigma_deg), sigma_mm=o.smooth_sigma_mm)

    def _rigid_start(self, frame):
        from ..fitting.init import rigid_init

        beta = self._history[-1].beta if self._history else self.level.model.mu_beta
        ri = rigid_init(self.level.model, frame, self.level.semantics, use_depth=bool(np.isfinite(frame.depth).any()),
                        alpha=self.rig.alpha, beta=beta)
        return ri.R, ri.t, np.array(beta, dtype=np.float64)

    def _associate(self, fd, R, t, beta, gate, normals=None) -> TrackPairs:
        """Depth pairs of the visible vertices at a pose and shape; ``normals`` (model frame) may
        be given from an earlier shape of the frame (they change little with its beta steps)."""
        rig, o = self.rig, self.options.terms
        S = rig.shape(beta)
        X = S @ R.T + t
        Nm = rig.normals(S) if normals is None else normals
        N = Nm @ R.T
        cand = np.einsum("ij,ij->i", N, X) < 0
        if o.depth_region == "face":
            cand &= rig.face_region
        if o.visibility == "raycast":
            cand &= self._renderer(fd).visible_vertices(S, fd.color_to_depth.compose(Pose(R, t)))
        v = np.flatnonzero(cand)
        q = fd.depth_points(X[v])
        has = np.isfinite(q[:, 2])
        with np.errstate(invalid="ignore"):
            d = np.abs(np.einsum("ij,ij->i", N[v], X[v] - q))
            # along the ray too: at grazing incidence a point-to-plane distance stays small for a
            # sample on an occluder (the nose in front of a turned cheek) far along the ray
            keep = has & (d <= gate) & (np.abs(X[v, 2] - q[:, 2]) <= o.ray_gate_factor * gate)
        return TrackPairs(v=v[keep], q=q[keep], n=N[v[keep]], X=X, N=N, Nm=Nm, cand=v, d=d, has=has, q_all=q)

    def _final(self, pairs: TrackPairs, R, t, beta) -> TrackPairs:
        """The last round's association at the solved pose and shape, without a new lookup: its
        candidates and depth samples are kept (points of the measured surface, so their
        point-to-plane distances to the solved model are still distances to that surface, to first
        order in the millimetre-size correction of a tracked frame), the distances and normals
        are brought to the final parameters. Saves a lookup per frame (BENCHMARKS.md, "track")."""
        S = self.rig.shape(beta)
        X = S @ R.T + t
        N = pairs.Nm @ R.T
        v, has = pairs.cand, pairs.has
        q = np.full((len(v), 3), np.nan)
        q[has] = pairs.q_all[has]
        o = self.options.terms
        gate = o.depth_max_distance_mm
        with np.errstate(invalid="ignore"):
            d = np.abs(np.einsum("ij,ij->i", N[v], X[v] - q))
            keep = has & (np.nan_to_num(d, nan=np.inf) <= gate) & (np.abs(X[v, 2] - q[:, 2]) <= o.ray_gate_factor * gate)
        return TrackPairs(v=v[keep], q=q[keep], n=N[v[keep]], X=X, N=N, Nm=pairs.Nm, cand=v, d=d, has=has, q_all=q)

    def _renderer(self, fd):
        from ..geometry.raycast import Renderer

        if getattr(self, "_rend", None) is None or self._rend.camera != fd.depth_camera:
            self._rend = Renderer(fd.depth_camera, self.rig.faces, nthreads=1)
        return self._rend

    def _problem(self, fd, L, ok, pairs: TrackPairs, pred, R0, *, beta_fixed=None, color=None) -> TrackProblem:
        """The frame's objective at ``pairs``; with ``beta_fixed`` the rigid step's (the pose alone,
        from the upper face's landmarks and pairs)."""
        o, rig = self.options.terms, self.rig
        lv = rig.landmarks[ok]
        uv = L[ok]
        pv, q, n = pairs.v, pairs.q, pairs.n
        if beta_fixed is not None:
            up = rig.upper[lv]
            lv, uv = lv[up], uv[up]
            upd = rig.upper[pv]
            pv, q, n = pv[upd], q[upd], n[upd]
        cam = fd.color_camera
        sigma_px = o.landmark_sigma_px * cam.width / 640.0
        return TrackProblem(rig, cam, lv, uv, pv, q, n, w_landmark=1.0 / sigma_px ** 2,
                            w_depth=1.0 / o.depth_sigma_mm ** 2, depth_loss=o.depth_loss,
                            depth_scale=o.depth_loss_scale_mm, lambda_exp=o.lambda_exp,
                            beta_fixed=beta_fixed, prediction=pred, color=color, frame=fd, R0=R0)

    def _fit(self, fd, L, ok, pred, rounds, gates, timings, *, start=None) -> FrameFit:
        """Rounds of association and LM (:func:`~femtools.fitting.rounds.solve_rounds`: ``gates``, then
        the final gate; the first round's gate widened when too few pairs pass; the rigid step first),
        then the final association, the lighting and the colour pass (:meth:`_finish`)."""
        from ..fitting.rounds import Correspondences, RoundsCriteria, solve_rounds
        from ..solvers.lm import LMOptions, levenberg_marquardt

        o = self.options
        if start is None:
            start = (pred.R, pred.t, pred.beta)
        # x = [phi, t, beta] with R = expm([phi]x) R0; R0 re-based to the current rotation each round
        R0, Nm = np.asarray(start[0], dtype=np.float64), None

        def rebase(x):
            nonlocal R0
            R0 = rotvec_matrix(x[:3]) @ R0
            return np.concatenate([np.zeros(3), x[3:]])

        def associate(x, k, gate):
            nonlocal Nm
            pairs = self._associate(fd, R0, x[3:6], x[6:], gate, Nm)
            Nm = pairs.Nm
            return Correspondences(depth=pairs)

        def rigid(corr, x):
            rp = self._problem(fd, L, ok, corr.depth, pred, R0, beta_fixed=x[6:])
            res = levenberg_marquardt(rp, x[:6], retract=rp.retract,
                                      options=LMOptions(max_iter=o.rigid_iterations, ftol=1e-6, xtol=1e-8, gtol=1e-8))
            return np.concatenate([res.x, x[6:]]), res.iterations

        lm_opt = LMOptions(max_iter=o.iterations, ftol=1e-6, xtol=1e-8, gtol=1e-8)
        # when fewer than min_depth_fraction pass the first gate, the prediction is off by more than the
        # gate (fast motion, or no velocity yet): the gates of a re-initialisation, not a lost depth term
        criteria = RoundsCriteria(max_rounds=rounds, gates_mm=tuple(gates), final_gate_mm=o.terms.depth_max_distance_mm,
                                  widen_below=o.lost.min_depth_fraction, widened_gates_mm=tuple(o.terms.reinit_distance_mm))
        x0 = np.concatenate([np.zeros(3), start[1], start[2]])
        res = solve_rounds(associate, lambda c: self._problem(fd, L, ok, c.depth, pred, R0), x0, lm=lm_opt,
                           criteria=criteria, rebase=rebase, first_step=rigid if o.rigid_iterations > 0 else None)
        timings["associate"] += res.timings["associate"] * 1e3
        timings["rigid"] += res.timings["first_step"] * 1e3
        timings["solve"] += res.timings["solve"] * 1e3
        x = rebase(res.x)
        return self._finish(fd, L, ok, pred, R0, x, res.correspondences.depth, res.iterations, lm_opt, timings)

    def _finish(self, fd, L, ok, pred, R0, x, pairs: TrackPairs, iterations: int, lm_opt, timings) -> FrameFit:
        """The last association brought to the solved parameters ``x`` (about ``R0``), the lighting, the
        colour pass when its weight is on, and the frame's figures."""
        from ..solvers.lm import levenberg_marquardt

        o = self.options
        t0 = time.perf_counter()
        R, t, beta = R0, x[3:6].copy(), x[6:].copy()
        final = self._final(pairs, R, t, beta)
        sh = self._lighting(fd, final)
        timings["lighting"] += (time.perf_counter() - t0) * 1e3
        problem = self._problem(fd, L, ok, final, pred, R0)
        if o.terms.color_weight > 0 and sh is not None:
            t0 = time.perf_counter()
            problem = self._problem(fd, L, ok, final, pred, R0, color=self._color(final, sh))
            res = levenberg_marquardt(problem, x, retract=problem.retract, options=lm_opt)
            x, iterations = res.x, iterations + res.iterations
            R, t, beta = problem.rotation(x), x[3:6].copy(), x[6:].copy()
            timings["color"] += (time.perf_counter() - t0) * 1e3
        blocks = problem.blocks(x, jacobian=False)
        energy = {b.name: b.contribution()[0] for b in blocks}
        rms = {b.name: float(np.sqrt(np.mean(b.r ** 2))) for b in blocks if b.r.size}
        d, has = final.d, final.has
        near = has & (np.nan_to_num(d, nan=np.inf) <= o.terms.reinit_distance_mm[0])
        return FrameFit(R=R, t=t, beta=beta, sh=sh if sh is not None else np.full((4, 3), np.nan),
                        n_pairs=len(final.v), landmark_rms_px=rms.get("landmarks", float("nan")) * np.sqrt(2.0),
                        depth_rms_mm=float(np.sqrt(np.mean(d[near] ** 2))) if near.any() else float("nan"),
                        depth_fraction=len(final.v) / max(int(has.sum()), 1), iterations=int(iterations),
                        energy=energy, has_depth=bool(has.any()))

    def _face_samples(self, pairs: TrackPairs) -> np.ndarray:
        """The candidates in the face region ``(f,) int64``: the lighting's and colour term's vertices."""
        v = pairs.cand
        v = v[self.rig.face_region[v]]
        return v

    def _lighting(self, fd, pairs: TrackPairs):
        from ..fitting.appearance_bounds import light_bounds
        from ..fitting.appearance_linear import fit_lighting

        rig, o = self.rig, self.options
        if rig.albedo is None:
            return None
        v = self._face_samples(pairs)
        colors = fd.colors(pairs.X[v])
        good = np.isfinite(colors).all(axis=1)
        v, colors = v[good], colors[good]
        nb = 4 if o.appearance.order == 1 else 9
        if len(v) < 3 * nb:
            return self._sh
        init = self._sh if self._sh is not None and self._sh.shape[0] == nb else None
        lf = fit_lighting((colors, pairs.N[v], rig.albedo[v]), o.appearance.order, loss=o.appearance.loss,
                          iterations=o.lighting_iterations if init is not None else o.appearance.irls_iterations,
                          init=init, bounds=light_bounds(o.appearance))
        self._sh = np.array(lf.coeffs)
        return self._sh

    def _color(self, pairs: TrackPairs, sh) -> dict:
        from ..geometry import sh as shmod

        rig, o = self.rig, self.options.terms
        v = self._face_samples(pairs)
        shading = rig.albedo[v] * shmod.irradiance(pairs.N[v], sh)
        return {"vertices": v, "shading": shading, "weight": o.color_weight / o.color_sigma ** 2,
                "loss": o.color_loss, "scale": 2.0 * o.color_sigma}

    def _check(self, fit: FrameFit, frame) -> str:
        """The first failed lost-frame test, or ``""``."""
        lo = self.options.lost
        scale = frame.color_camera.width / 640.0
        if not np.isfinite(fit.landmark_rms_px) or fit.landmark_rms_px > lo.landmark_rms_px * scale:
            return "landmark_rms"
        if fit.has_depth:
            if not fit.depth_rms_mm <= lo.depth_rms_mm:
                return "depth_rms"
            if fit.depth_fraction < lo.min_depth_fraction:
                return "depth_fraction"
        return ""
