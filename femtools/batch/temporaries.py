"""Where a batch job is built before it is swapped in, and the clean-up of what killed ones left.

A job's folder ``OUT/jobs/<id>/`` is a stage output of its own (:mod:`.job`), and so is the
kind's output inside it (``femtools fit`` and ``track`` run the stage skeleton themselves). Given
the job's temporary folder as its output, the kind's skeleton made a temporary *of that
temporary* beside it, ``OUT/jobs/..<id>.femtools-tmp-<pid>-x.femtools-tmp-<pid>-y``: a name no
later run looks for (each run's temporary has a new name), so a SIGKILLed job left it for good,
``--force`` or not. The kind now writes into :func:`staging_dir`, ``OUT/.femtools-staging-<pid>/<id>``:
a folder of the worker process, at the depth of ``OUT/jobs/<id>`` (so the paths a kind records
relative to its output stay right), moved into the job's temporary when the kind returned.

:func:`remove_stale` removes, at the start of every batch, what processes that no longer run
left: staging folders, stop files (:func:`stop_file`), and the temporaries in ``OUT/jobs/``,
nested ones of earlier versions included. Like :func:`femtools.atomic.remove_stale_temporaries`
it goes by the pid in the name: what a live process (this one included) writes is kept.

Standard library only (imported by pool workers before numpy).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
from pathlib import Path

__all__ = ["STAGING_PREFIX", "STOP_PREFIX", "staging_dir", "stop_file", "pid_alive", "remove_stale"]

STAGING_PREFIX = ".femtools-staging-"
STOP_PREFIX = ".femtools-stop-"
#: The pid in a name femtools.atomic gives its temporaries (``.<name>.femtools-tmp-<pid>-<random>``);
#: tests/test_batch_temporaries.py makes real ones through femtools.atomic, so a renaming shows there.
_ATOMIC_PID = re.compile(r"\.femtools-tmp-(\d+)-")
_OWN_PID = re.compile(rf"^(?:{re.escape(STAGING_PREFIX)}|{re.escape(STOP_PREFIX)})(\d+)$")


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


def staging_dir(out_dir: str | os.PathLike, job_id: str) -> Path:
    """``OUT/.femtools-staging-<this pid>/<job_id>``: where this process's job kind writes."""
    return Path(out_dir) / f"{STAGING_PREFIX}{os.getpid()}" / job_id


def stop_file(out_dir: str | os.PathLike) -> Path:
    """``OUT/.femtools-stop-<this pid>``: while it exists, a job of this batch does not start
    (:func:`.job.run_job`); made when the batch is interrupted, for workers it cannot end."""
    return Path(out_dir) / f"{STOP_PREFIX}{os.getpid()}"


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def remove_stale(out_dir: str | os.PathLike, jobs_dir: str = "jobs") -> list[Path]:
    """Delete what dead processes left in a batch output (module docstring); returns the paths.

    A temporary in ``OUT/<jobs_dir>/`` goes when any pid in its name is dead: a temporary of a
    temporary is stale as soon as either writer is gone.
    """
    out, removed = Path(out_dir), []
    if not out.is_dir():
        return removed
    for p in out.iterdir():
        m = _OWN_PID.match(p.name)
        if m and not pid_alive(int(m.group(1))):
            _remove(p)
            removed.append(p)
    jobs = out / jobs_dir
    if jobs.is_dir():
        for p in jobs.iterdir():
            pids = [int(x) for x in _ATOMIC_PID.findall(p.name)]
            if p.name.startswith(".") and pids and not all(pid_alive(x) for x in pids):
                _remove(p)
                removed.append(p)
    return removed
