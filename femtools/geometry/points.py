"""The one validator of point sets ``(k, 3)``: query points, landmark positions, target vertices."""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["validate_points", "cross"]


def validate_points(P, *, name: str = "points", n: int | None = None, allow_empty: bool = True) -> np.ndarray:
    """``P`` as ``(k, 3) float64``, checked.

    Parameters
    ----------
    P : array-like, (k, 3), mm
    name : str
        Names the array (or its file) in the error.
    n : int, optional
        Required row count ``k``.
    allow_empty : bool
        Whether ``k = 0`` is acceptable.

    Raises
    ------
    InputError
        Wrong shape, wrong count, empty when not allowed, non-numeric, NaN or infinite values.
    """
    try:
        a = np.asarray(P, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(name, "points are not numeric") from None
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(name, f"expected (k, 3) points, got shape {a.shape}")
    if n is not None and len(a) != n:
        raise InputError(name, f"expected ({n}, 3) points, got {len(a)}")
    if not allow_empty and len(a) == 0:
        raise InputError(name, "no points")
    if not np.isfinite(a).all():
        bad = int((~np.isfinite(a)).any(axis=1).sum())
        raise InputError(name, f"{bad} point(s) hold NaN or infinite values")
    return a


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis (broadcast), by components: ``np.cross`` moves the axis and
    checks shapes on every call, which made it slower on the small arrays of one frame (timed in
    the tracker and the photometric Jacobian: BENCHMARKS.md, "one-off measurements")."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)
