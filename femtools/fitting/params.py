"""The layout of the fit's unknown vector ``x = [phi (3), t (3, mm), alpha (K_id), beta (K_exp)]``
(:func:`pack`, :func:`unpack`, :func:`param_slices`).

``phi`` is a rotation vector; LM steps the rotation on the left, ``R <- expm([w]x) R``
(:mod:`femtools.geometry.rotations`).
"""

from __future__ import annotations

import numpy as np

from ..geometry.rotations import matrix_rotvec, rotvec_matrix

__all__ = ["POSE", "param_slices", "pack", "unpack"]

#: columns of the pose in ``x``: rotation vector (3), translation (3, mm)
POSE = slice(0, 6)


def param_slices(model) -> tuple[slice, slice, int]:
    """``(alpha columns, beta columns, number of parameters)`` of ``x`` for ``model``."""
    K1, K2 = model.id_dims, model.exp_dims
    return slice(6, 6 + K1), slice(6 + K1, 6 + K1 + K2), 6 + K1 + K2


def pack(R, t, alpha, beta) -> np.ndarray:
    """``x`` of a pose and weights."""
    return np.concatenate([matrix_rotvec(R), np.asarray(t, float).ravel(), np.asarray(alpha, float).ravel(),
                           np.asarray(beta, float).ravel()])


def unpack(x: np.ndarray, model):
    """``R (3, 3), t (3,), alpha, beta`` of ``x``."""
    sa, sb, _ = param_slices(model)
    return rotvec_matrix(x[:3]), x[3:6], x[sa], x[sb]
