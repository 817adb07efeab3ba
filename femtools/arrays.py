"""Read-only arrays for the frozen result types (a frozen dataclass is only immutable if its
arrays are)."""

from __future__ import annotations

import numpy as np


def readonly_copy(a, dtype=None) -> np.ndarray:
    """A C-contiguous read-only copy of ``a`` (the caller's array is never touched)."""
    out = np.array(a, dtype=dtype, copy=True, order="C")
    out.setflags(write=False)
    return out


def readonly_view(a, dtype=None) -> np.ndarray:
    """``a`` as a read-only array without copying when no conversion is needed.

    A view is marked read-only, so the caller's own array keeps its flags.
    """
    arr = np.asarray(a, dtype=dtype)
    if arr.flags.writeable:
        arr = arr.view()
        arr.setflags(write=False)
    return arr
