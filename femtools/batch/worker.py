"""What a batch worker process does before and around its jobs: one BLAS thread, one build.

This module imports only the standard library at the top, on purpose: a process-pool worker is
started by ``spawn`` and unpickles :func:`init_process_worker` before anything else, so the
thread limits below are in the environment **before numpy (and OpenBLAS, MKL or OpenMP) is
imported** in that process, which is when those libraries read them. Where numpy is already
loaded (the serial engine, a Dask worker that ran other work first) :func:`limit_blas_threads`
also sets the limit at run time through ``threadpoolctl`` when it is installed.

Why one thread: a batch runs one job per core; a threaded BLAS inside each job would put
``cores x cores`` threads on the machine (threaded OpenBLAS stalls when oversubscribed), and
results would depend on the thread count: with one thread everywhere, every engine gives the
same bits on one machine (another CPU's BLAS kernels round differently: docs/batch.md).
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading

__all__ = ["BLAS_ENV", "limit_blas_threads", "blas_threads", "worker_name", "worker_build", "init_process_worker",
           "process_build", "process_job", "ready", "dask_load_job", "import_modules", "die_with_parent",
           "PARENT_POLL_S"]

#: Set in every worker's environment (LocalCluster ``env=``, the process pool's initializer).
BLAS_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

# One build per process: (build folder, build fingerprint) -> FitBuild, or the exception its
# loading raised (every job of this process then fails with it, instead of the pool breaking).
_BUILDS: dict = {}
_PROCESS_BUILD: dict = {}
#: How often a pool worker's watchdog checks that the batch process is still its parent (s).
PARENT_POLL_S = 0.5
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def limit_blas_threads() -> bool:
    """Put :data:`BLAS_ENV` into this process's environment and, if ``threadpoolctl`` is
    installed, limit the already loaded BLAS / OpenMP pools to one thread.

    Returns
    -------
    bool
        Whether the run-time limit could be applied (``threadpoolctl`` available).
    """
    os.environ.update(BLAS_ENV)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return False
    if "numpy" in sys.modules:
        # the limit stays set: threadpool_limits restores only on __exit__ / restore_original_limits
        threadpool_limits(limits=1)
    return True


def blas_threads() -> dict | None:
    """Threads of each loaded BLAS / OpenMP library, ``{"openblas": 1, "openmp": 1}``; None
    without ``threadpoolctl``. Recorded with every job, so a batch shows its limits took effect."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return None
    out: dict = {}
    for lib in threadpool_info():
        name = lib.get("internal_api", lib.get("user_api", "?"))
        out[name] = max(out.get(name, 0), int(lib.get("num_threads", 0)))
    return out


def worker_name() -> str:
    """The Dask worker's address inside a Dask task, else ``host:pid``."""
    if "distributed" in sys.modules:
        try:
            from distributed import get_worker

            return str(get_worker().address)
        except (ValueError, ImportError):  # not inside a Dask task
            pass
    return f"{socket.gethostname()}:{os.getpid()}"


def worker_build(build_dir: str, fingerprint: str):
    """The build at ``build_dir`` loaded once per process (and again only when its fingerprint
    changes); what the process pool and Dask's ``build_transfer="load"`` use."""
    key = (str(build_dir), fingerprint)
    if key not in _BUILDS:
        from ..fitting.build import load_fit_build

        _BUILDS.clear()  # a process serves one batch, hence one build, at a time
        _BUILDS[key] = load_fit_build(build_dir)
    return _BUILDS[key]


def import_modules(modules) -> list[str]:
    """Import the job kinds' modules now, while the engine starts, so that a worker's first job
    is timed like the others (the fitter's imports, open3d among them, take seconds on first
    use; docs/batch.md). Returns the modules that failed: their jobs fail with the reason when
    they run."""
    import importlib

    failed = []
    for m in modules:
        try:
            importlib.import_module(m)
        except Exception:  # reported by the job (JobKind.load), not here
            failed.append(m)
    return failed


def _parent_death_signal() -> None:
    # Linux only: the kernel sends SIGKILL to this process when its parent ends, however it ends
    # (SIGKILL included), before any Python code of the parent could run.
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # no libc prctl (another libc): the watchdog below still works
        pass


def _watch_parent(parent: int) -> None:
    import time

    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os._exit(1)  # no clean-up: the batch is gone, and its next run removes this worker's temporaries


def die_with_parent(parent: int) -> None:
    """End this process when the process ``parent`` (the batch) ends, however it ends.

    A pool worker otherwise outlives a SIGKILLed batch, with the build in memory, blocked for
    ever on the task queue (whose write end it holds itself), and so does multiprocessing's
    resource tracker, which waits for every holder of its pipe. ``PR_SET_PDEATHSIG`` (Linux) ends
    it at once; a daemon thread that polls ``os.getppid()`` every :data:`PARENT_POLL_S` s covers
    other systems. ``parent`` is the pid the batch had when it started the pool, so a parent that
    died before this ran is noticed too.
    """
    _parent_death_signal()
    if os.getppid() != parent:
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), name="femtools-parent-watchdog", daemon=True).start()


def init_process_worker(build_dir: str, fingerprint: str, modules=(), parent: int | None = None) -> None:
    """``ProcessPoolExecutor`` initializer: end with the batch process, one BLAS thread, then the
    build, loaded once, and the job kinds' modules imported.

    A build that fails to load is kept as the error, and every job of this worker fails with it
    (an initializer that raises would break the whole pool instead). Ctrl-C (SIGINT, sent to the
    whole terminal's process group) is ignored here: the batch process decides what stops and
    ends the workers itself; a worker that took it would fail its job and start the next one.
    """
    if parent is not None:
        die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    limit_blas_threads()
    try:
        _PROCESS_BUILD["build"] = worker_build(build_dir, fingerprint)
    except Exception as exc:  # recorded per job by process_build
        _PROCESS_BUILD["error"] = exc
    import_modules(modules)


def process_build():
    """The build this pool worker's initializer loaded (re-raising its loading error)."""
    if "error" in _PROCESS_BUILD:
        raise _PROCESS_BUILD["error"]
    return _PROCESS_BUILD["build"]


def ready(i: int) -> int:
    """A no-op task: the pool has started a worker (its initializer ran) once it returns."""
    return i


def process_job(task):
    """One job in a process-pool worker, on the build its initializer loaded."""
    from .job import run_job

    return run_job(process_build, task)


def dask_load_job(build_dir: str, fingerprint: str, task):
    """One job on a Dask worker that reads the build itself (``build_transfer="load"``)."""
    from .job import run_job

    return run_job(lambda: worker_build(build_dir, fingerprint), task)
