"""Step 3 of the registration (paper II-B): non-rigid Laplacian surface editing.

After the parametric fits of steps 1-2 the model is posed and shaped like the donor, but the
bilinear model cannot express every detail. Step 3 moves each vertex freely while keeping the
mesh's local shape, as in Laplacian surface editing (Sorkine et al. 2004):

    E(V) = s * ||L V - delta||^2 + sum_i w_i ||V_i - T_i||^2,    delta = L V0,

with ``L`` the cotangent Laplacian of the step-2 mesh ``V0`` (libigl), ``T_i`` the closest donor
surface point of vertex ``i`` (rejected by distance and normal angle as in step 2) and ``s`` a
stiffness lowered from stiff to loose. Each stiffness runs several correspondence updates
(closest points -> one linear solve) and stops early when the energy stops falling.

Why the system matrix stays fixed (option (c) of the design note): the normal equations are
``(s L^T L + W) V = s L^T delta + W T``. ``W`` is a per-vertex diagonal that depends only on
the topology -- 1 for interior vertices, 0 for boundary vertices -- never on which pairs are
kept. A rejected vertex keeps its weight but targets its *own current position*, so it is held
where it is for that update (a proximal step) and is otherwise carried by its neighbours through
the Laplacian term. Hence the matrix changes only with ``s``: it is factorised once per
stiffness and every correspondence update is two triangular solves. Refactorising whenever the
kept set changed (option (b)) would cost a factorisation per update for no gain in accuracy.

Holes (eyes, mouth) and the outer boundary: every vertex keeps its Laplacian coordinates, so
hole rims move with their neighbours and neither tear nor collapse. Boundary vertices get the
constraint weight ``boundary_weight`` (an option, fixed per run so the matrix stays fixed). The
default 1 pulls them like any vertex, subject to the same distance and normal rejection: a
closest-point target moves a rim vertex along the surface normal, not across the opening, so
a hole-free donor (BFM is a disc) does not close the holes (tested), while a donor that has the
rims (a remeshed model) fixes them -- with weight 0 the rims only follow the Laplacian and
keep step 2's rim error, far above the error elsewhere (BENCHMARKS.md, "one-off measurements").

Sliding (issue 11): closest-point targets only see the distance to the surface, so the mesh
can slide along the donor; on known-truth cases (``tests/registration_cases.py``) the error
after step 3 was almost all tangential. Three measures hold it, all keeping the matrix fixed:

* the schedule starts much stiffer (``stiffness`` 3000, 100, 3, 0.03; issue 11 had 10 .. 0.03 in
  six levels): while the mesh is nearly rigid locally, the shape features (nose, brows, chin,
  ears) pull it into tangential register, and the loose levels only fit the remaining detail
  (coarse to fine in stiffness). Four levels from 3000 did better than six from 1000 on the ICT
  cases (BENCHMARKS.md, "one-off measurements") with two thirds of the factorisations;
* the landmarks stay as soft constraints (``landmark_weight``): a landmark vertex's weight is
  ``1 + landmark_weight`` and its target the weighted mean of its closest point and its
  landmark, fixed per run;
* a pair whose closest donor point lies on the donor's boundary is rejected
  (``reject_boundary``): beyond a donor that covers less than the model, or over a donor's
  hole, the closest point is on the rim and would drag the mesh into it. The model's own
  boundary vertices keep such pairs: on a donor with the same rim or holes the rim is their
  counterpart (rejecting them left the synthetic rims off the surface: BENCHMARKS.md, "one-off
  measurements").

Measured alternatives (ARAP-style rotation updates of the Laplacian coordinates, symmetric
donor-to-model pairs, a free expression in step 2) did not lower the correspondence error
enough to pay for themselves; the figures are in BENCHMARKS.md.

Rotation invariance: plain Laplacian coordinates are not rotation invariant. They are expressed
in the step-2 frame, and step 2 has already aligned the mesh rigidly and parametrically to the
donor, so the remaining deformation is small and nearly translational; plain deltas are
adequate here (no per-vertex rotation update).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import InputError, OptionsError
from ..geometry.stats import distance_stats
from ..options import opt
from .results import StepResult

__all__ = ["LaplacianOptions", "LaplacianDeformer", "deform_nonrigid", "boundary_vertices"]




@dataclass(frozen=True, kw_only=True)
class LaplacianOptions:
    """Options of step 3 (non-rigid Laplacian deformation)."""

    stiffness: tuple[float, ...] = opt(
        (3000.0, 100.0, 3.0, 0.03),
        "stiffness schedule, stiff to loose: weight of the Laplacian term relative to the donor "
        "pull, for a Laplacian normalised to unit mean diagonal", gt=0)
    updates_per_stiffness: int = opt(6, "maximum correspondence updates (closest points + solve) per stiffness", min=1)
    max_distance_mm: float = opt(3.0, "reject a vertex-donor pair farther apart than this at the loosest "
                                     "stiffness (paper: 3 mm)", gt=0)
    initial_max_distance_mm: float = opt(
        0.0, "rejection distance at the stiffest level, shrinking geometrically to max_distance_mm "
             "over the schedule; 0: the largest step-2 distance, capped at 10 x max_distance_mm", min=0)
    max_normal_angle_deg: float = opt(
        70.0, "reject a pair whose normals differ by more than this angle, degrees (looser than step 2's 45: "
              "where the parametric fit left a region tilted, 45 rejected the pairs that would fix it)", gt=0, max=180)
    tol: float = opt(1e-2, "next stiffness once the energy falls by less than this fraction in one update (at a "
                           "loose level it keeps creeping down as the mesh slides along the donor)", min=0)
    boundary_weight: float = opt(1.0, "donor-pull weight of boundary vertices (holes, outer rim) relative to interior ones, "
                                     "pairs rejected as for the others; 0: they only follow the Laplacian", min=0, max=1)
    landmark_weight: float = opt(10.0, "weight of each landmark's pull to its donor landmark, relative to one closest-point "
                                       "pair, at every stiffness (0: landmarks are used by step 1 only)", min=0)
    reject_boundary: bool = opt(True, "reject pairs whose closest donor point lies on the donor's boundary (rim, holes), "
                                      "except those of the model's own boundary vertices")

    def __post_init__(self):
        if not self.stiffness or any(not np.isfinite(s) or s <= 0 for s in self.stiffness):
            raise OptionsError(f"stiffness must be a non-empty list of positive numbers, got {self.stiffness}")
        if self.updates_per_stiffness < 1:
            raise OptionsError(f"updates_per_stiffness must be >= 1, got {self.updates_per_stiffness}")
        if not self.max_distance_mm > 0:
            raise OptionsError(f"max_distance_mm must be > 0, got {self.max_distance_mm}")
        if not self.initial_max_distance_mm >= 0:
            raise OptionsError(f"initial_max_distance_mm must be >= 0, got {self.initial_max_distance_mm}")
        if not 0 < self.max_normal_angle_deg <= 180:
            raise OptionsError(f"max_normal_angle_deg must be in (0, 180], got {self.max_normal_angle_deg}")
        if not (np.isfinite(self.landmark_weight) and self.landmark_weight >= 0):
            raise OptionsError(f"landmark_weight must be a finite value >= 0, got {self.landmark_weight}")
        if not 0.0 <= self.boundary_weight <= 1.0:
            raise OptionsError(f"boundary_weight must be in [0, 1], got {self.boundary_weight}")
        if not self.tol >= 0:
            raise OptionsError(f"tol must be >= 0, got {self.tol}")


def boundary_vertices(F: np.ndarray, n: int) -> np.ndarray:
    """Mask of the vertices on a boundary edge (holes and outer rim), ``(n,) bool``."""
    import igl

    mask = np.zeros(n, dtype=bool)
    E = igl.boundary_facets(np.ascontiguousarray(F, dtype=np.int64))
    E = E[0] if isinstance(E, tuple) else E  # libigl 2.6 may also return face indices
    mask[np.asarray(E, dtype=np.int64).ravel()] = True
    return mask


class LaplacianDeformer:
    """Laplacian surface editing solver for one mesh: set-up once, many cheap solves.

    Parameters
    ----------
    V0 : (n, 3) float64, mm
        The rest shape (the step-2 mesh); its Laplacian coordinates are preserved.
    F : (m, 3) int64
        Triangles, CCW.
    boundary_weight : float in [0, 1]
        Constraint weight of boundary vertices (0: not pulled onto the donor, see the module
        docstring); interior vertices have weight 1.
    landmarks : (k,) int64 or None
        Landmark vertices, whose weight grows by ``landmark_weight`` (soft landmark constraints).
    landmark_weight : float >= 0

    Attributes
    ----------
    L : (n, n) scipy.sparse.csc_matrix
        Cotangent Laplacian of ``V0`` scaled to unit mean absolute diagonal, so the stiffness is
        comparable between meshes (cotangent weights are already scale-free).
    delta : (n, 3) float64
        Differential coordinates ``L V0``.
    weights : (n,) float64
        Constraint weight per vertex (1 interior, ``boundary_weight`` on the boundary, plus
        ``landmark_weight`` per landmark).
    pull_weights : (n,) float64
        The closest-point part of ``weights`` (without the landmarks).
    factorizations : int
        How many matrices were factorised so far (one per distinct stiffness).
    """

    def __init__(self, V0: np.ndarray, F: np.ndarray, *, boundary_weight: float = 1.0, landmarks=None,
                 landmark_weight: float = 0.0):
        import igl

        V0 = np.array(V0, dtype=np.float64)  # a copy: the solver never aliases the caller's mesh
        F = np.ascontiguousarray(F, dtype=np.int64)
        if V0.ndim != 2 or V0.shape[1] != 3 or not np.isfinite(V0).all():
            raise InputError("V0", f"expected finite (n, 3) vertices, got shape {V0.shape}")
        if F.ndim != 2 or F.shape[1] != 3 or F.size == 0 or F.min() < 0 or F.max() >= len(V0):
            raise InputError("F", f"expected (m, 3) triangle indices into {len(V0)} vertices")
        L = igl.cotmatrix(V0, F).tocsc()
        diag = np.abs(L.diagonal())
        scale = float(diag[diag > 0].mean()) if (diag > 0).any() else 1.0
        self.L = (L / scale).tocsc()
        self.V0 = V0
        self.F = F
        self.delta = self.L @ V0
        self.boundary = boundary_vertices(F, len(V0))
        self.pull_weights = np.ones(len(V0))
        self.pull_weights[self.boundary] = float(boundary_weight)
        self.weights = self.pull_weights.copy()
        self.landmarks = None if landmarks is None or not landmark_weight else np.asarray(landmarks, dtype=np.int64)
        self.landmark_weight = float(landmark_weight) if self.landmarks is not None else 0.0
        if self.landmarks is not None:
            if self.landmarks.size and (self.landmarks.min() < 0 or self.landmarks.max() >= len(V0)):
                raise InputError("landmarks", f"landmark vertex indices must be in [0, {len(V0)})")
            np.add.at(self.weights, self.landmarks, self.landmark_weight)
        self._LtL = (self.L.T @ self.L).tocsc()
        self._Ltd = self.L.T @ self.delta
        self._solvers: dict[float, Callable] = {}
        self.factorizations = 0

    @property
    def n_vertices(self) -> int:
        return len(self.V0)

    def _solver(self, stiffness: float) -> Callable:
        import scipy.sparse as sp
        from scipy.sparse.linalg import splu

        key = float(stiffness)
        if key not in self._solvers:
            A = (key * self._LtL + sp.diags(self.weights)).tocsc()
            # A is SPD, so LU needs no pivoting: with partial pivoting SuperLU abandons the symmetric
            # (minimum-degree on A^T + A) ordering and took 1.6 s per 11K-vertex factorisation
            # (9.6 s of step 3 in issue 11); without it, 0.12 s and the same residual (1e-14).
            lu = splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
            self._solvers[key] = lu.solve
            self.factorizations += 1
        return self._solvers[key]

    def solve(self, stiffness: float, targets: np.ndarray) -> np.ndarray:
        """Minimiser of ``s ||L V - delta||^2 + sum_i w_i ||V_i - T_i||^2``.

        Parameters
        ----------
        stiffness : float > 0
        targets : (n, 3) float64, mm
            One target per vertex (rejected vertices: their current position); targets of
            zero-weight vertices are ignored.

        Returns
        -------
        (n, 3) float64, mm
        """
        T = np.asarray(targets, dtype=np.float64)
        if T.shape != self.V0.shape:
            raise InputError("targets", f"expected {self.V0.shape}, got {T.shape}")
        rhs = stiffness * self._Ltd + self.weights[:, None] * T
        return np.asarray(self._solver(stiffness)(rhs), dtype=np.float64)

    def blend_landmarks(self, targets: np.ndarray, points: np.ndarray | None) -> np.ndarray:
        """Per-vertex targets with the landmark pulls folded in (weighted means, weights :attr:`weights`).

        ``sum_i w_i |V_i - T_i|^2`` with the blended targets equals the closest-point plus the
        landmark terms up to a constant, so the fixed matrix still applies.
        """
        if self.landmarks is None or points is None:
            return targets
        num = self.pull_weights[:, None] * targets
        np.add.at(num, self.landmarks, self.landmark_weight * np.asarray(points, dtype=np.float64))
        return np.divide(num, self.weights[:, None], out=np.array(targets, dtype=np.float64),
                         where=self.weights[:, None] > 0)

    def energy(self, stiffness: float, V: np.ndarray, targets: np.ndarray) -> tuple[float, float]:
        """``(total, data)`` energy of ``V`` (mm^2): the objective and its donor-pull part."""
        R = self.L @ V - self.delta
        data = float(np.sum(self.weights[:, None] * (V - targets) ** 2))
        return float(stiffness * np.sum(R * R)) + data, data


def distance_schedule(options: LaplacianOptions, start_distances: np.ndarray) -> list[float]:
    """Rejection distance per stiffness level, mm: geometric from loose to ``max_distance_mm``.

    Regions the parametric fit could not reach (step 2 can leave parts of the face well beyond
    3 mm, a good share of the vertices on ICT geometry: BENCHMARKS.md, "one-off measurements")
    would otherwise never get a pair; while the mesh is stiff a far pair only drags a whole
    region, and the paper's 3 mm holds at the end.
    """
    final = options.max_distance_mm
    d0 = options.initial_max_distance_mm
    if d0 == 0.0:
        # The largest start distance, so every vertex gets a pair while the mesh is stiff (the
        # 99th percentile left ICT's worst region unpaired: 0.17 mm mean error against 0.10).
        finite = start_distances[np.isfinite(start_distances)]
        d0 = min(float(finite.max()), 10.0 * final) if len(finite) else final
    d0 = max(d0, final)
    L = len(options.stiffness)
    if L == 1:
        return [final]
    return [float(d0 * (final / d0) ** (k / (L - 1))) for k in range(L)]


class _Pairs:
    """Closest donor points of one ``V`` (queried once, re-thresholded per stiffness level).

    ``rim`` (a :class:`~femtools.geometry.boundary.BoundaryTest` of the donor): pairs whose
    closest point lies on the donor's boundary are always rejected, except for the model's own
    boundary vertices (``own_rim``), whose counterpart on a donor with the same rim or holes is
    that boundary.
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, query, options: LaplacianOptions, rim=None, own_rim=None):
        from ..geometry.surface import reject_pairs, vertex_normals

        self.V = V
        self.cp = query.closest_points(V)
        self.distance = self.cp.distance
        # the normal test does not depend on the threshold: done once, distances tested per level
        self.ok = np.asarray(reject_pairs(self.cp.distance, vertex_normals(V, F), self.cp.normal, max_distance_mm=None,
                                          max_normal_angle_deg=options.max_normal_angle_deg), dtype=bool)
        if rim is not None:
            on_rim = rim.on_boundary(self.cp.face, self.cp.bary)
            self.ok &= ~(on_rim if own_rim is None else on_rim & ~own_rim)

    def targets(self, max_distance_mm: float) -> tuple[np.ndarray, np.ndarray]:
        """``(targets (n, 3), kept (n,) bool)``: rejected vertices target their own position."""
        keep = self.ok & (self.distance <= max_distance_mm)
        return np.where(keep[:, None], self.cp.points, self.V), keep


