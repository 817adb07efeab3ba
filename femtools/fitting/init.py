"""Rigid start of the one-frame fit (paper III-A): the pose of the mean face from the landmarks.

- **With depth** (:func:`landmark_points_3d`, :func:`rigid_init`): each valid 2-D landmark is
  lifted to 3-D through the depth registered to the colour camera (the median of the valid depths
  in a small window around its pixel, so a hole or a noisy pixel does not spoil it), then the
  model's landmark vertices are aligned to these points by Umeyama's least squares
  (:func:`femtools.solvers.rigid.umeyama`), once more without the pairs farther than
  ``max(3 x median, 10 mm)`` (a landmark lifted onto the background).
- **Without depth** (:func:`pnp`): perspective-n-point by Levenberg-Marquardt on the
  reprojection error (:mod:`femtools.solvers.lm`), started facing the camera at the
  distance where the model's landmark spread has the image's (``z = f spread_mm / spread_px``),
  and also turned by +-40 degrees of yaw; the start with the lowest final cost wins. OpenCV's
  ``solvePnP`` would do the same but is not a dependency of femtools.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..conventions import MODEL_TO_CAMERA_FACING
from ..errors import InputError
from ..geometry.camera import Camera
from ..geometry.rotations import matrix_rotvec, retract_rotvec, rotvec_matrix, skew
from ..solvers.lm import LMOptions, ResidualBlock, levenberg_marquardt

__all__ = ["MIN_LANDMARKS", "RigidInit", "inner_landmarks", "landmark_points_3d", "pnp", "rigid_init"]

#: fewest valid inner landmarks a fit accepts (six 2-D points fix a pose with some redundancy)
MIN_LANDMARKS = 6


@dataclass(frozen=True, eq=False)
class RigidInit:
    """A rigid start: ``X_cam = R X_model + t``.

    Attributes
    ----------
    R : (3, 3) float64
    t : (3,) float64, mm
    method : str
        ``"depth_umeyama"`` or ``"pnp"``.
    n_points : int
        Landmarks used (after rejection).
    rms : float
        RMS residual: mm (3-D, Umeyama) or px (reprojection, PnP).
    seconds : float
    """

    R: np.ndarray
    t: np.ndarray
    method: str
    n_points: int
    rms: float
    seconds: float = 0.0


def inner_landmarks(frame) -> np.ndarray:
    """The frame's 49 inner landmarks ``(49, 2)`` px, NaN rows missing (schemes ``inner49_contour17``,
    ``ibug68``).

    Raises
    ------
    InputError
        The frame has no landmarks, or a scheme without the 49 inner points.
    """
    from ..rgbd.landmarks2d import ibug68_to_inner49_contour17

    if frame.landmarks is None:
        raise InputError(frame.source, "has no 2-D landmarks: give a landmark file or run the detector "
                                       "(pip install 'femtools[detect]')")
    if frame.landmark_scheme == "inner49_contour17":
        return np.array(frame.landmarks[:49], dtype=np.float64)
    if frame.landmark_scheme == "ibug68":
        return ibug68_to_inner49_contour17(frame.landmarks)[:49]
    raise InputError(frame.source, f"landmark scheme {frame.landmark_scheme} has no 49 inner landmarks; use "
                                   "inner49_contour17 or ibug68")


def landmark_points_3d(depth: np.ndarray, camera: Camera, uv: np.ndarray, *, radius_px: int | None = None) -> np.ndarray:
    """Lift 2-D points through a depth image of the same camera.

    Parameters
    ----------
    depth : (h, w) float64, mm
        Depth in ``camera`` (registered to colour), NaN missing.
    camera : Camera
    uv : (k, 2) float64, px
        NaN rows give NaN.
    radius_px : int or None
        Half-size of the median window; None: ``max(1, round(width / 320))`` (5x5 at 640x480).

    Returns
    -------
    (k, 3) float64, mm
        Camera-frame points, NaN where the window holds no measurement.
    """
    uv = np.asarray(uv, dtype=np.float64)
    h, w = camera.shape
    r = max(1, round(w / 320)) if radius_px is None else int(radius_px)
    z = np.full(len(uv), np.nan)
    ok = np.isfinite(uv).all(axis=1) & camera.inside(np.nan_to_num(uv, nan=-1e9))
    for i in np.flatnonzero(ok):
        c, rr = int(np.floor(uv[i, 0] + 0.5)), int(np.floor(uv[i, 1] + 0.5))
        win = depth[max(rr - r, 0): rr + r + 1, max(c - r, 0): c + r + 1]
        win = win[np.isfinite(win)]
        if win.size:
            z[i] = np.median(win)
    return camera.backproject(np.nan_to_num(uv), z)  # NaN z: NaN point


def _pnp_blocks(camera: Camera, M: np.ndarray, uv: np.ndarray):
    def fun(x, jacobian=True):
        RM = M @ rotvec_matrix(x[:3]).T
        X = RM + x[3:]
        proj, Jp = camera.projection(X, jacobian)
        r = (proj - uv).ravel()
        J = None
        if jacobian:
            J = np.concatenate([-Jp @ skew(RM), Jp], axis=2).reshape(-1, 6)
        return [ResidualBlock("landmarks", r, J)]
    return fun


def pnp(model_points: np.ndarray, uv: np.ndarray, camera: Camera, *, yaw_starts_deg=(0.0, -40.0, 40.0),
        max_iter: int = 30) -> tuple[np.ndarray, np.ndarray, float]:
    """Pose of known 3-D points from their 2-D projections (module docstring).

    Parameters
    ----------
    model_points : (k, 3) float64, mm
        Model-frame points (``k >= 4``, finite).
    uv : (k, 2) float64, px
        Their projections.
    camera : Camera
    yaw_starts_deg : sequence of float
        Yaw angles of the starts, about the model's vertical axis.
    max_iter : int

    Returns
    -------
    R : (3, 3) float64
    t : (3,) float64, mm
    rms_px : float
    """
    M = np.asarray(model_points, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    if len(M) < 4 or M.shape != (len(uv), 3) or not (np.isfinite(M).all() and np.isfinite(uv).all()):
        raise InputError("landmarks", f"PnP needs >= 4 finite point pairs, got {len(M)}")
    c_m, c_uv = M.mean(axis=0), uv.mean(axis=0)
    spread_mm = np.sqrt(np.mean(np.sum((M - c_m)[:, :2] ** 2, axis=1)))
    spread_px = np.sqrt(np.mean(np.sum((uv - c_uv) ** 2, axis=1)))
    z0 = 0.5 * (camera.fx + camera.fy) * spread_mm / max(spread_px, 1e-9)
    fun = _pnp_blocks(camera, M, uv)
    best = None
    for yaw in yaw_starts_deg:
        R0 = MODEL_TO_CAMERA_FACING @ rotvec_matrix([0.0, np.radians(yaw), 0.0])
        t0 = camera.backproject(c_uv, np.array(z0)) - R0 @ c_m
        x0 = np.concatenate([matrix_rotvec(R0), t0])
        res = levenberg_marquardt(fun, x0, retract=retract_rotvec, options=LMOptions(max_iter=max_iter, ftol=1e-12))
        if np.isfinite(res.cost) and (best is None or res.cost < best.cost):
            best = res
    if best is None:
        raise InputError("landmarks", "PnP did not converge from any start")
    return rotvec_matrix(best.x[:3]), best.x[3:].copy(), float(np.sqrt(2.0 * best.cost / uv.size))


def rigid_init(model, frame, semantics, *, use_depth: bool = True, alpha=None, beta=None,
               depth_color: np.ndarray | None = None) -> RigidInit:
    """The rigid start of a fit: Umeyama on depth-lifted landmarks, or PnP without depth.

    Parameters
    ----------
    model : BilinearModel
    frame : Frame
        With landmarks (:func:`inner_landmarks`).
    semantics : Semantics
        Of ``model``'s vertices (``.landmarks``: the 49 inner landmark vertices).
    use_depth : bool
        Lift the landmarks through the depth (falls back to PnP when fewer than
        :data:`MIN_LANDMARKS` get a depth).
    alpha, beta : (K_id,), (K_exp,) float or None
        Shape to align (default the prior means).
    depth_color : (h, w) float64 or None
        The depth registered to the colour camera, when the caller already has it.

    Returns
    -------
    RigidInit

    Raises
    ------
    InputError
        Fewer than :data:`MIN_LANDMARKS` valid inner landmarks.
    """
    from ..rgbd.frame import register_depth_to_color
    from ..solvers.rigid import umeyama

    t0 = time.perf_counter()
    L = inner_landmarks(frame)
    ok = np.isfinite(L).all(axis=1)
    if ok.sum() < MIN_LANDMARKS:
        raise InputError(frame.source, f"only {int(ok.sum())} of 49 inner landmarks are valid; a fit needs at least "
                                       f"{MIN_LANDMARKS} (is the face inside the image?)")
    a = model.mu_alpha if alpha is None else alpha
    b = model.mu_beta if beta is None else beta
    M = model.synthesize(a, b, vertices=np.asarray(semantics.landmarks, np.int64))
    cam = frame.color_camera
    if use_depth:
        D = register_depth_to_color(frame).depth if depth_color is None else depth_color
        P = landmark_points_3d(D, cam, L)
        good = ok & np.isfinite(P).all(axis=1)
        if good.sum() >= MIN_LANDMARKS:
            keep = good.copy()
            for _ in range(3):
                tr = umeyama(M[keep], P[keep])
                e = np.linalg.norm(tr.apply(M) - P, axis=1)
                new = good & (e <= max(3.0 * float(np.median(e[keep])), 10.0))
                if new.sum() < MIN_LANDMARKS or np.array_equal(new, keep):
                    break
                keep = new
            else:
                tr = umeyama(M[keep], P[keep])
                e = np.linalg.norm(tr.apply(M) - P, axis=1)
            rms = float(np.sqrt(np.mean(e[keep] ** 2)))
            return RigidInit(R=tr.R, t=tr.t, method="depth_umeyama", n_points=int(keep.sum()), rms=rms,
                             seconds=time.perf_counter() - t0)
    R, t, rms = pnp(M[ok], L[ok], cam)
    return RigidInit(R=R, t=t, method="pnp", n_points=int(ok.sum()), rms=rms, seconds=time.perf_counter() - t0)
