"""Identity and albedo from K keyframes jointly (the paper's future work, III-B: "using multiple
frames for the identity and texture reconstruction").

Unknowns: one ``alpha`` shared by the keyframes, and a pose and ``beta`` per keyframe. Each
keyframe's terms are the one-frame fit's (:class:`femtools.fitting.energies.FrameProblem`:
landmarks, point-to-plane depth with its robust loss, the expression prior), with the identity
prior counted once for the shared ``alpha``. The Gauss-Newton matrix is block-arrow shaped and
every Levenberg-Marquardt step is solved by the Schur complement on ``alpha``
(:mod:`.schur`), not by one dense solve.

1. Start: each keyframe fitted alone (:func:`~femtools.fitting.landmarks_depth.fit_landmarks_depth`);
   ``alpha`` starts at the mean of their identities.
2. ``identity_rounds`` rounds (:func:`femtools.fitting.rounds.solve_rounds`, the joint solve its
   ``solve`` step): associate each keyframe's depth (the fit's projective association,
   :func:`~femtools.fitting.association.associate_depth`, at the final 3 mm gate; a keyframe without
   depth, a photo, picks its contour lines' silhouette vertices instead, so that it keeps its
   contour term), then at most ``identity_iterations`` joint LM steps.
3. Albedo: SH lighting per keyframe and one albedo shared by all, alternated as
   :func:`~femtools.fitting.appearance.fit_appearance` alternates them on one frame; the albedo
   solve sums the keyframes' normal equations (each keyframe's data term relative to its own
   colour power, so a brighter keyframe does not dominate) plus the prior.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import InputError
from .identity import Identity
from .schur import BlockArrow, schur_linear_solve

__all__ = ["fit_identity_keyframes", "select_keyframes"]


def select_keyframes(n_frames: int, k: int) -> list[int]:
    """``k`` positions spread evenly over ``n_frames`` (first and last included)."""
    if n_frames < 1:
        raise InputError("sequence", "has no frames")
    return sorted(set(np.linspace(0, n_frames - 1, max(1, min(k, n_frames))).round().astype(int).tolist()))


class _Keyframe:
    """One keyframe's data, state (pose and ``beta``) and its stage-1 problem at the current association."""

    def __init__(self, level, frame, fit, terms):
        from ..fitting.association import DepthMap
        from ..fitting.contours import with_contour_mode
        from ..fitting.init import inner_landmarks
        from ..geometry.raycast import Renderer

        terms = with_contour_mode(terms, frame)  # the frame's kind of jaw points (contour_mode auto)
        self.level, self.frame, self.terms = level, frame, terms
        self.L = inner_landmarks(frame)
        self.has_depth = bool(np.isfinite(frame.depth).any())
        self.dmap = DepthMap.from_frame(frame) if self.has_depth else None
        self.renderer = Renderer(self.dmap.camera, level.model.faces) if self.has_depth else None
        self.R, self.t, self.beta = np.array(fit.R), np.array(fit.t), np.array(fit.beta)
        self.problem = None
        # a keyframe without depth (a photo) has only its landmarks: its contour points keep the term
        # of its own fit, picked anew each round (back-face visibility, as that fit's); with depth, none
        self.U = self.selector = self.fixed = None
        if not self.has_depth and terms.use_contours and fit.contour_vertices is not None:
            from ..fitting.contours import contour_landmarks
            from ..fitting.core_rows import contour_selector

            self.U, self.selector = contour_landmarks(frame), contour_selector(level.model, level.semantics)
            if terms.contour_mode == "fixed":
                self.selector = None  # fixed jaw vertices: its own fit's, the same at every alpha
                self.fixed = np.array(fit.contour_vertices)

    def associate(self, alpha, gate_mm: float):
        """The keyframe's depth pairs at ``alpha`` and its own pose and ``beta`` (:func:`~femtools.fitting.association.associate_depth`),
        None without depth."""
        from ..fitting.association import associate_depth

        if not self.has_depth:
            return None
        m = self.level.model
        return associate_depth(self.dmap, self.renderer, m, m.synthesize(alpha, self.beta), self.R, self.t,
                               self.terms, gate_mm)

    def pick(self, alpha):
        """The silhouette vertex of each contour line at ``alpha`` and the keyframe's own pose and
        ``beta`` (None without a contour term)."""
        if self.fixed is not None:
            return self.fixed
        if self.selector is None:
            return None
        return self.selector.select(alpha, self.beta, self.R, self.t, visibility="backface")

    def set_problem(self, pairs, terms_no_id, picks=None):
        """The keyframe's :class:`~femtools.fitting.energies.FrameProblem` at ``pairs`` (None: no depth
        term) and contour ``picks`` (None: no contour term)."""
        from ..fitting.association import subsample_pairs
        from ..fitting.energies import FrameProblem

        used, wd = (None, 1.0) if pairs is None else subsample_pairs(pairs, self.terms.depth_max_pairs)
        if terms_no_id.contour_mode != self.terms.contour_mode:
            from dataclasses import replace

            terms_no_id = replace(terms_no_id, contour_mode=self.terms.contour_mode)
        self.problem = FrameProblem(self.level.model, self.frame.color_camera, self.level.semantics.landmarks, self.L,
                                    used, terms_no_id, depth_weight=wd, contour_vertices=picks,
                                    contour_landmarks=None if picks is None else self.U)

    def x(self, alpha):
        from ..fitting.params import pack

        return pack(self.R, self.t, alpha, self.beta)

    def set(self, x):
        from ..fitting.params import unpack

        R, t, _, beta = unpack(x, self.level.model)
        self.R, self.t, self.beta = R, np.array(t), np.array(beta)


