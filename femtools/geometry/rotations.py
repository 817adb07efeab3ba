"""Rotations: rotation vectors and matrices, the left update ``R <- expm([w]x) R``, and the pose
Jacobians every fit uses (one path for the fit, the tracker, the rigid start and the projection).

``phi`` is a rotation vector (radians); LM steps a rotation on the left, ``R <- expm([w]x) R``,
and every solver applies that step by :func:`retract_rotvec` (the quaternion product of
:func:`compose_rotvec`, in scalar arithmetic); :func:`so3_left_jacobian` maps an increment to
the absolute ``phi``. Pose: ``R <- expm([w]x) R, t <- t + dt``; the Jacobian of
``R v + t`` in ``(w, dt)`` is ``[-[R v]x, I]`` (:func:`pose_jacobian`); for ``R^T (y - t)`` it is
``R^T [[y - t]x, -I]`` (:func:`inverse_pose_jacobian`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["skew", "rotvec_matrix", "matrix_rotvec", "compose_rotvec", "retract_rotvec", "so3_left_jacobian",
           "pose_jacobian", "inverse_pose_jacobian"]


def skew(v: np.ndarray) -> np.ndarray:
    """``[v]x`` with ``[v]x y = v x y``; ``(..., 3) -> (..., 3, 3)``."""
    v = np.asarray(v, dtype=np.float64)
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return K


def pose_jacobian(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Jacobian of ``R v + t`` in ``(w, dt)`` under ``R <- expm([w]x) R, t <- t + dt``.

    Parameters
    ----------
    R : (3, 3) float
    v : (k, 3) float, mm

    Returns
    -------
    (k, 3, 6) float64
        ``[-[R v]x, I]`` per point.
    """
    Rv = np.asarray(v, dtype=np.float64) @ np.asarray(R, dtype=np.float64).T
    J = np.zeros((len(Rv), 3, 6))
    J[:, :, :3] = -skew(Rv)
    J[:, :, 3:] = np.eye(3)
    return J


def inverse_pose_jacobian(R: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Jacobian of ``R^T (y - t)`` (data into the model frame) in ``(w, dt)``, same update.

    Parameters
    ----------
    R : (3, 3) float
    t : (3,) float, mm
    y : (k, 3) float, mm

    Returns
    -------
    (k, 3, 6) float64
        ``R^T [[y - t]x, -I]`` per point.
    """
    R = np.asarray(R, dtype=np.float64)
    u = np.asarray(y, dtype=np.float64) - np.asarray(t, dtype=np.float64)
    J = np.empty((len(u), 3, 6))
    J[:, :, :3] = np.einsum("kj,ikl->ijl", R, skew(u))
    J[:, :, 3:] = -R.T
    return J


def matrix_rotvec(R) -> np.ndarray:
    """The rotation vector of a rotation matrix (angle in [0, pi]), by the quaternion of its largest
    component (Shepperd's method, as scipy's ``Rotation.from_matrix(R).as_rotvec()`` for a rotation,
    in scalar arithmetic, without the set-up of scipy's object for one rotation: BENCHMARKS.md,
    "one-off measurements")."""
    M = np.asarray(R, dtype=np.float64).tolist()
    tr = M[0][0] + M[1][1] + M[2][2]
    i = max(range(3), key=lambda k: M[k][k])
    if tr >= M[i][i]:
        w = 0.5 * math.sqrt(max(1.0 + tr, 0.0))
        v = [(M[2][1] - M[1][2]) / (4 * w), (M[0][2] - M[2][0]) / (4 * w), (M[1][0] - M[0][1]) / (4 * w)]
    else:  # the largest of x, y, z: i, then j, k cyclically
        j, k = (i + 1) % 3, (i + 2) % 3
        v = [0.0, 0.0, 0.0]
        v[i] = 0.5 * math.sqrt(max(1.0 + M[i][i] - M[j][j] - M[k][k], 0.0))
        v[j], v[k] = (M[j][i] + M[i][j]) / (4 * v[i]), (M[k][i] + M[i][k]) / (4 * v[i])
        w = (M[k][j] - M[j][k]) / (4 * v[i])
    if w < 0:
        v, w = [-c for c in v], -w
    n = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    s = 2.0 * math.atan2(n, w) / n if n > 1e-12 else 2.0 / w
    return np.array([s * v[0], s * v[1], s * v[2]])


def rotvec_matrix(phi: np.ndarray) -> np.ndarray:
    """``expm([phi]x)`` by Rodrigues' formula, ``(3, 3)`` (scipy's ``Rotation.from_rotvec`` to
    rounding, in scalar arithmetic: scipy's call on one rotation would be a sizeable part of an LM
    evaluation of a landmark fit, BENCHMARKS.md, "one-off measurements")."""
    x, y, z = (float(v) for v in phi)
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:  # series: I + K + K^2 / 2
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    # I + a K + b K^2, K = [phi]x, K^2 = phi phi^T - th2 I
    return np.array([[1.0 + b * (x * x - th2), b * x * y - a * z, b * x * z + a * y],
                     [b * x * y + a * z, 1.0 + b * (y * y - th2), b * y * z - a * x],
                     [b * x * z - a * y, b * y * z + a * x, 1.0 + b * (z * z - th2)]])


def _quat(phi) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` of a rotation vector."""
    x, y, z = (float(v) for v in phi)
    th = math.sqrt(x * x + y * y + z * z)
    s = 0.5 - th * th / 48.0 if th < 1e-6 else math.sin(0.5 * th) / th  # sin(th/2) / th
    return s * x, s * y, s * z, math.cos(0.5 * th)


