"""The round loop every fit shares: associate, then Levenberg-Marquardt, then test convergence.

A fit whose correspondences depend on the parameters (depth pairs, silhouette picks, colour
samples) cannot hand them to one least-squares solve: it holds them fixed for a few LM steps, makes
them anew at the result, and repeats. :func:`solve_rounds` is that loop, for stage 1
(:func:`~.landmarks_depth.fit_landmarks_depth`), the photometric refinement
(:func:`~.photometric.refine_photometric`), the tracker's per-frame fit
(:class:`femtools.tracking.tracker.Tracker`) and the keyframe identity
(:func:`femtools.tracking.keyframes.fit_identity_keyframes`). What differs between them is data
(:class:`RoundsCriteria`) or a plug-in:

- ``associate(x, k, gate_mm) -> Correspondences``: the correspondences of round ``k`` at ``x``,
  depth pairs rejected beyond ``gate_mm`` (the criteria's gate schedule);
- ``make_problem(correspondences) -> problem``: the objective at fixed correspondences, a callable
  ``problem(x, jacobian)`` giving the normal equations (:func:`~femtools.solvers.lm.levenberg_marquardt`'s
  ``fun``), with ``problem.retract(x, dx)``, and ``problem.posed(x) -> (k, 3) mm`` (the points the
  motion test follows; needed only with ``motion_tol_mm``); its ``cost_atol``, when it has one,
  raises the LM's;
- ``solve(problem, x, options) -> LMResult``: the round's solve (default: the LM; the keyframes plug
  in their block-arrow one);
- ``rebase(x) -> x``: the parameters re-expressed at the start of each round (the tracker's rotation
  is a small rotation vector about a reference that follows the fit);
- ``first_step(correspondences, x) -> (x, iterations)``: a solve of its own before the first round's
  LM (the tracker's rigid step on the upper face).

Each round ``k``: rebase; associate at gate ``gates_mm[k]``, then ``final_gate_mm``; in the first
round, too few pairs at the final gate switch to ``widened_gates_mm``; repeated contour picks stop
the rounds (``stop_on_repeat``); the first step; the LM; then, once ``settle_rounds`` rounds at the
final gate have passed, the motion test (no followed point moved more than ``motion_tol_mm``) and
the association test (the LM converged and fewer than ``association_tol`` of the depth pairs
changed since the last round).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from ..solvers.lm import LMOptions, LMResult

__all__ = ["Correspondences", "RoundsCriteria", "RoundsResult", "solve_rounds", "STOP_REASONS"]

#: why :func:`solve_rounds` stopped: a test passed (``motion``, ``association``, ``repeat``), out of
#: rounds, or a solve met a non-finite cost, gradient or Gauss-Newton matrix
STOP_REASONS = ("motion", "association", "repeat", "rounds", "not_finite")


@dataclass(frozen=True, eq=False)
class Correspondences:
    """What a round holds fixed while its LM runs.

    Attributes
    ----------
    depth : DepthPairs or None
        The depth pairs (:class:`~.association.DepthPairs`, or the tracker's own
        :class:`~femtools.tracking.tracker.TrackPairs`): ``len()`` is the pairs kept,
        ``n_candidates`` those that found a depth sample before the gate, ``keys (j,) int64`` what
        identifies a pair from one association to the next (read by the association test only).
    contours : (17,) int64 or None
        The silhouette vertex picked on each contour line (-1: none).
    color : ColorSamples or None
        The photometric term's samples (:class:`~.photometric_samples.ColorSamples`).
    frames : tuple of Correspondences
        One per frame of a joint problem (the keyframe identity); empty otherwise.
    """

    depth: object | None = None
    contours: np.ndarray | None = None
    color: object | None = None
    frames: tuple = ()


@dataclass(frozen=True, kw_only=True)
class RoundsCriteria:
    """When the rounds stop, and the gate each one rejects depth pairs at.

    Attributes
    ----------
    max_rounds : int
        Most rounds (association then LM).
    gates_mm : tuple of float, mm
        Rejection distance of the first rounds (coarse, for a start that may be centimetres off).
    final_gate_mm : float, mm
        Rejection distance of every later round.
    motion_tol_mm : float or None, mm
        Stop after a round whose LM moved the problem's followed points (``problem.posed``) by at
        most this; None: no motion test.
    motion_percentile : float or None
        The motion measured: None, the largest change of any coordinate of any point; a number,
        that percentile of the points' displacement lengths (a few points at an occluding edge
        change triangles every round and keep moving).
    association_tol : float or None
        Stop after a round whose LM converged and whose depth pairs (by ``keys``) differ from the
        last round's by at most this fraction of their union; None: no association test.
    settle_rounds : int
        Rounds at the final gate before the motion and association tests apply (1: each test
        compares two rounds at the final gate).
    stop_on_repeat : bool
        Stop when a round's contour picks repeat picks made before in the fit (the problem the LM
        already solved, or a cycle more rounds would not leave); the picks stay the fit's.
    final_association : bool
        When the rounds run out, associate once more at the final parameters (the contour picks a
        fit started from this one starts with).
    widen_below : float
        When the first round is at the final gate and its pairs are fewer than this fraction of
        their candidates (a start off by more than the gate), the rounds take ``widened_gates_mm``
        instead (and at least one round after them); 0: never.
    widened_gates_mm : tuple of float, mm
    """

    max_rounds: int
    gates_mm: tuple = ()
    final_gate_mm: float = float("inf")
    motion_tol_mm: float | None = None
    motion_percentile: float | None = None
    association_tol: float | None = None
    settle_rounds: int = 0
    stop_on_repeat: bool = False
    final_association: bool = False
    widen_below: float = 0.0
    widened_gates_mm: tuple = ()

    def __post_init__(self):
        if self.max_rounds < 1 or self.settle_rounds < 0:
            raise ValueError("RoundsCriteria: max_rounds must be >= 1 and settle_rounds >= 0")
        for name in ("motion_tol_mm", "association_tol"):
            v = getattr(self, name)
            if v is not None and not v >= 0:
                raise ValueError(f"RoundsCriteria: {name} must be >= 0 or None")
        if self.motion_percentile is not None and not 0 <= self.motion_percentile <= 100:
            raise ValueError("RoundsCriteria: motion_percentile must be in [0, 100] or None")

    def too_few(self, pairs) -> bool:
        """Whether a first association at the final gate keeps too few of its candidates
        (:attr:`widen_below`): the rounds then take :attr:`widened_gates_mm`."""
        return bool(self.widened_gates_mm) and pairs is not None and \
            len(pairs) < self.widen_below * max(int(pairs.n_candidates), 1)

    def motion(self, before: np.ndarray, after: np.ndarray) -> float:
        """How far the points ``(k, 3)`` mm moved (:attr:`motion_percentile`), mm; 0 without points."""
        d = np.asarray(after) - np.asarray(before)
        if not d.size:
            return 0.0
        if self.motion_percentile is None:
            return float(np.abs(d).max())
        return float(np.percentile(np.linalg.norm(d, axis=1), self.motion_percentile))


@dataclass(frozen=True, eq=False)
class RoundsResult:
    """Result of :func:`solve_rounds`.

    Attributes
    ----------
    x : (p,) float64
        Final parameters: the last solve's (re-expressed by ``rebase`` only when a final association
        was made at them).
    energy_history : tuple of dict
        Each block's cost (name -> chi^2 / 2) at the start of each round's LM and after each of its
        accepted steps; ``round_starts`` says where each round begins.
    round_starts : tuple of int
    iterations : int
        LM steps tried, all rounds, the first step's included.
    reason : str
        One of :data:`STOP_REASONS`.
    lm : LMResult
        The last round's solve.
    problem : object
        The last round's problem (at the correspondences its LM held fixed).
    correspondences : Correspondences
        The last association: the last round's, or the one after it (``final_association``, or
        the picks that repeated).
    n_depth_pairs : tuple of int
        Depth pairs of each round's association (empty without depth).
    contour_changes : tuple of int
        Contour lines whose pick changed at each association after the first.
    timings : dict
        Seconds: ``associate``, ``first_step``, ``solve`` (the problems and their solves).
    """

    x: np.ndarray
    energy_history: tuple
    round_starts: tuple
    iterations: int
    reason: str
    lm: LMResult
    problem: object
    correspondences: Correspondences
    n_depth_pairs: tuple = ()
    contour_changes: tuple = ()
    timings: dict = field(default_factory=dict)

    @property
    def rounds(self) -> int:
        """Rounds whose LM ran."""
        return len(self.round_starts)

    @property
    def settled(self) -> bool:
        """A test stopped the rounds (motion, association or repeated picks)."""
        return self.reason in ("motion", "association", "repeat")


def _lm_solve(problem, x, options: LMOptions) -> LMResult:
    from ..solvers.lm import levenberg_marquardt

    return levenberg_marquardt(problem, x, retract=problem.retract, options=options)


class _Associations:
    """The associations of one :func:`solve_rounds`: the last one, the contour picks made so far and
    how many lines each new pick changed."""

    def __init__(self, associate: Callable, timings: dict):
        self.associate, self.timings = associate, timings
        self.last, self.seen, self.changes = None, set(), []

    def make(self, x, k: int, gate_mm: float, *, anew: bool = False) -> bool:
        """Associate round ``k`` at ``x``; whether its contour picks repeat earlier ones. ``anew``: it
        replaces the last association (the same round at another gate), not a change of picks."""
        t0 = time.perf_counter()
        new = self.associate(x, k, gate_mm)
        self.timings["associate"] += time.perf_counter() - t0
        old = None if anew else self.last
        if old is not None and old.contours is not None and new.contours is not None:
            self.changes.append(int((new.contours != old.contours).sum()))
        self.last = new
        if new.contours is None:
            return False
        key = new.contours.tobytes()
        repeated = key in self.seen
        self.seen.add(key)
        return repeated


def _options(lm: LMOptions, problem, last: LMResult | None) -> LMOptions:
    """A round's LM options: ``lm`` at ``last``'s final damping (floored at ``lm.mu0``) when given, the
    cost floor raised to the problem's own ``cost_atol`` (the rounding of its residuals)."""
    opts = lm if last is None else replace(lm, mu0=max(float(last.mu), lm.mu0))
    atol = getattr(problem, "cost_atol", None)
    return opts if atol is None else replace(opts, cost_atol=max(opts.cost_atol, float(atol)))


