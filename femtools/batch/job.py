"""One batch job on a worker: the job's folder written through the stage skeleton, any error kept.

:func:`run_job` runs wherever the engine puts it (a Dask worker, a pool process, the calling
process). The job's folder ``OUT/jobs/<id>/`` is a :func:`femtools.stage.run_stage` output:
built in a temporary sibling, swapped in whole when the kind's function returned, with
``job.json`` (the marker: key and key parts, i.e. the femtools version, spec, options and the
fingerprints of the job's inputs and of the build; summary, timings, worker, batch options)
beside the function's artifacts. A job that raises leaves its earlier folder as it was, and its
traceback in ``OUT/errors/<id>.txt``; it never raises out of :func:`run_job`, so it cannot stop
the other jobs. The kind writes into a staging folder of its worker (:mod:`.temporaries`), not
into the job's temporary, whose own temporary would otherwise be a temporary of a temporary.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["JOB_JSON", "ERRORS_DIR", "JOBS_DIR", "JobTask", "JobRecord", "run_job", "error_record"]

JOB_JSON = "job.json"
JOBS_DIR = "jobs"
ERRORS_DIR = "errors"
STEPS = ("inputs", "run")


@dataclass(frozen=True)
class JobTask:
    """Everything a worker needs for one job (pickled to it; small).

    Attributes
    ----------
    job : Job
    kind : JobKind
    key : str
        The job's key (:mod:`.fingerprint`).
    key_parts : dict
    out_dir : str
        The batch's output folder (``jobs/<id>/`` and ``errors/`` inside).
    options : BatchOptions
        Recorded in the job's ``job.json``.
    stop : str
        A file whose existence means the batch was interrupted: the job then does not start
        (:func:`.temporaries.stop_file`; empty: none).
    """

    job: object
    kind: object
    key: str
    key_parts: dict
    out_dir: str
    options: object
    stop: str = ""

    @property
    def id(self) -> str:
        return self.job.id


@dataclass(frozen=True)
class JobRecord:
    """What became of one job (a row of ``batch.json`` and of the report).

    Attributes
    ----------
    id, kind : str
    status : str
        ``done`` (ran now), ``skipped`` (finished earlier with the same key), ``failed``, or
        ``pending`` (not started, or stopped, because the batch was interrupted).
    seconds : float or None
        Wall time of the job on its worker (of the earlier run, for a skipped job).
    worker : str or None
        Dask worker address or ``host:pid``.
    started : float or None
        Unix time the job started on its worker.
    summary : dict
        The kind's summary.
    error : dict or None
        ``{"type", "message", "traceback"}`` (the traceback file, relative to the batch output).
    blas_threads : dict or None
        Threads of the BLAS / OpenMP libraries the job ran with (``threadpoolctl``).
    reasons : tuple of str
        Why it ran (``first run``, ``option level: "2000" -> "4000"``, ...).
    steps : dict
        Seconds of the job's steps (``inputs``, ``run``, ``total``).
    """

    id: str
    kind: str
    status: str
    seconds: float | None = None
    worker: str | None = None
    started: float | None = None
    summary: dict = field(default_factory=dict)
    error: dict | None = None
    blas_threads: dict | None = None
    reasons: tuple = ()
    steps: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"id": self.id, "kind": self.kind, "status": self.status, "seconds": self.seconds,
                "worker": self.worker, "started": self.started, "blas_threads": self.blas_threads,
                "reasons": list(self.reasons), "steps": self.steps, "error": self.error, "summary": self.summary}


def _type_name(exc: BaseException) -> str:
    t = type(exc)
    return t.__qualname__ if t.__module__ == "builtins" else f"{t.__module__}.{t.__qualname__}"


def error_record(task: JobTask, exc: BaseException, tb_text: str | None = None) -> dict:
    """The error of a failed job; its traceback written to ``errors/<id>.txt`` (when writable)."""
    from ..atomic import write_text

    rel = f"{ERRORS_DIR}/{task.id}.txt"
    text = tb_text or "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    try:
        write_text(Path(task.out_dir) / rel, f"job {task.id} (kind {task.job.kind})\n\n{text}")
    except OSError:  # an unwritable output must not hide the job's own error
        rel = None
    return {"type": _type_name(exc), "message": str(exc), "traceback": rel}


def _summary_json(summary) -> dict:
    from ..atomic import json_default, json_ready

    if not isinstance(summary, dict):
        raise TypeError(f"a job function returns its summary as a dict, got {type(summary).__name__}")
    # strict JSON in job.json and batch.json (NaN as null); what JSON cannot hold fails the job here
    return json.loads(json.dumps(json_ready(summary), default=json_default, allow_nan=False))


def _run_kind(fn, build, task: JobTask, into: Path):
    """``fn`` run into a staging folder that is then moved to ``into`` (the job's temporary, empty);
    its summary. The staging folder is at the depth of ``OUT/jobs/<id>``, so paths the kind records
    relative to its output resolve the same from the job folder."""
    from .temporaries import staging_dir

    where = staging_dir(task.out_dir, task.id)
    if where.exists():  # a job of this process that was interrupted: nothing of it is wanted
        shutil.rmtree(where)
    where.mkdir(parents=True)
    try:
        summary = fn(build, task.job.spec(), where)
        os.replace(where, into)  # rename(2) replaces an empty folder
    finally:
        shutil.rmtree(where, ignore_errors=True)
        with contextlib.suppress(OSError):  # other jobs of this process may use it later
            where.parent.rmdir()
    return summary


def _run(build, task: JobTask, record: dict) -> dict:
    from ..errors import InputError
    from ..stage import run_stage
    from .options import BatchOptions

    job, kind = task.job, task.kind
    job_dir = Path(task.out_dir) / JOBS_DIR / job.id
    # no options.json of the batch's own: a kind that is a stage (fit, track) writes its own there,
    # and job.json holds the job's provenance (key parts: version, options, input and build fingerprints)
    with run_stage("batch", job_dir, task.options, BatchOptions, marker=JOB_JSON, what="batch job output",
                   steps=STEPS, write_provenance=False) as run:
        with run.step("inputs"):
            for name, p in job.paths.items():
                if not Path(p).exists():
                    raise InputError(p, f"does not exist (the {name!r} of job {job.id!r})")
            fn = kind.load()
        with run.step("run"):
            summary = _summary_json(_run_kind(fn, build, task, run.tmp))
        record.update(summary=summary, steps=dict(run.seconds))
        from ..atomic import write_json
        from ..provenance import options_dict

        write_json(run.tmp / JOB_JSON, {"id": job.id, "kind": job.kind, "key": task.key, "key_parts": task.key_parts,
                                        "spec": job.spec(), "summary": summary, "seconds": run.elapsed(),
                                        "steps": dict(run.seconds), "worker": record["worker"],
                                        "started": record["started"], "blas_threads": record["blas_threads"],
                                        "batch_options": options_dict(task.options)})
    return summary


def run_job(build, task: JobTask) -> JobRecord:
    """Run one job into ``OUT/jobs/<id>/`` (module docstring); never raises for the job's errors.

    Parameters
    ----------
    build : FitBuild or callable() -> FitBuild
        Shared by every job of the worker (scattered once), or the worker's loader of it (loaded
        once per process): a loader's error fails the job like the job's own.
    task : JobTask

    Returns
    -------
    JobRecord
        ``done`` with the summary, or ``failed`` with the error.
    """
    from .worker import blas_threads, worker_name

    if task.stop and os.path.exists(task.stop):  # interrupted while this job was queued
        return JobRecord(task.id, task.job.kind, "pending", reasons=("not started: the batch was interrupted",))
    t0 = time.perf_counter()
    record = {"worker": worker_name(), "started": round(time.time(), 3), "blas_threads": blas_threads()}
    # the old traceback of a job that failed earlier goes once the job ran through
    stale = Path(task.out_dir) / ERRORS_DIR / f"{task.id}.txt"
    try:
        if callable(build):
            build = build()
        summary = _run(build, task, record)
    except Exception as exc:
        return JobRecord(task.id, task.job.kind, "failed", seconds=round(time.perf_counter() - t0, 3),
                         error=error_record(task, exc), reasons=(), worker=record["worker"], started=record["started"],
                         blas_threads=record["blas_threads"])
    stale.unlink(missing_ok=True)
    return JobRecord(task.id, task.job.kind, "done", seconds=round(time.perf_counter() - t0, 3), summary=summary,
                     worker=record["worker"], started=record["started"], blas_threads=record["blas_threads"],
                     steps=record.get("steps", {}))
