"""A rich progress bar handed to library stages as a plain ``progress(done, total, label)``."""

from __future__ import annotations

import contextlib
import sys
from typing import Callable, Iterator


@contextlib.contextmanager
def progress_bar(description: str, *, enabled: bool = True) -> Iterator[Callable[..., None]]:
    """Yield ``update(done, total, label=None)``; draws a bar only on an interactive terminal."""
    if not enabled or not sys.stderr.isatty():
        yield lambda done, total, label=None: None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), transient=True) as prog:
        task = prog.add_task(description, total=None)

        def update(done: int, total: int, label: str | None = None) -> None:
            prog.update(task, completed=done, total=total,
                        description=description if label is None else f"{description}: {label}")

        yield update