class _Joint:
    """The keyframes' joint problem at their current associations, for the round loop
    (:func:`~femtools.fitting.rounds.solve_rounds`): each keyframe's own problem, the shared
    ``alpha``'s prior; ``schur_seconds`` sums the time of the Schur solves."""

    def __init__(self, kfs, model, lambda_id: float, terms_no_id):
        self.kfs, self.model, self.lambda_id, self.terms_no_id = kfs, model, float(lambda_id), terms_no_id
        self.schur_seconds = 0.0

    def associate(self, alpha, k: int, gate_mm: float):
        from ..fitting.rounds import Correspondences

        return Correspondences(frames=tuple(Correspondences(depth=kf.associate(alpha, gate_mm), contours=kf.pick(alpha))
                                            for kf in self.kfs))

    def problem(self, corr) -> "_Joint":
        for kf, c in zip(self.kfs, corr.frames):
            kf.set_problem(c.depth, self.terms_no_id, c.contours)
        return self


def _joint_solve(joint: _Joint, alpha, options):
    """One round's joint solve (:func:`_joint_lm`) as the round loop's ``solve`` step: the keyframes'
    states move with it, ``alpha`` is the loop's parameters.

    Returns
    -------
    LMResult
        The LM's own result over ``[x_1, ..., x_K, alpha]`` with ``x`` cut to ``alpha``.
    """
    from dataclasses import replace

    res, solve_s = _joint_lm(joint.kfs, alpha, joint.model, joint.lambda_id, options)
    joint.schur_seconds += solve_s
    return replace(res, x=res.x[len(res.x) - len(alpha):].copy())