def compose_rotvec(w: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """The rotation vector of ``expm([w]x) expm([phi]x)`` (angle in [0, pi], as scipy's ``as_rotvec``)."""
    ax, ay, az, aw = _quat(w)
    bx, by, bz, bw = _quat(phi)
    vx = aw * bx + bw * ax + ay * bz - az * by
    vy = aw * by + bw * ay + az * bx - ax * bz
    vz = aw * bz + bw * az + ax * by - ay * bx
    q = aw * bw - (ax * bx + ay * by + az * bz)
    if q < 0:  # the same rotation with the angle in [0, pi]
        vx, vy, vz, q = -vx, -vy, -vz, -q
    n = math.sqrt(vx * vx + vy * vy + vz * vz)
    # 2 atan2(|v|, q) / |v|, with its limit 2 / q as |v| -> 0 (q -> 1)
    f = 2.0 * math.atan2(n, q) / n if n > 1e-12 else 2.0 / q
    return np.array([f * vx, f * vy, f * vz])


def retract_rotvec(x: np.ndarray, dx: np.ndarray, at=0) -> np.ndarray:
    """A Levenberg-Marquardt step on parameters holding rotation vectors: ``x + dx``, except that
    each rotation is stepped on the left, ``R <- expm([dw]x) R``.

    Parameters
    ----------
    x, dx : (p,) float64
        Parameters and step; ``dx[a:a + 3]`` is the increment ``dw`` (radians) of the rotation
        vector ``x[a:a + 3]``.
    at : int or sequence of int
        The start ``a`` of each rotation vector in ``x``.

    Returns
    -------
    (p,) float64
        A new array (the rotation vectors with angles in [0, pi], :func:`compose_rotvec`).
    """
    y = x + dx
    for a in ((at,) if isinstance(at, (int, np.integer)) else at):
        y[a:a + 3] = compose_rotvec(dx[a:a + 3], x[a:a + 3])
    return y


def so3_left_jacobian(phi: np.ndarray) -> np.ndarray:
    """``J_l(phi)`` with ``expm([phi + d]x) = expm([J_l d]x) expm([phi]x)`` to first order; ``(3, 3)``."""
    phi = np.asarray(phi, dtype=np.float64)
    th = float(np.linalg.norm(phi))
    K = skew(phi)
    if th < 1e-6:  # series: I + K/2 + K^2/6
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return np.eye(3) + (1.0 - np.cos(th)) / th ** 2 * K + (th - np.sin(th)) / th ** 3 * (K @ K)
