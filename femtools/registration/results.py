"""Typed result of one registration step (paper II-B) and the distance statistics QA reports.

Every step (landmark fit, dense parametric fit, non-rigid Laplacian deformation) returns a
:class:`StepResult`, the pattern of Open3D's ``RegistrationResult``: the solution, how it was
reached (iterations, convergence flag, energy history) and the per-vertex error.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["StepResult"]


def _readonly(a, dtype=np.float64):
    if a is None:
        return None
    arr = np.array(a, dtype=dtype)  # a copy: the result never aliases a caller's array
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class StepResult:
    """Result of one registration step (arrays stored read-only).

    Attributes
    ----------
    V : (n, 3) float64, mm
        Registered model vertices in the donor's frame.
    R : (3, 3) float64 or None
        Rotation of the model into the donor frame (parametric steps); ``V = s R X + t``.
    t : (3,) float64, mm, or None
        Translation.
    s : float or None
        Uniform scale (1.0 unless scale estimation was asked for).
    alpha : (K_id,) float64 or None
        Identity weights (parametric steps).
    beta : (K_exp,) float64 or None
        Expression weights (parametric steps).
    iterations : int
        Outer iterations performed.
    converged : bool
        True when the energy stopped falling (relative decrease below the tolerance) before
        ``max_iter``.
    energy_history : tuple of float
        Objective (mm^2, prior included) after each iteration.
    per_vertex_distance_mm : (n,) float64, mm
        Distance of each registered vertex to the donor (to its landmark for step 1 on
        landmark vertices, NaN elsewhere when no surface is known; to the donor surface
        otherwise).
    stats : dict
        :func:`distance_stats` of ``per_vertex_distance_mm`` plus step-specific entries
        (pair counts, thresholds, timings).
    name : str
        Step name (``"landmarks"``, ``"dense"``, ``"laplacian"``).
    """

    V: np.ndarray
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    s: float | None = None
    alpha: np.ndarray | None = None
    beta: np.ndarray | None = None
    iterations: int = 0
    converged: bool = False
    energy_history: tuple = ()
    per_vertex_distance_mm: np.ndarray | None = None
    stats: dict = field(default_factory=dict)
    name: str = ""

    def __post_init__(self):
        V = _readonly(self.V)
        if V.ndim != 2 or V.shape[1] != 3:
            raise ValueError(f"StepResult.V must be (n, 3), got {V.shape}")
        object.__setattr__(self, "V", V)
        for name in ("R", "t", "alpha", "beta", "per_vertex_distance_mm"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))
        if self.R is not None and self.R.shape != (3, 3):
            raise ValueError(f"StepResult.R must be (3, 3), got {self.R.shape}")
        if self.t is not None and self.t.shape != (3,):
            raise ValueError(f"StepResult.t must be (3,), got {self.t.shape}")
        d = self.per_vertex_distance_mm
        if d is not None and d.shape != (V.shape[0],):
            raise ValueError(f"per_vertex_distance_mm must be ({V.shape[0]},), got {d.shape}")
        object.__setattr__(self, "s", None if self.s is None else float(self.s))
        object.__setattr__(self, "iterations", int(self.iterations))
        object.__setattr__(self, "converged", bool(self.converged))
        object.__setattr__(self, "energy_history", tuple(float(e) for e in self.energy_history))
        object.__setattr__(self, "stats", dict(self.stats))
        object.__setattr__(self, "name", str(self.name))

    @property
    def transform(self):
        """The rigid part as a :class:`~femtools.solvers.rigid.RigidTransform` (or None)."""
        if self.R is None or self.t is None:
            return None
        from ..solvers.rigid import RigidTransform

        return RigidTransform(self.R, self.t, 1.0 if self.s is None else self.s)

    def summary(self) -> dict:
        """JSON-ready summary (no per-vertex arrays): name, iterations, converged, stats, energy."""
        out = {"name": self.name, "iterations": self.iterations, "converged": self.converged,
               "energy_history": list(self.energy_history), "stats": dict(self.stats)}
        if self.s is not None:
            out["scale"] = self.s
        return out