def _keys(corr: Correspondences) -> set:
    return set(np.asarray(corr.depth.keys).tolist())


def _test(c: RoundsCriteria, res: LMResult, moved: float | None, keys: set | None, prev: set | None) -> str | None:
    """The test a tested round passed (``motion``, ``association``), or None."""
    if moved is not None and moved <= c.motion_tol_mm:
        return "motion"
    if keys is not None and prev is not None and res.converged and \
            len(keys ^ prev) / max(len(keys | prev), 1) <= c.association_tol:
        return "association"
    return None


def solve_rounds(associate: Callable, make_problem: Callable, x0: np.ndarray, *, lm: LMOptions,
                 criteria: RoundsCriteria, solve: Callable | None = None, rebase: Callable | None = None,
                 first_step: Callable | None = None, carry_damping: bool = False) -> RoundsResult:
    """Alternate association and Levenberg-Marquardt until a criterion holds (module docstring).

    Parameters
    ----------
    associate, make_problem, solve, rebase, first_step : callable
        The hooks (module docstring); ``solve`` None: :func:`~femtools.solvers.lm.levenberg_marquardt`
        with the problem's ``retract``; ``rebase`` and ``first_step`` None: none.
    x0 : (p,) float64
        Start.
    lm : LMOptions
        Each round's LM (``cost_atol`` raised to the problem's own).
    criteria : RoundsCriteria
    carry_damping : bool
        Start each round's LM at the last one's final damping (floored at ``lm.mu0``): a later round
        starts near the solution, where a fresh small damping spends its steps rising again.

    Returns
    -------
    RoundsResult
    """
    solve = solve or _lm_solve
    c = criteria
    x = np.asarray(x0, dtype=np.float64)
    gates, max_rounds = tuple(c.gates_mm), c.max_rounds
    history, starts, n_pairs = [], [], []
    timings = {"associate": 0.0, "first_step": 0.0, "solve": 0.0}
    assoc = _Associations(associate, timings)
    res = problem = prev_keys = None
    iterations, reason, k = 0, "rounds", 0
    while k < max_rounds:
        if rebase is not None:
            x = rebase(x)
        if assoc.make(x, k, gates[k] if k < len(gates) else c.final_gate_mm) and c.stop_on_repeat and k > 0:
            reason = "repeat"
            break
        corr = assoc.last
        if k == 0 and not gates and c.too_few(corr.depth):
            gates = tuple(c.widened_gates_mm)
            max_rounds = max(max_rounds, len(gates) + 1)
            assoc.make(x, 0, gates[0], anew=True)
            corr = assoc.last
        if corr.depth is not None:
            n_pairs.append(len(corr.depth))
        if k == 0 and first_step is not None:
            t0 = time.perf_counter()
            x, it = first_step(corr, x)
            iterations += it
            timings["first_step"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        problem = make_problem(corr)
        res = solve(problem, x, _options(lm, problem, res if carry_damping else None))
        final = k >= len(gates)
        tested = final and k - len(gates) >= c.settle_rounds
        moved = c.motion(problem.posed(x), problem.posed(res.x)) if tested and c.motion_tol_mm is not None else None
        timings["solve"] += time.perf_counter() - t0
        x = res.x
        starts.append(len(history))
        history.extend(res.block_history)
        iterations += res.iterations
        k += 1
        if res.reason == "not_finite":
            reason = "not_finite"
            break
        keys = _keys(corr) if final and c.association_tol is not None and corr.depth is not None else None
        passed = _test(c, res, moved, keys, prev_keys) if tested else None
        if passed is not None:
            reason = passed
            break
        prev_keys = keys
    else:
        if c.final_association:
            x = rebase(x) if rebase is not None else x
            if assoc.make(x, k, gates[k] if k < len(gates) else c.final_gate_mm) and c.stop_on_repeat:
                reason = "repeat"
    return RoundsResult(x=x, energy_history=tuple(history), round_starts=tuple(starts), iterations=int(iterations),
                        reason=reason, lm=res, problem=problem, correspondences=assoc.last,
                        n_depth_pairs=tuple(n_pairs), contour_changes=tuple(assoc.changes), timings=timings)
