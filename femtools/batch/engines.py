"""Where batch jobs run, behind one interface: Dask distributed, a process pool, or this process.

Every engine is opened with :func:`open_engine` (a context manager that shuts it down) and
offers ``run(tasks) -> iterator of JobRecord``, yielding records as jobs finish, in any order.
Each worker holds **one** copy of the build for all its jobs:

- ``dask`` (:mod:`.dask_engine`): a ``LocalCluster`` of single-threaded worker processes, or an
  existing cluster (``scheduler``); the build is scattered to every worker once
  (``client.scatter(build, broadcast=True)``), or each worker loads it from the shared path;
- ``process``: ``concurrent.futures.ProcessPoolExecutor`` (``spawn``) whose initializer sets one
  BLAS thread and loads the build once per worker process; no extra dependency;
- ``serial``: one job after the other in the calling process, BLAS limited to one thread with
  ``threadpoolctl`` (the reference the others are compared against: same results, bit for bit,
  on one machine).

An error inside a job is caught on the worker (:func:`.job.run_job`); an error of the engine
around a job (a worker process killed, a task that cannot be unpickled there) is recorded
against that job here, so neither stops the other jobs.

An interrupted batch (Ctrl-C, SIGTERM, or any error of the batch itself) leaves
:func:`open_engine` through ``engine.stop()`` before ``close()``: no job starts after it (the
stop file every task carries, :func:`.temporaries.stop_file`), and the workers of a local pool
or cluster are ended at once, their running jobs with them (a killed job's temporaries are
removed by the next run). Pool workers also end when the batch process itself dies, SIGKILL
included (:func:`.worker.die_with_parent`); Dask's worker processes already do.
"""

from __future__ import annotations

import contextlib
import os
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Callable, Iterable, Iterator

from ..errors import FemtoolsError, OptionsError
from .job import JOBS_DIR, JobRecord, JobTask, error_record, run_job
from .worker import import_modules, init_process_worker, process_job, ready

__all__ = ["open_engine", "SerialEngine", "ProcessEngine", "WorkerDied", "dask_available", "engine_failure"]


