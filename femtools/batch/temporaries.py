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
it goes by the pids in the name (:mod:`femtools.writers`): what a live process (this one
included) writes is kept.

Standard library only (imported by pool workers before numpy).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
from pathlib import Path

from ..writers import pid_alive, stale

__all__ = ["STAGING_PREFIX", "STOP_PREFIX", "staging_dir", "stop_file", "remove_stale"]

STAGING_PREFIX = ".femtools-staging-"
STOP_PREFIX = ".femtools-stop-"
_OWN_PID = re.compile(rf"^(?:{re.escape(STAGING_PREFIX)}|{re.escape(STOP_PREFIX)})(\d+)$")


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
            if stale(p.name):
                _remove(p)
                removed.append(p)
    return removed
