"""Ctrl-C and SIGTERM held back while the batch does something that must not be cut in two.

Two places: the start of a Dask ``LocalCluster`` (interrupted there, the half-built cluster was
left to Dask's finalizers, which printed its tracebacks twice, and ``batch.json`` still said
``running``) and the clean-up after an interrupt (a second Ctrl-C would cut it short). Inside
:func:`deferred_signals` such a signal is only noted; when the block ends, the handlers are put
back and the signal is raised again, so the caller's own handler (the CLI's: SIGTERM unwinds as
``SystemExit``; Python's: SIGINT as ``KeyboardInterrupt``) runs then, where the batch can
unwind cleanly.

Standard library only.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

__all__ = ["deferred_signals", "DEFERRED"]

DEFERRED = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def deferred_signals(signals: tuple = DEFERRED) -> Iterator[list]:
    """Note ``signals`` instead of acting on them for the duration of the block, then raise the
    first one noted again (module docstring). Yields the list of signal numbers noted.

    Outside the main thread (where Python cannot set handlers) the block runs unprotected.
    """
    noted: list = []
    if threading.current_thread() is not threading.main_thread():
        yield noted
        return
    previous = {}
    for s in signals:
        try:
            previous[s] = signal.signal(s, lambda signum, frame: noted.append(signum))
        except (ValueError, OSError):  # not settable here
            pass
    try:
        yield noted
    finally:
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)  # None: a handler set outside Python
        if noted:
            signal.raise_signal(noted[0])
