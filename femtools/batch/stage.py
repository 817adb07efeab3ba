"""``femtools batch BUILD MANIFEST OUT``: many fit / track jobs on Dask (or a process pool).

Output::

    OUT/batch.json           every job: status, seconds, worker, BLAS threads, error, summary
    OUT/options.json         the batch options, the femtools version, manifest and build fingerprints
    OUT/report/index.html    the jobs, their timeline per worker, the failures with their tracebacks
    OUT/jobs/<id>/           one job's artifacts (a fit or track output) and job.json (its key)
    OUT/errors/<id>.txt      the traceback of a job that failed (removed when it later succeeds)

Each job folder is a stage output of its own (:mod:`.job`: written through
:func:`femtools.stage.run_stage`, swapped in whole when the job finished), not the batch folder
as a whole: a batch is resumable like ``femtools build``, whose stages are folders of their own
under one record. A rerun skips every job whose ``job.json`` holds the key the job has now
(:mod:`.fingerprint`) and says why the others run; an interrupted batch (Ctrl-C, a lost
cluster) keeps every job finished before it. ``batch.json`` is rewritten while jobs finish.

A job that fails is recorded with its error and the batch goes on; the stage raises only for
what concerns every job (an invalid manifest, an incomplete build, an unreachable scheduler).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

from .. import __version__
from ..atomic import check_replaceable, read_json, write_json
from ..errors import InputError
from ..fitting.build import BUILD_FOLDERS
from ..provenance import digest
from ..stage import StageResult, record_path, resolve_options
from .fingerprint import build_fingerprint, job_key_parts, rerun_reasons
from .job import ERRORS_DIR, JOB_JSON, JOBS_DIR, JobRecord, JobTask
from .kinds import resolve_kinds
from .manifest import read_manifest
from .options import BatchOptions
from .signals import deferred_signals
from .temporaries import remove_stale, stop_file

__all__ = ["BATCH_JSON", "REPORT_DIR", "BatchResult", "batch_stage", "read_batch", "interruption_note"]

BATCH_JSON = "batch.json"
REPORT_DIR = "report"
STEPS = ("read", "start", "run", "report")
#: batch.json is rewritten at most this often while jobs finish (and at the end).
RECORD_EVERY_S = 2.0


@dataclass(frozen=True)
class BatchResult(StageResult):
    """What :func:`batch_stage` did (``out_dir``, ``seconds``, ``warnings`` from the base).

    Attributes
    ----------
    paths : dict of str -> Path
        ``record`` (batch.json), ``options``, ``jobs`` (folder), ``report`` (when written).
    records : tuple of JobRecord
        In manifest order.
    engine : str
        How the jobs ran (``dask LocalCluster, 2 workers, build scattered``).
    n_workers : int
    jobs_per_minute : float or None
        Jobs that ran (done or failed) per minute of the ``run`` step (engine start excluded).
    """

    paths: dict
    records: tuple
    engine: str
    n_workers: int
    jobs_per_minute: float | None

    def count(self, status: str) -> int:
        return sum(r.status == status for r in self.records)

    @property
    def failed(self) -> tuple:
        return tuple(r for r in self.records if r.status == "failed")

    @property
    def unusable(self) -> tuple:
        """Jobs that ran (or were skipped as finished) whose result says it is not usable: a fit
        ``diverged`` or ``unreliable``, a track ``failed``, ``stopped`` or ``unreliable``."""
        return tuple(r for r in self.records if r.status in ("done", "skipped") and unusable_result(r.summary))

    def summary(self) -> dict:
        out = {"jobs": len(self.records), "done": self.count("done"), "skipped": self.count("skipped"),
               "failed": self.count("failed"), "engine": self.engine, "workers": self.n_workers}
        if self.jobs_per_minute is not None:  # None: nothing ran
            out["jobs_per_minute"] = round(self.jobs_per_minute, 2)
        out["failed_jobs"] = [f"{r.id}: {r.error['type']}: {r.error['message']}"[:200] for r in self.failed[:10]]
        out["unusable"] = len(self.unusable)
        out["unusable_jobs"] = [f"{r.id}: {r.summary['status']}: {r.summary.get('reason', '')}"[:200]
                                for r in self.unusable[:10]]
        out["warnings"] = list(self.warnings)
        return out


#: the result statuses of fit and track (their summaries' ``status``) that are not a usable result
UNUSABLE_RESULTS = ("diverged", "unreliable", "failed", "stopped")


def unusable_result(summary: dict | None) -> bool:
    """Whether a job's summary says its result is not usable (:data:`UNUSABLE_RESULTS`)."""
    return isinstance(summary, dict) and summary.get("status") in UNUSABLE_RESULTS


