"""Progress reporting shared by the stages: ``progress(done, total, label)`` callables."""

from __future__ import annotations

import time
from typing import Callable

Progress = Callable[..., None]


def step_timer(seconds: dict, total: int, progress: Progress | None) -> Callable[[int, str, float], float]:
    """A ``step(k, label, t_start) -> now`` function for a stage of ``total`` steps.

    Each call records ``seconds[label]`` (wall time since ``t_start``, rounded to ms), reports
    ``progress(k, total, label)`` when a callback is given, and returns the current time to
    start the next step from.
    """

    def step(k: int, label: str, t: float) -> float:
        now = time.perf_counter()
        seconds[label] = round(now - t, 3)
        if progress is not None:
            progress(k, total, label)
        return time.perf_counter()

    return step
