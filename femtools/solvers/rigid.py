"""Similarity transforms and their closed-form least-squares fit (Kabsch / Umeyama 1991).

Used by every parametric registration step (paper II-B): the rigid part of eq. (4) at fixed
shape parameters is an orthogonal Procrustes problem with a closed-form solution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["RigidTransform", "umeyama"]


@dataclass(frozen=True, eq=False)
class RigidTransform:
    """A similarity ``x -> s R x + t`` (arrays stored read-only).

    Attributes
    ----------
    R : (3, 3) float64
        Rotation (``det R = +1``).
    t : (3,) float64, mm
        Translation.
    s : float
        Uniform scale (1.0 for a rigid transform).
    """

    R: np.ndarray
    t: np.ndarray
    s: float = 1.0

    def __post_init__(self):
        R = np.array(self.R, dtype=np.float64)
        t = np.array(self.t, dtype=np.float64).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,):
            raise InputError("transform", f"expected R (3, 3) and t (3,), got {R.shape} and {t.shape}")
        if not (np.isfinite(R).all() and np.isfinite(t).all() and np.isfinite(self.s)) or self.s <= 0:
            raise InputError("transform", "R, t must be finite and s a positive finite scale")
        R.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "s", float(self.s))

    @classmethod
    def identity(cls) -> "RigidTransform":
        """The identity transform."""
        return cls(np.eye(3), np.zeros(3), 1.0)

    def apply(self, P: np.ndarray) -> np.ndarray:
        """Transform points ``P (k, 3)`` (or one point ``(3,)``); returns a new float64 array."""
        P = np.asarray(P, dtype=np.float64)
        return self.s * (P @ self.R.T) + self.t

    def apply_vectors(self, N: np.ndarray) -> np.ndarray:
        """Rotate direction vectors ``N (k, 3)`` (normals: scale and translation do not apply)."""
        return np.asarray(N, dtype=np.float64) @ self.R.T

    def inverse(self) -> "RigidTransform":
        """The inverse ``y -> R^T (y - t) / s``."""
        Rt = self.R.T
        return RigidTransform(Rt, -(Rt @ self.t) / self.s, 1.0 / self.s)

    def compose(self, other: "RigidTransform") -> "RigidTransform":
        """``self o other``: apply ``other`` first, then ``self``."""
        return RigidTransform(self.R @ other.R, self.s * (self.R @ other.t) + self.t, self.s * other.s)

    def matrix(self) -> np.ndarray:
        """The ``(4, 4)`` homogeneous matrix."""
        M = np.eye(4)
        M[:3, :3] = self.s * self.R
        M[:3, 3] = self.t
        return M


def _check_points(P, name: str) -> np.ndarray:
    P = np.asarray(P, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(name, f"expected (k, 3) points, got shape {P.shape}")
    if not np.isfinite(P).all():
        raise InputError(name, "points hold NaN or infinite values")
    return P


def _spread(Pc: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Singular values of the weighted, centred point cloud (for the collinearity test)."""
    return np.linalg.svd(Pc * np.sqrt(w)[:, None], compute_uv=False)


def umeyama(src: np.ndarray, dst: np.ndarray, *, weights: np.ndarray | None = None,
            scale: bool = False) -> RigidTransform:
    """Least-squares similarity taking ``src`` onto ``dst`` (Umeyama 1991).

    Minimises ``sum_i w_i |s R src_i + t - dst_i|^2`` over rotations ``R`` (reflections are
    excluded by the sign fix of Kabsch/Umeyama), translations ``t`` and, when ``scale``, a
    uniform scale ``s > 0`` (else ``s = 1``).

    Parameters
    ----------
    src, dst : (k, 3) float, mm
        Corresponding points, ``k >= 3``, not all on one line.
    weights : (k,) float >= 0 or None
        Per-pair weights (at least 3 positive); uniform when None.
    scale : bool
        Estimate the uniform scale (for data in other units, e.g. a donor in metres).

    Returns
    -------
    RigidTransform

    Raises
    ------
    InputError
        Shapes differ, fewer than 3 (weighted) points, NaN, negative weights, or collinear /
        coincident points (the rotation is then not determined).
    """
    src = _check_points(src, "src")
    dst = _check_points(dst, "dst")
    if src.shape != dst.shape:
        raise InputError("src/dst", f"point counts differ: {src.shape[0]} vs {dst.shape[0]}")
    k = src.shape[0]
    if weights is None:
        w = np.ones(k)
    else:
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.shape != (k,) or not np.isfinite(w).all() or (w < 0).any():
            raise InputError("weights", f"expected ({k},) finite non-negative weights")
    if int((w > 0).sum()) < 3:
        raise InputError("src", f"need at least 3 (positively weighted) point pairs, got {int((w > 0).sum())}")
    W = w.sum()
    mu_s = w @ src / W
    mu_d = w @ dst / W
    Sc, Dc = src - mu_s, dst - mu_d
    for P, name in ((Sc, "src"), (Dc, "dst")):
        sv = _spread(P, w)
        if sv[0] <= 1e-12 * max(1.0, float(np.abs(P).max(initial=0.0))) or sv[1] <= 1e-9 * sv[0]:
            raise InputError(name, "points are coincident or collinear: the rotation is not determined")
    cov = (Dc * w[:, None]).T @ Sc / W  # (3, 3) cross-covariance, dst x src
    U, D, Vt = np.linalg.svd(cov)
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2] = -1.0  # the best orthogonal matrix is a reflection: flip the weakest axis
    R = (U * S) @ Vt
    s = 1.0
    if scale:
        var_s = float(w @ np.einsum("ij,ij->i", Sc, Sc) / W)
        s = float(D @ S / var_s)
        if not np.isfinite(s) or s <= 0:
            raise InputError("src/dst", "scale is not determined (degenerate configuration)")
    t = mu_d - s * (R @ mu_s)
    return RigidTransform(R, t, s)
