"""Distance statistics: the numbers every QA table and summary reports (paper Fig. 2 tables)."""

from __future__ import annotations

import numpy as np

__all__ = ["distance_stats"]


def distance_stats(d: np.ndarray) -> dict:
    """Summary of per-vertex distances, the table of the paper's Fig. 2.

    Parameters
    ----------
    d : (k,) float, mm
        Distances; NaN entries (vertices without a distance) are ignored.

    Returns
    -------
    dict
        ``mean, median, p95, max, rms`` (float, mm; NaN when there is no finite value) and
        ``n`` (int, number of finite distances used).
    """
    d = np.asarray(d, dtype=np.float64).ravel()
    d = d[np.isfinite(d)]
    if d.size == 0:
        nan = float("nan")
        return {"mean": nan, "median": nan, "p95": nan, "max": nan, "rms": nan, "n": 0}
    return {
        "mean": float(d.mean()),
        "median": float(np.median(d)),
        "p95": float(np.percentile(d, 95)),
        "max": float(d.max()),
        "rms": float(np.sqrt(np.mean(d * d))),
        "n": int(d.size),
    }