def _finished(out: Path, job_id: str) -> dict | None:
    p = out / JOBS_DIR / job_id / JOB_JSON
    if not p.is_file():
        return None
    try:
        rec = read_json(p)
    except InputError:
        return None
    return rec if isinstance(rec, dict) else None


def _previous(out: Path) -> dict:
    p = out / BATCH_JSON
    if not p.is_file():
        return {}
    try:
        rec = read_json(p)
        return {j["id"]: j for j in rec.get("jobs", []) if isinstance(j, dict) and "id" in j}
    except (InputError, AttributeError, TypeError):
        return {}


def _skipped(job, done: dict) -> JobRecord:
    return JobRecord(job.id, job.kind, "skipped", seconds=done.get("seconds"), worker=done.get("worker"),
                     started=done.get("started"), summary=done.get("summary") or {},
                     blas_threads=done.get("blas_threads"), reasons=("finished earlier with the same key",),
                     steps=done.get("steps") or {})


def _reasons(done: dict | None, previous: dict, parts: dict, force: bool) -> tuple:
    if force:
        return ("--force",)
    if done is not None:
        return tuple(rerun_reasons(done.get("key_parts"), parts))
    if previous.get("status") == "failed":
        return ("it failed last time",)
    if previous.get("status") == "pending":
        return ("it did not finish last time (the batch was interrupted)",)
    return ("first run",)


def _write_record(out: Path, build_dir, manifest, options, engine: str, records: dict, order: list, seconds: dict,
                  warnings: list, state: str) -> None:
    from ..provenance import options_dict

    jobs = [(records[i].to_json() if i in records else {"id": i, "status": "pending"}) for i in order]
    counts = {s: sum(j["status"] == s for j in jobs) for s in ("done", "skipped", "failed", "pending")}
    counts["unusable"] = sum(j["status"] in ("done", "skipped") and unusable_result(j.get("summary")) for j in jobs)
    write_json(out / BATCH_JSON, {"femtools_version": __version__, "state": state, "build": record_path(build_dir, out),
                                  "manifest": record_path(manifest, out), "engine": engine,
                                  "options": options_dict(options), "counts": counts, "seconds": seconds,
                                  "warnings": warnings, "jobs": jobs})


def read_batch(out_dir: str | os.PathLike) -> dict:
    """The ``batch.json`` of a batch output.

    Raises
    ------
    InputError
        Naming the folder when it is not a batch output.
    """
    from ..stage import open_output

    return open_output(out_dir, BATCH_JSON, "batch")[1]


def interruption_note(out_dir: str | os.PathLike) -> str | None:
    """One line on what an interrupted batch kept (``batch.json`` says ``interrupted``), else None."""
    try:
        rec = read_json(Path(out_dir) / BATCH_JSON)
        if rec.get("state") != "interrupted":
            return None
        c = rec["counts"]
        kept = ", ".join(f"{c[s]} {s}" for s in ("done", "skipped", "failed", "pending"))
    except (InputError, AttributeError, KeyError, TypeError):
        return None
    return (f"interrupted: {kept} (recorded in {Path(out_dir) / BATCH_JSON}); the same command goes on from there")


