"""The focal length as an unknown of a colour-only fit (``FitOptions.estimate_focal``).

Without depth, a face's image fixes its pose, shape and the camera's focal length only together:
a longer focal seen from farther away gives nearly the same image, and only the perspective
differences between the near and far parts of the face (strongest on a turned face) tell them
apart. With depth the distance is measured, the depth camera's intrinsics are calibrated and the
focal is fixed.

Parameterisation
----------------
One more unknown, ``s = log(f / f0)``, after ``x = (pose, alpha, beta)`` (:mod:`.params`), with
``f0`` the frame's own (or default) focal: ``fx = fx0 e^s``, ``fy = fy0 e^s`` (one scale, the
aspect kept), the principal point fixed. The logarithm keeps the step well scaled whatever the
focal (a 10 % change is 0.1, as a 0.1 rad turn). With ``u = fx X / Z + cx``,

    du/ds = fx X / Z = u - cx,    dv/ds = v - cy,

so a contour landmark's point-to-line residual ``n . (u - u_obs)`` has ``n . (u - c)``
(:class:`FocalProblem`; tested against finite differences).

Uncertainty and the fall-back
-----------------------------
The objective's Gauss-Newton matrix ``H = J^T W J`` (residuals whitened by their sigmas, the
priors included) is the inverse covariance of the unknowns at the solution: the standard
deviation of ``s`` (about the relative one of ``f``) is ``sqrt((H^-1)_ss)``, marginalised over
the pose, identity and expression. Above ``focal_max_rel_std`` (or an estimate outside
``[f0 / 4, 4 f0]``) the images do not fix the focal, and :func:`estimate_focal` falls back to
``f0``; the fit is then the fit without the option.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..geometry.camera import Camera
from ..geometry.rotations import retract_rotvec
from ..solvers.lm import NormalEquations, ResidualBlock, normal_equations

__all__ = ["FocalProblem", "FocalEstimate", "focal_camera", "focal_std", "estimate_focal"]

#: an estimate beyond this factor of the starting focal is not trusted (the fit ran off along the
#: focal-distance valley rather than finding a minimum)
MAX_FACTOR = 4.0


def focal_camera(camera: Camera, s: float) -> Camera:
    """``camera`` with both focal lengths times ``e^s`` (principal point and size kept)."""
    k = float(np.exp(s))
    return Camera(fx=camera.fx * k, fy=camera.fy * k, cx=camera.cx, cy=camera.cy, width=camera.width,
                  height=camera.height)


class FocalProblem:
    """A :class:`~.energies.FrameProblem` with one more unknown, ``s = log(f / f0)``, last in ``x``.

    Parameters
    ----------
    inner : FrameProblem
        The problem at the starting camera ``f0`` (its ``camera``); its camera is replaced by
        the one of each evaluated ``s`` (the problem is this class's own).

    Notes
    -----
    The evaluation goes through the inner problem's residual blocks (:meth:`FrameProblem.blocks`)
    rather than its fused landmark path: this fit runs once per frame, on the first level.
    """

    def __init__(self, inner):
        self.inner, self.camera0 = inner, inner.camera
        self.n_params = inner.n_params + 1
        self.terms, self.cost_atol = inner.terms, inner.cost_atol
        self._s = None

    def _at(self, x: np.ndarray) -> np.ndarray:
        """Set the inner camera to ``x``'s focal; the inner problem's unknowns."""
        s = float(x[-1])
        if s != self._s:
            self.inner.camera = focal_camera(self.camera0, s)
            self.inner._last_eval = None  # its cache is keyed by its own x, not the focal
            self._s = s
        return x[:-1]

    def retract(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        return retract_rotvec(x, dx)

    def unpack(self, x):
        return self.inner.unpack(x[:-1])

    def blocks(self, x: np.ndarray, jacobian: bool = True) -> list[ResidualBlock]:
        """The inner blocks at ``x`` with the focal column appended (Jacobians in the increment)."""
        xi = self._at(x)
        out = self.inner.blocks(xi, jacobian)
        if not jacobian:
            return out
        p, cam = self.inner, self.inner.camera
        X = p.posed(xi)
        c = np.array([cam.cx, cam.cy])
        col = {}
        if p.uv.size:
            col["landmarks"] = (cam.projection(X[p.i_lm])[0] - c).ravel()
        if len(p.uv_c):
            col["contours"] = np.einsum("mi,mi->m", p.n_c, cam.projection(X[p.i_c])[0] - c)
        new = []
        for b in out:
            if b.cols is None:
                f = col.get(b.name, np.zeros(b.r.size))
                b = replace(b, J=np.hstack([b.J, f[:, None]]))
            new.append(b)
        return new

    def __call__(self, x: np.ndarray, jacobian: bool = True) -> NormalEquations:
        return normal_equations(self.blocks(x, jacobian), self.n_params)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Every residual whitened (:meth:`FrameProblem.residuals`) at ``x``'s focal."""
        return self.inner.residuals(self._at(x))

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d residuals / d x`` ``(m, p + 1)`` in the absolute parameters (the rotation vector)."""
        from .energies import whitened_jacobian

        return whitened_jacobian(self.blocks(x, jacobian=True), self.n_params, x[:3])

    def block_rms(self, x: np.ndarray) -> dict:
        return self.inner.block_rms(self._at(x))

    def posed(self, x: np.ndarray) -> np.ndarray:
        return self.inner.posed(x[:-1])


def focal_std(problem: FocalProblem, x: np.ndarray) -> float:
    """The standard deviation of ``s = log f`` at ``x``: ``sqrt((H^-1)_ss)`` of the Gauss-Newton
    matrix (module docstring); inf when ``H`` is singular."""
    H = problem(x, True).H
    try:
        e = np.zeros(len(H))
        e[-1] = 1.0
        v = float(np.linalg.solve(H, e)[-1])
    except np.linalg.LinAlgError:
        return float("inf")
    return float(np.sqrt(v)) if np.isfinite(v) and v > 0 else float("inf")


@dataclass(frozen=True, eq=False)
class FocalEstimate:
    """The focal length a colour-only fit estimated, and whether the fit used it.

    Attributes
    ----------
    start_px : float
        The frame's own (or default) ``fx`` of the full-size image, px: the start, and the
        fall-back.
    estimate_px : float
        The estimated ``fx`` of the full-size image, px (``fy`` scaled by the same factor); NaN
        when not estimated (a frame with depth).
    std_log : float
        Standard deviation of ``log f`` at the solution (about the relative standard deviation
        of ``f``); inf when the images do not fix it at all.
    used : bool
        The fit ran in the estimated camera; False: it fell back to ``start_px``.
    note : str
        Why not used, in words (empty when used).
    """

    start_px: float
    estimate_px: float
    std_log: float
    used: bool
    note: str = ""

    @property
    def focal_px(self) -> float:
        """The ``fx`` the fit ran with, px."""
        return self.estimate_px if self.used else self.start_px

    def summary(self) -> dict:
        return {"used": self.used, "focal_px": round(self.focal_px, 3), "start_px": round(self.start_px, 3),
                "estimate_px": round(self.estimate_px, 3) if np.isfinite(self.estimate_px) else None,
                "rel_std": round(self.std_log, 5) if np.isfinite(self.std_log) else None}


def estimate_focal(level, image, options, *, max_rel_std: float, full_camera: Camera):
    """Stage 1 with the focal unknown on one level's image; the estimate and whether to use it.

    Parameters
    ----------
    level : FitLevel
        The first level of the schedule.
    image : Frame
        The frame at that level's image scale, without depth.
    options : LandmarksDepthOptions
        Stage 1's options at that level.
    max_rel_std : float
        Above this standard deviation of ``log f`` the estimate is not used.
    full_camera : Camera
        The full-size frame's colour camera (``start_px`` and ``estimate_px`` are its ``fx``).

    Returns
    -------
    FocalEstimate
    """
    from .landmarks_depth import fit_landmarks_depth

    st = fit_landmarks_depth(level.model, image, level.semantics, options, estimate_focal=True)
    s, std = st.focal
    f0 = full_camera.fx
    est = f0 * float(np.exp(s)) if np.isfinite(s) else float("nan")
    note = ""
    if not np.isfinite(est) or not 1.0 / MAX_FACTOR <= est / f0 <= MAX_FACTOR:
        note = f"the estimate ({est:.0f} px) left [{f0 / MAX_FACTOR:.0f}, {f0 * MAX_FACTOR:.0f}] px"
    elif not std <= max_rel_std:
        note = f"its relative standard deviation {std:.3g} exceeds focal_max_rel_std {max_rel_std:g}"
    return FocalEstimate(start_px=float(f0), estimate_px=est, std_log=float(std), used=not note, note=note)
