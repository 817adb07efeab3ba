"""Robust losses, as ``scipy.optimize.least_squares`` defines them, and their names (declared once).

A loss acts on ``z = (r / scale)^2``; the cost of a residual is ``1/2 scale^2 rho(z)`` and its
IRLS weight ``rho'(z)`` (1 for the plain least-squares loss and for ``huber`` inliers).
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

__all__ = ["Loss", "LOSSES", "robust_rho", "irls_weights"]

#: the robust-loss names every option and solver accepts (scipy's ``least_squares`` names)
Loss = Literal["linear", "huber", "soft_l1", "cauchy", "arctan"]
LOSSES: tuple[str, ...] = get_args(Loss)


def robust_rho(z: np.ndarray, loss: str) -> tuple[np.ndarray, np.ndarray]:
    """``rho(z)`` and ``rho'(z)`` of a scipy ``least_squares`` loss at ``z = (r / scale)^2``."""
    z = np.asarray(z, dtype=np.float64)
    if loss == "linear":
        return z, np.ones_like(z)
    if loss == "huber":
        big = z > 1.0
        sq = np.sqrt(np.where(big, z, 1.0))
        return np.where(big, 2.0 * sq - 1.0, z), np.where(big, 1.0 / sq, 1.0)
    if loss == "soft_l1":
        s = np.sqrt(1.0 + z)
        return 2.0 * (s - 1.0), 1.0 / s
    if loss == "cauchy":
        return np.log1p(z), 1.0 / (1.0 + z)
    if loss == "arctan":
        return np.arctan(z), 1.0 / (1.0 + z * z)
    raise ValueError(f"unknown loss {loss!r}; expected one of {LOSSES}")


def irls_weights(r: np.ndarray, loss: str = "huber", scale: float = 1.0) -> np.ndarray:
    """IRLS weights ``rho'((r / scale)^2)`` of a robust loss (1 for inliers of ``huber``)."""
    return robust_rho((np.asarray(r, dtype=np.float64) / scale) ** 2, loss)[1]