def batch_stage(build_dir: str | os.PathLike, manifest: str | os.PathLike, out_dir: str | os.PathLike,
                options: BatchOptions | None = None, *, kinds: Mapping | None = None,
                progress: Callable[..., None] | None = None) -> BatchResult:
    """Run (or resume) the jobs of ``manifest`` on the build ``build_dir`` into ``out_dir``.

    Parameters
    ----------
    build_dir : path-like
        A finished ``femtools build`` (opened by :func:`femtools.fitting.build.load_fit_build`).
    manifest : path-like
        ``.json`` or ``.jsonl`` (:mod:`.manifest`; docs/batch.md).
    out_dir : path-like
        Absent, empty, or an earlier batch output (module docstring for the layout).
    options : BatchOptions, optional
    kinds : mapping, optional
        Job kinds added to or replacing ``fit`` and ``track`` (:func:`.kinds.resolve_kinds`): the
        extension point for one's own job functions.
    progress : callable(done, total, label), optional
        Called as jobs finish.

    Returns
    -------
    BatchResult
        Failed jobs are in its records, not raised.

    Raises
    ------
    InputError
        An invalid manifest (every problem listed), an incomplete build, ``out_dir`` holding
        something else, an unreachable scheduler.
    OptionsError
        Options of the wrong type or inconsistent; Dask asked for but not installed.
    """
    options = resolve_options(options, BatchOptions)
    out = check_replaceable(Path(out_dir), BATCH_JSON, "batch output")
    check_replaceable(out / REPORT_DIR, "report.json", "femtools report", kind="report", record="report.json")
    t0 = time.perf_counter()
    kinds = resolve_kinds(kinds)
    m = read_manifest(manifest, kinds)
    build_fp = build_fingerprint(build_dir)
    (out / JOBS_DIR).mkdir(parents=True, exist_ok=True)
    (out / ERRORS_DIR).mkdir(exist_ok=True)
    # what killed batches left (their pids are gone), whatever --force says; not with a cluster
    # of the user's: its workers' pids are not this host's, and their jobs may still be running
    local = not options.scheduler
    if local:
        remove_stale(out, JOBS_DIR)
    started = time.time()
    records, tasks, reasons = _plan(m, kinds, build_fp, out, options)
    b = _Batch(out=out, build_dir=build_dir, manifest=manifest, options=options, records=records,
               order=[j.id for j in m.jobs], warnings=_strangers(out, m))
    b.seconds["read"] = round(time.perf_counter() - t0, 3)
    b.write("running")
    try:
        if tasks:
            _run_tasks(build_dir, digest(build_fp), options, tasks, reasons, records, b.seconds, b.warnings, b.run,
                       b.write, progress)
        result, paths = _finish(b, build_fp, t0)
    except BaseException:  # Ctrl-C, SIGTERM, a lost cluster: what finished is recorded, the rest pending
        with deferred_signals():
            _collect_finished(out, tasks, reasons, records, since=started)
            if local:
                remove_stale(out, JOBS_DIR)  # the jobs the interrupt ended (their workers have ended)
            b.write("interrupted")
        raise
    b.write("finished")
    return dataclasses.replace(result, paths=paths, seconds=b.seconds)


@dataclass(eq=False, kw_only=True)
class _Batch:
    """What ``batch.json`` records of a running batch, updated as jobs finish.

    Attributes
    ----------
    out : Path
        The batch folder.
    build_dir, manifest : path-like
        As :func:`batch_stage`'s.
    options : BatchOptions
    records : dict of str -> JobRecord
        The jobs finished or skipped so far, by id.
    order : list of str
        Every job id, in manifest order (those without a record are ``pending``).
    seconds : dict
        Seconds of the steps done (``read``, ``start``, ``run``, ``report``, ``total``).
    warnings : list of str
    run : dict
        ``engine`` (its description), ``n_workers`` and ``jpm`` (jobs per minute, None when
        nothing ran), set by :func:`_run_tasks`.
    """

    out: Path
    build_dir: object
    manifest: object
    options: BatchOptions
    records: dict
    order: list
    seconds: dict = dataclasses.field(default_factory=dict)
    warnings: list = dataclasses.field(default_factory=list)
    run: dict = dataclasses.field(
        default_factory=lambda: {"engine": "none (every job finished earlier)", "n_workers": 0, "jpm": None})

    def write(self, state: str) -> None:
        """Write ``batch.json`` with the batch ``state`` (``running``, ``finished``, ``interrupted``)."""
        _write_record(self.out, self.build_dir, self.manifest, self.options, self.run["engine"], self.records,
                      self.order, self.seconds, self.warnings, state)