def deform_nonrigid(
    V0: np.ndarray,
    F: np.ndarray,
    query,
    options: LaplacianOptions | None = None,
    *,
    deformer: LaplacianDeformer | None = None,
    landmarks: tuple | None = None,
    progress: Callable[..., None] | None = None,
) -> StepResult:
    """Step 3: deform ``V0`` onto the donor surface by Laplacian editing (Sorkine et al. 2004).

    Parameters
    ----------
    V0 : (n, 3) float64, mm
        The step-2 mesh, already in the donor's frame.
    F : (m, 3) int64
        Model triangles, CCW.
    query : femtools.geometry.surface.SurfaceQuery
        Closest-point queries on the donor surface (built once by the caller).
    options : LaplacianOptions or None
    deformer : LaplacianDeformer or None
        A solver already built for ``(V0, F)`` (its factorisations are reused; its landmark
        vertices and weight are used as built).
    landmarks : (model_idx (k,) int64, donor_points (k, 3) float64 mm) or None
        Landmark pairs, kept as soft constraints with ``options.landmark_weight``.
    progress : callable(done, total, label) or None
        Called after each correspondence update.

    Returns
    -------
    StepResult
        ``name="laplacian"``, ``V`` the deformed vertices, ``iterations`` the number of
        correspondence updates, ``converged`` when the loosest stiffness stopped on ``tol``,
        ``energy_history`` the objective (mm^2) after each update (its definition changes with
        the stiffness; ``stats["level_starts"]`` marks where each stiffness begins),
        ``per_vertex_distance_mm`` the distance of each vertex to the donor surface, and
        ``stats`` with :func:`distance_stats` plus pair counts, factorisations and seconds.

    Raises
    ------
    InputError
        When no vertex pair survives the rejection (no overlap with the donor).
    """
    options = options or LaplacianOptions()
    t0 = time.perf_counter()
    V0 = np.asarray(V0, dtype=np.float64)
    lm_points = None
    if landmarks is not None:
        lm_idx = np.asarray(landmarks[0], dtype=np.int64)
        lm_points = np.asarray(landmarks[1], dtype=np.float64)
        if lm_points.shape != (lm_idx.size, 3):
            raise InputError("landmarks", f"expected ({lm_idx.size}, 3) donor points, got {lm_points.shape}")
    if deformer is None:
        deformer = LaplacianDeformer(V0, F, boundary_weight=options.boundary_weight,
                                     landmarks=None if landmarks is None else lm_idx,
                                     landmark_weight=options.landmark_weight)
    elif deformer.V0.shape != V0.shape or not np.array_equal(deformer.V0, V0):
        raise InputError("deformer", "was built for another rest mesh than V0")
    F = deformer.F
    rim = None
    if options.reject_boundary:
        from ..geometry.boundary import BoundaryTest

        rim = BoundaryTest(query.F, query.n_vertices)

    def targets(pairs_, level_):
        T_, keep_ = pairs_.targets(thresholds[level_])
        return deformer.blend_landmarks(T_, lm_points), keep_
    t_setup = time.perf_counter() - t0
    V = V0.copy()
    history: list[float] = []
    data_history: list[float] = []
    level_starts: list[int] = []
    kept_counts: list[int] = []
    iterations = 0
    converged = False
    total = len(options.stiffness) * options.updates_per_stiffness
    pairs = _Pairs(V, F, query, options, rim, deformer.boundary)
    thresholds = distance_schedule(options, pairs.distance)
    T, keep = targets(pairs, 0)
    if not (keep & (deformer.pull_weights > 0)).any():
        raise InputError("donor", f"no model vertex pairs with the donor survive the rejection "
                                  f"({thresholds[0]:.3g} mm, {options.max_normal_angle_deg} deg): "
                                  "the meshes do not overlap")
    for level, s in enumerate(options.stiffness):
        level_starts.append(len(history))
        if level:
            T, keep = targets(pairs, level)
        prev = deformer.energy(s, V, T)[0]
        converged = False
        for _ in range(options.updates_per_stiffness):
            V = deformer.solve(s, T)
            iterations += 1
            pairs = _Pairs(V, F, query, options, rim, deformer.boundary)
            T, keep = targets(pairs, level)
            e, d = deformer.energy(s, V, T)
            history.append(e)
            data_history.append(d)
            kept_counts.append(int((keep & (deformer.pull_weights > 0)).sum()))
            if progress is not None:
                progress(iterations, total, f"stiffness {s:g}")
            if prev - e <= options.tol * max(prev, 1e-300):
                converged = True
                break
            prev = e
    d = np.array(pairs.distance)  # the last update queried the final V
    stats = {
        **distance_stats(d),
        "pairs_kept_last": kept_counts[-1] if kept_counts else 0,
        "pairs_kept_history": kept_counts,
        "data_energy_history": data_history,
        "level_starts": level_starts,
        "stiffness": list(options.stiffness),
        "max_distance_schedule_mm": thresholds,
        "constrained_vertices": int((deformer.weights > 0).sum()),
        "landmark_weight": deformer.landmark_weight,
        "landmarks": 0 if deformer.landmarks is None else int(deformer.landmarks.size),
        "reject_boundary": bool(options.reject_boundary),
        "boundary_vertices": int(deformer.boundary.sum()),
        "factorizations": deformer.factorizations,
        "seconds_setup": t_setup,
        "seconds": time.perf_counter() - t0,
    }
    return StepResult(V=V, iterations=iterations, converged=converged, energy_history=tuple(history),
                      per_vertex_distance_mm=d, stats=stats, name="laplacian")
