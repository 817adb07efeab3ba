"""Who is writing: the names of atomic writers' temporaries and whether their process still runs.

:mod:`femtools.atomic` names a temporary ``.<name>.femtools-tmp-<pid>-<random>`` (a temporary of a
temporary, made by a stage run inside a batch job's, carries one pid per writer), so that a later
run can tell what a killed writer left (its process is gone) from what a live one is filling.
:mod:`femtools.atomic` and the batch's clean-up (:mod:`femtools.batch.temporaries`) both go by
these functions. Standard library only: pool workers import it before numpy.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

__all__ = ["TMP_MARK", "is_temporary", "temporary_pids", "pid_alive", "stale"]

#: what every temporary name holds, between the destination's name and the writer's pid
TMP_MARK = ".femtools-tmp-"
_PID = re.compile(rf"{re.escape(TMP_MARK)}(\d+)-")


def is_temporary(name: str) -> bool:
    """Whether ``name`` is an atomic writer's temporary (of a live or a killed writer)."""
    return name.startswith(".") and TMP_MARK in name


def temporary_pids(name: str) -> list[int]:
    """The writers' pids in a temporary's name (one per nesting level; empty for other names)."""
    return [int(x) for x in _PID.findall(name)] if is_temporary(name) else []


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a process of another user counts as running; a zombie, dead
    but not yet reaped by whoever inherited it, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # Linux: the state after the command name in /proc/<pid>/stat
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def stale(name: str) -> bool:
    """Whether ``name`` is a temporary left by a writer that no longer runs (any of its writers,
    for a temporary of a temporary)."""
    pids = temporary_pids(name)
    return bool(pids) and not all(pid_alive(p) for p in pids)