def dask_available() -> bool:
    """Whether ``distributed`` (the ``femtools[batch]`` extra) can be imported."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def engine_failure(task: JobTask, exc: BaseException, tb_text: str | None = None) -> JobRecord:
    """The record of a job that the engine, not the job, failed (worker died, unpicklable task)."""
    return JobRecord(task.id, task.job.kind, "failed", error=error_record(task, exc, tb_text))


def local_workers(n_workers: int) -> int:
    """``n_workers``, or one per core when 0."""
    return n_workers or os.cpu_count() or 1


class SerialEngine:
    """Jobs one after the other in this process, on one build, BLAS limited to one thread."""

    def __init__(self, load_build: Callable, warnings: list, modules=()):
        self.build = load_build()
        import_modules(modules)
        self.n_workers = 1
        self.description = "serial (this process)"
        self._limit = contextlib.nullcontext()
        try:
            from threadpoolctl import threadpool_limits

            self._limit = threadpool_limits(limits=1)
        except ImportError:
            warnings.append("threadpoolctl is not installed: the serial engine could not limit BLAS to one thread, "
                            "so its results may differ in the last bits from the parallel engines' "
                            "(pip install 'femtools[batch]')")

    def run(self, tasks: Iterable[JobTask]) -> Iterator[JobRecord]:
        for t in tasks:
            yield run_job(self.build, t)

    def stop(self) -> None:
        """Nothing to end: the interrupt unwound the running job in this process."""

    def close(self) -> None:
        self._limit.__exit__(None, None, None)


class WorkerDied(FemtoolsError):
    """A pool worker process died while running a job (killed, out of memory, a crash in native code)."""


def _format(exc: BaseException) -> str:
    return "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))


def _started(task: JobTask) -> bool:
    """Whether ``task`` had started when its pool broke: its job folder's temporary exists
    (:func:`femtools.stage.run_stage` creates it first; the dead worker left it behind)."""
    from ..atomic import temporaries

    return bool(temporaries(Path(task.out_dir) / JOBS_DIR / task.id))


class ProcessEngine:
    """A local pool of single-threaded worker processes, the build loaded once in each.

    A worker that dies breaks a ``ProcessPoolExecutor`` and fails every unfinished future, so the
    pool is restarted and the unfinished jobs go on in it. A job that was running when the pool
    broke twice then runs alone: if the pool breaks again, that job is the cause and is recorded
    as failed (:class:`WorkerDied`), and the others go on.
    """

    def __init__(self, n_workers: int, build_dir: str, build_key: str, modules=()):
        self.n_workers = local_workers(n_workers)
        # the workers end with this process, however it ends (worker.die_with_parent)
        self._initargs = (str(build_dir), build_key, tuple(modules), os.getpid())
        self.restarts = 0
        self._start()
        self.description = f"process pool, {self.n_workers} worker{'s' if self.n_workers > 1 else ''}"

    def _start(self) -> None:
        import multiprocessing

        # spawn, not fork: a fresh interpreter reads the BLAS limits before importing numpy, and a
        # fork of a process whose BLAS or Dask threads are running can deadlock
        self.pool = ProcessPoolExecutor(max_workers=self.n_workers, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=init_process_worker, initargs=self._initargs)
        # start the workers now (initializer: build, imports), so the run step times jobs only
        list(self.pool.map(ready, range(self.n_workers)))

    def _restart(self, broken: list) -> None:
        from .temporaries import remove_stale

        self.pool.shutdown(wait=True, cancel_futures=True)
        if broken:  # the dead workers' temporaries (and so the next break reads afresh)
            remove_stale(broken[0].out_dir, JOBS_DIR)
        self.restarts += 1
        self._start()

    def run(self, tasks: Iterable[JobTask]) -> Iterator[JobRecord]:
        pending, strikes = list(tasks), {}
        while pending:
            together = [t for t in pending if strikes.get(t.id, 0) < 2]
            alone = [t for t in pending if strikes.get(t.id, 0) >= 2]
            pending, broken = [], []
            futures = {self.pool.submit(process_job, t): t for t in together}
            for f in as_completed(futures):
                t, exc = futures[f], f.exception()
                if exc is None:
                    yield f.result()
                elif isinstance(exc, BrokenProcessPool):
                    broken.append(t)
                else:  # the task could not be sent or its result not returned (unpicklable)
                    yield engine_failure(t, exc, _format(exc))
            if broken:
                running = [t for t in broken if _started(t)] or broken  # none started: the start-up broke
                for t in running:
                    strikes[t.id] = strikes.get(t.id, 0) + 1
                pending += broken
                self._restart(broken)
            for t in alone:
                f = self.pool.submit(process_job, t)
                exc = f.exception()
                if exc is None:
                    yield f.result()
                    continue
                if isinstance(exc, BrokenProcessPool):
                    self._restart([t])
                    exc = WorkerDied(f"the worker process died while running job {t.id!r} alone, as it did twice "
                                     "beside other jobs (killed, out of memory, or a crash in native code)")
                yield engine_failure(t, exc, _format(exc))

    def stop(self) -> None:
        """End the workers now, their running jobs with them; queued jobs never start.

        ``shutdown(cancel_futures=True)`` alone cancels only the jobs not yet handed to the
        pool's call queue, and waits for the running ones: the worker that finished next took the
        queued job (a job started after the signal).
        """
        processes = list((getattr(self.pool, "_processes", None) or {}).values())  # no public API before 3.14
        self.pool.shutdown(wait=False, cancel_futures=True)  # (which forgets the processes)
        for p in processes:
            with contextlib.suppress(Exception):
                p.kill()
        for p in processes:
            with contextlib.suppress(Exception):
                p.join(5)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


def choose_engine(options) -> str:
    """The engine ``options.engine`` names (``auto``: dask when installed, else process).

    Raises
    ------
    OptionsError
        ``dask`` (or a scheduler address) asked for without Dask installed.
    """
    if options.engine in ("dask", "auto") and options.scheduler and not dask_available():
        raise OptionsError("--scheduler needs Dask on this machine: pip install 'femtools[batch]'")
    if options.engine == "dask" and not dask_available():
        raise OptionsError("engine dask needs Dask: pip install 'femtools[batch]' (or use --engine process)")
    if options.engine == "auto":
        return "dask" if dask_available() else "process"
    return options.engine


@contextlib.contextmanager
def open_engine(options, build_dir, build_key: str, load_build: Callable, warnings: list, *,
                modules: tuple = (), stop: str | os.PathLike | None = None) -> Iterator:
    """The engine ``options`` ask for, started, and shut down on exit (module docstring).

    Parameters
    ----------
    options : BatchOptions
    build_dir : path-like
        The build (loaded by the workers of the process pool and of Dask's ``load``).
    build_key : str
        The build's fingerprint digest: a worker reloads only when it changes.
    load_build : callable() -> FitBuild
        Loads the build in this process (serial engine, Dask scatter).
    warnings : list
        Engine warnings are appended here.
    modules : tuple of str
        The job kinds' modules, imported on every worker while the engine starts.
    stop : path-like, optional
        The tasks' stop file (:func:`.temporaries.stop_file`), made when the body raises (an
        interrupt): then ``engine.stop()`` ends the workers before ``close()``.

    Raises
    ------
    OptionsError, InputError
        Dask asked for but missing; an unreachable scheduler (within ``connect_timeout_s``).
    """
    kind = choose_engine(options)
    if options.scheduler and options.n_workers:
        warnings.append("n_workers is ignored with a scheduler: the cluster has the workers it has")
    if kind == "dask":
        from .dask_engine import DaskEngine

        engine = DaskEngine(options, str(build_dir), build_key, load_build, warnings, modules)
    elif kind == "process":
        engine = ProcessEngine(options.n_workers, str(build_dir), build_key, modules)
    elif kind == "serial":
        engine = SerialEngine(load_build, warnings, modules)
    else:  # pragma: no cover - Literal-checked by the options
        raise OptionsError(f"unknown engine {kind!r}")
    try:
        yield engine
    except BaseException:
        from .signals import deferred_signals

        with deferred_signals():  # a second Ctrl-C must not cut the clean-up short
            if stop is not None:
                with contextlib.suppress(OSError):
                    Path(stop).touch()
            engine.stop()
            engine.close()
        raise
    engine.close()