def _finish(b: _Batch, build_fp: dict, t0: float) -> tuple[BatchResult, dict]:
    """The ``report`` step after the jobs ran: ``options.json``, the result and the HTML report.

    Parameters
    ----------
    b : _Batch
    build_fp : dict
        The build's fingerprint (:func:`.fingerprint.build_fingerprint`): its folders are the
        recorded inputs.
    t0 : float
        ``time.perf_counter()`` at the start of the batch (for ``seconds["total"]``).

    Returns
    -------
    result : BatchResult
        With empty ``paths``.
    paths : dict of str -> Path
        ``record``, ``options``, ``jobs``, and ``report`` when one was written.
    """
    from ..provenance import write_options

    t = time.perf_counter()
    build_inputs = {f"build_{n}": str(Path(b.build_dir) / n) for n in BUILD_FOLDERS if n in build_fp}
    write_options(b.out, "batch", b.options, {"manifest": b.manifest, **build_inputs})
    result = BatchResult(out_dir=b.out, seconds=b.seconds, warnings=tuple(b.warnings), paths={},
                         engine=b.run["engine"], n_workers=b.run["n_workers"],
                         records=tuple(b.records[i] for i in b.order), jobs_per_minute=b.run["jpm"])
    paths = {"record": b.out / BATCH_JSON, "options": b.out / "options.json", "jobs": b.out / JOBS_DIR}
    if b.options.report:
        from .report import batch_report

        paths["report"] = batch_report(result).write(b.out / REPORT_DIR)
    b.seconds["report"] = round(time.perf_counter() - t, 3)
    b.seconds["total"] = round(time.perf_counter() - t0, 3)
    return result, paths


def _plan(m, kinds: dict, build_fp: dict, out: Path, options) -> tuple[dict, list, dict]:
    """The skipped jobs' records, the tasks to run and why each runs."""
    previous = _previous(out)
    stop = str(stop_file(out.resolve()))  # workers may run elsewhere (a Dask worker's folder)
    records, tasks, reasons = {}, [], {}
    for job in m.jobs:
        parts = job_key_parts(job, kinds[job.kind], build_fp)
        key = digest(parts)
        done = _finished(out, job.id)
        if done is not None and done.get("key") == key and not options.force:
            records[job.id] = _skipped(job, done)
            continue
        reasons[job.id] = _reasons(done, previous.get(job.id, {}), parts, options.force)
        tasks.append(JobTask(job=job, kind=kinds[job.kind], key=key, key_parts=parts, out_dir=str(out.resolve()),
                             options=options, stop=stop))
    return records, tasks, reasons


def _strangers(out: Path, m) -> list:
    known = {j.id for j in m.jobs}
    others = sorted(p.name for p in (out / JOBS_DIR).iterdir() if p.is_dir() and not p.name.startswith(".")
                    and p.name not in known)
    if not others:
        return []
    return [f"{len(others)} job folder(s) in {out / JOBS_DIR} are not in the manifest (kept): "
            + ", ".join(others[:5]) + (" ..." if len(others) > 5 else "")]


def _run_tasks(build_dir, build_key: str, options, tasks: list, reasons: dict, records: dict, seconds: dict,
               warnings: list, run: dict, record: Callable, progress) -> None:
    """Start the engine, run ``tasks`` into ``records`` (``run``: engine, workers, jobs per minute)."""
    from ..fitting.build import load_fit_build
    from .engines import open_engine

    t = time.perf_counter()
    modules = tuple(sorted({t.kind.function.partition(":")[0] for t in tasks if isinstance(t.kind.function, str)}))
    stop = tasks[0].stop
    try:
        with open_engine(options, build_dir, build_key, lambda: load_fit_build(build_dir), warnings,
                         modules=modules, stop=stop) as eng:
            run.update(engine=eng.description, n_workers=eng.n_workers)
            seconds["start"] = round(time.perf_counter() - t, 3)
            t = last = time.perf_counter()
            n = 0
            for rec in eng.run(tasks):
                if rec.status == "pending":  # not started: the stop file of an earlier interrupt (cannot be)
                    continue
                n += 1
                records[rec.id] = dataclasses.replace(rec, reasons=reasons[rec.id])
                if progress is not None:
                    progress(n, len(tasks), f"{rec.id} {rec.status}")
                if time.perf_counter() - last > RECORD_EVERY_S:
                    record("running")
                    last = time.perf_counter()
            seconds["run"] = round(time.perf_counter() - t, 3)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(stop)
    run["jpm"] = 60.0 * len(tasks) / max(seconds["run"], 1e-9)


def _collect_finished(out: Path, tasks: list, reasons: dict, records: dict, *, since: float) -> None:
    """Record as done the jobs that finished on a worker whose result had not come back when the
    batch was interrupted: their folder holds the job's key and was started by this batch (at or
    after ``since``, Unix time: an earlier result kept under ``--force``, or by a job that failed
    now, did not run this time)."""
    for t in tasks:
        if t.id in records:
            continue
        done = _finished(out, t.id)
        if done is not None and done.get("key") == t.key and (done.get("started") or 0) >= since - 1.0:
            records[t.id] = dataclasses.replace(_skipped(t.job, done), status="done", reasons=reasons[t.id])