def _system(kfs, z, model, lambda_id, jacobian: bool):
    """Normal equations of the joint fit at ``z = [x_1, ..., x_K, alpha]``, ``x_k = [phi, t, beta]``
    of keyframe ``k``: the cost (each block's summed over the keyframes) and, with ``jacobian``,
    the flat gradient and the :class:`BlockArrow` matrix."""
    from ..fitting.params import param_slices
    from ..solvers.lm import NormalEquations, normal_equations, prior_block

    sa, sb, p = param_slices(model)
    n_loc = 6 + (sb.stop - sb.start)
    loc = np.r_[0:6, sb.start:sb.stop]
    alpha = z[len(kfs) * n_loc:]
    prior = prior_block("prior_id", alpha, model.mu_alpha, model.sigma_alpha, lambda_id, None, jacobian=jacobian)
    cost, g_s, H_s = prior.contribution()
    costs = {"prior_id": cost}
    H, B, g = [], [], []
    Hs, gs = (np.array(H_s), np.array(g_s)) if jacobian else (None, None)
    for i, k in enumerate(kfs):
        xk = z[i * n_loc:(i + 1) * n_loc]
        ne = normal_equations(k.problem.blocks(np.concatenate([xk[:6], alpha, xk[6:]]), jacobian), p)
        cost += ne.cost
        for name, c in ne.block_costs.items():
            costs[name] = costs.get(name, 0.0) + c
        if jacobian:
            H.append(ne.H[np.ix_(loc, loc)])
            B.append(ne.H[np.ix_(loc, np.r_[sa.start:sa.stop])])
            g.append(ne.g[loc])
            Hs += ne.H[sa, sa]
            gs += ne.g[sa]
    if not jacobian:
        return NormalEquations(cost, None, None, costs)
    return NormalEquations(cost, np.concatenate(g + [gs]), BlockArrow(tuple(H), tuple(B), Hs), costs)


def _joint_lm(kfs, alpha, model, lambda_id, options):
    """Levenberg-Marquardt on (poses, betas, shared alpha), each step by the Schur complement.

    Parameters
    ----------
    options : LMOptions
        ``max_iter`` and ``ftol`` of the round; the damping starts at 1e-4 and the cost's rounding
        floor is the keyframes' own (below).

    Returns
    -------
    LMResult over ``[x_1, ..., x_K, alpha]``, and the seconds spent in the Schur solves; the
    keyframes' poses and betas are set to the result."""
    from dataclasses import replace

    from ..fitting.params import param_slices
    from ..geometry.rotations import retract_rotvec
    from ..solvers.lm import levenberg_marquardt

    sa, sb, _ = param_slices(model)
    n_loc = 6 + (sb.stop - sb.start)
    z0 = np.concatenate([np.r_[x[:6], x[sb]] for x in (k.x(alpha) for k in kfs)] + [alpha])
    starts = tuple(range(0, len(kfs) * n_loc, n_loc))  # each keyframe's rotation vector
    solve_s = 0.0

    def solve(normal, damping):
        nonlocal solve_s
        t0 = time.perf_counter()
        dx = schur_linear_solve(normal, damping)
        solve_s += time.perf_counter() - t0
        return dx

    # the keyframes' depth rows are float32 above FrameProblem's widen_below: their rounding
    # floors the joint cost as it floors each frame's
    atol = float(sum(k.problem.cost_atol for k in kfs))
    res = levenberg_marquardt(lambda z, jac: _system(kfs, z, model, lambda_id, jac), z0,
                              retract=lambda z, dz: retract_rotvec(z, dz, starts), linear_solve=solve,
                              options=replace(options, mu0=1e-4, cost_atol=atol))
    alpha = res.x[len(kfs) * n_loc:].copy()
    for i, k in enumerate(kfs):
        xk = res.x[i * n_loc:(i + 1) * n_loc]
        k.set(np.concatenate([xk[:6], alpha, xk[6:]]))
    return res, solve_s


def _joint_albedo(kfs, alpha, level, options):
    """Lighting per keyframe, one albedo for all, alternated (module docstring, step 3)."""
    from scipy.linalg import cho_factor, cho_solve

    from ..fitting.appearance_bounds import appearance_bounds
    from ..fitting.appearance_linear import albedo_vertices, bounded_solve_normal, fit_lighting
    from ..fitting.appearance_pixels import albedo_model_arrays
    from .identity import frame_samples

    o = options.appearance
    mean, basis, std = albedo_model_arrays(level.albedo)
    bounds = appearance_bounds(o, mean, basis, std, level.face_region)
    samples = [frame_samples(level, k.frame, k.R, k.t, alpha, k.beta, o) for k in kfs]
    locals_ = [s.local_basis(basis, std) for s in samples]
    M = basis.shape[1]
    c = np.zeros(M)
    light = [None] * len(kfs)
    for p in range(o.alternations):
        albedo = albedo_vertices(level.albedo, c)
        fits = [fit_lighting(s, o.order, albedo=albedo, loss=o.loss, robust_scale=o.robust_scale,
                             iterations=o.irls_iterations if p == 0 else o.step_irls_iterations, init=light[i],
                             bounds=bounds)
                for i, s in enumerate(samples)]
        light = [np.array(f.coeffs) for f in fits]
        H, g = o.prior_weight * np.eye(M), np.zeros(M)
        for s, B, f, lk in zip(samples, locals_, fits, light):
            off, A = s.albedo_design(lk, mean, B)
            w = np.repeat(s.weights * f.weights, 3)
            power = float(np.einsum("i,ij,ij->", s.weights, s.colors, s.colors))
            WA = A * w[:, None]
            H += WA.T @ A / power
            g += WA.T @ (s.colors - off).ravel() / power
        c_new = bounded_solve_normal(H, g, *bounds.albedo_rows()) if bounds is not None and bounds.has_albedo \
            else cho_solve(cho_factor(H), g)
        change = float(np.abs(c_new - c).max())
        c = c_new
        if change < 1e-4:
            break
    return c, light


def fit_identity_keyframes(level, frames, options) -> Identity:
    """Identity and albedo from several frames jointly (module docstring).

    Parameters
    ----------
    level : FitLevel
    frames : sequence of Frame
        The keyframes (each with at least 6 valid inner landmarks).
    options : TrackOptions
        ``identity_fit`` (the per-frame terms and the start), ``identity_rounds``,
        ``identity_iterations``, ``appearance``.

    Returns
    -------
    Identity
        ``method="keyframes"``; ``info`` has the joint cost history, the LM steps and the time
        spent in the Schur solves.
    """
    from dataclasses import replace

    from ..fitting.landmarks_depth import fit_landmarks_depth
    from ..fitting.rounds import RoundsCriteria, solve_rounds
    from ..solvers.lm import LMOptions

    t0 = time.perf_counter()
    frames = list(frames)
    if not frames:
        raise InputError("keyframes", "no keyframes to fit")
    model, o = level.model, options.identity_fit
    starts = [fit_landmarks_depth(model, fr, level.semantics, o) for fr in frames]
    kfs = [_Keyframe(level, fr, s, o.terms) for fr, s in zip(frames, starts)]
    # the identity prior once, on the shared alpha
    joint = _Joint(kfs, model, o.terms.lambda_id, replace(o.terms, lambda_id=0.0))
    # identity_rounds rounds, each at the final gate: the keyframes start from their own fits
    res = solve_rounds(joint.associate, joint.problem, np.mean([s.alpha for s in starts], axis=0),
                       lm=LMOptions(max_iter=options.identity_iterations, ftol=1e-7), solve=_joint_solve,
                       criteria=RoundsCriteria(max_rounds=options.identity_rounds,
                                               final_gate_mm=o.terms.depth_max_distance_mm))
    alpha = res.x
    coeffs, light = (None, [None] * len(kfs))
    if level.albedo is not None:
        coeffs, light = _joint_albedo(kfs, alpha, level, options)
    info = {"keyframes": len(kfs), "lm_steps": res.iterations, "cost_start": float(sum(res.energy_history[0].values())),
            "cost_end": float(sum(res.energy_history[-1].values())), "schur_solve_ms": round(joint.schur_seconds * 1e3, 2),
            "rounds": res.rounds, "reason": res.reason, "converged": bool(res.lm is not None and res.lm.converged),
            "start_landmark_rms_px": [s.landmark_rms_px for s in starts]}
    return Identity(alpha=np.array(alpha), albedo_coeffs=coeffs, method="keyframes",
                    frames=tuple(int(fr.index) for fr in frames), R=tuple(k.R for k in kfs), t=tuple(k.t for k in kfs),
                    beta=tuple(k.beta for k in kfs), sh=tuple(light), seconds=time.perf_counter() - t0, info=info)
