"""The Dask distributed engine of ``femtools batch`` (the ``femtools[batch]`` extra).

Without a scheduler address it starts a ``LocalCluster`` of worker *processes* with one thread
each, :data:`~.worker.BLAS_ENV` in their environment before they import numpy. With one, it
connects within ``connect_timeout_s`` or fails with an :class:`~femtools.errors.InputError`
naming the address, and registers :class:`BlasLimit` so workers started without those
variables still run BLAS on one thread. The build is broadcast once (``client.scatter(BuildPayload(build),
broadcast=True)``) and every task gets the resulting future, so no task carries the build.
"""

from __future__ import annotations

import contextlib
import logging
import pickle
import traceback
import uuid
from typing import Callable, Iterable, Iterator

import dask
from distributed import Client, LocalCluster, WorkerPlugin, as_completed

from ..errors import InputError
from .engines import engine_failure, local_workers
from .job import JobRecord, JobTask, run_job
from .signals import deferred_signals
from .worker import BLAS_ENV, dask_load_job, import_modules, limit_blas_threads

__all__ = ["DaskEngine", "BlasLimit", "BuildPayload", "probe_scheduler"]


def probe_scheduler(address: str, timeout: float) -> None:
    """Return when a Dask endpoint at ``address`` answers the comm handshake within ``timeout`` s.

    ``Client(address, timeout=...)`` bounds the TCP connect but not the handshake that follows:
    a peer that accepts the connection and never answers (a hung host, a firewall that accepts,
    a service that is not Dask) makes it wait forever. The probe runs the same handshake in its
    own thread and event loop, so it also works under a caller's running loop (Jupyter).

    Raises
    ------
    OSError, TimeoutError, or what the handshake raised (a peer speaking another protocol)
    """
    import asyncio
    import threading

    from distributed.comm import connect

    box: dict = {}

    async def attempt() -> None:
        try:
            comm = await asyncio.wait_for(connect(address, timeout=timeout), timeout)
        except asyncio.TimeoutError:
            raise TimeoutError(f"no answer to the Dask handshake within {timeout:g} s") from None
        await comm.close()

    def target() -> None:
        try:
            asyncio.run(attempt())
            box["ok"] = True
        except BaseException as exc:  # handed to the caller's thread
            box["error"] = exc

    th = threading.Thread(target=target, name="femtools-scheduler-probe", daemon=True)
    th.start()
    th.join(timeout + 1.0)
    if "ok" not in box:
        raise box.get("error") or TimeoutError(f"no answer to the Dask handshake within {timeout:g} s")


class BlasLimit(WorkerPlugin):
    """Worker plugin: one BLAS / OpenMP thread, for workers started without ``BLAS_ENV``."""

    name = "femtools-blas-limit"

    def setup(self, worker) -> None:
        limit_blas_threads()


class BuildPayload:
    """The build for ``client.scatter``, serialised as one plain pickle wherever it travels: from
    the client to a worker, and from a worker to another. On a worker it is this wrapper; the
    tasks call it for the FitBuild (``run_job`` takes a callable).

    Serialised as Dask serialises objects (pickle protocol 5, the arrays out of band), the
    build's arrays arrive as zero-copy views into the message frames, at whatever offset they
    land: the full model's float32 core came out at an odd address (``flags.aligned`` False),
    where numpy and BLAS take slow paths (``synthesize`` several times slower on the default
    build; BENCHMARKS.md, "batch"). Protocol 4 stores each array's bytes in the stream, and
    unpickling gives every array an aligned buffer of its own. The arrays are then made
    read-only, as those of a build loaded from disk (memory-mapped) are: a job cannot change the
    build the next job on the same worker sees.

    The wrapper stays a wrapper on the worker because ``scatter(..., broadcast=True)`` sends the
    data to one worker and the others copy it from there (distributed 2026.11, seen: a worker
    holding a bare FitBuild handed the next worker views at odd addresses, half the workers'
    small arrays unaligned). ``__reduce__`` pickles the build again at every hop; the blob is
    transient, so a worker holds the build once.
    """

    def __init__(self, build):
        self.build = build

    def __call__(self):
        return self.build

    def __reduce__(self):
        return (load_payload, (pickle.dumps(self.build, protocol=4),))


def _read_only(obj, seen: set) -> None:
    import dataclasses

    import numpy as np

    if id(obj) in seen:
        return
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        obj.flags.writeable = False
    elif isinstance(obj, dict):
        for v in obj.values():
            _read_only(v, seen)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            _read_only(v, seen)
    elif type(obj).__module__.startswith("femtools"):
        fields = ([f.name for f in dataclasses.fields(obj)] if dataclasses.is_dataclass(obj)
                  else list(getattr(obj, "__dict__", {})))
        for name in fields:
            _read_only(getattr(obj, name, None), seen)


def load_payload(blob: bytes) -> BuildPayload:
    """Unpickle a :class:`BuildPayload` on a worker: the wrapper of the FitBuild, its arrays
    aligned and read-only."""
    build = pickle.loads(blob)
    _read_only(build, set())
    return BuildPayload(build)


class DaskEngine:
    """Jobs as Dask tasks on a local or remote cluster (module docstring)."""

    def __init__(self, options, build_dir: str, build_key: str, load_build: Callable, warnings: list, modules=()):
        self.cluster = self.client = None
        self.futures: list = []
        self.build_dir, self.build_key = build_dir, build_key
        if options.scheduler:
            self._connect(options.scheduler, float(options.connect_timeout_s))
            where = options.scheduler
        else:
            self._start_local(local_workers(options.n_workers))
            where = "LocalCluster"
        try:
            self.client.register_plugin(BlasLimit())
            if modules:
                self.client.run(import_modules, list(modules))
            self.n_workers = len(self.client.scheduler_info()["workers"])
            self.build_ref = None
            if options.build_transfer == "scatter":
                self.build_ref = self.client.scatter(BuildPayload(load_build()), broadcast=True, hash=False)
        except BaseException:
            self.close()
            raise
        self.description = (f"dask {where}, {self.n_workers} worker{'s' if self.n_workers != 1 else ''}, "
                            f"build {'scattered' if self.build_ref is not None else 'loaded by each worker'}")

    def _connect(self, address: str, timeout: float) -> None:
        try:
            probe_scheduler(address, timeout)
            self.client = Client(address, timeout=timeout, set_as_default=False)
        except Exception as exc:  # refused, timed out, a bad address, or a peer that is not a scheduler
            other = "" if isinstance(exc, (OSError, TimeoutError, ValueError)) else "what answers is not Dask: "
            raise InputError(address, f"no Dask scheduler reachable there within {timeout:g} s "
                                      f"({other}{type(exc).__name__}: {exc}); "
                                      "start one with `dask scheduler` and workers with `dask worker "
                                      "ADDRESS --nthreads 1`, or leave --scheduler out for a local "
                                      "cluster") from None
        try:
            self.client.wait_for_workers(1, timeout=timeout)
        except TimeoutError:
            self.client.close()
            raise InputError(address, f"the scheduler has no workers (none joined within {timeout:g} s): "
                                      "start some with `dask worker ADDRESS --nthreads 1`") from None

    def _start_local(self, n: int) -> None:
        # Dask starts workers with MALLOC_TRIM_THRESHOLD_=65536, which also fixes glibc's mmap
        # threshold at 128 KiB: every larger temporary is a fresh mmap, page-faulted in again.
        # Fits ran 20-25 % slower so (1.1 s instead of 0.9 s per fit, measured): unset it.
        # The scheduler's HTTP server goes on a free port: 8787 clashes between concurrent batches.
        # Ctrl-C / SIGTERM wait until the cluster is up (a few seconds) and then close it: cut in
        # the middle, the half-started cluster was left to Dask's finalizers (signals module).
        try:
            with deferred_signals(), dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
                self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, env=dict(BLAS_ENV),
                                            dashboard_address=":0", silence_logs=logging.ERROR)
                self.client = Client(self.cluster, set_as_default=False)
        except BaseException:
            self.close()
            raise

    def run(self, tasks: Iterable[JobTask]) -> Iterator[JobRecord]:
        futures = {}
        for t in tasks:
            key = f"femtools-job-{t.id}-{uuid.uuid4().hex[:8]}"
            if self.build_ref is not None:
                f = self.client.submit(run_job, self.build_ref, t, key=key, pure=False)
            else:
                f = self.client.submit(dask_load_job, self.build_dir, self.build_key, t, key=key, pure=False)
            futures[f] = t
        self.futures = list(futures)
        for f in as_completed(list(futures), loop=self.client.loop):
            t = futures[f]
            if f.status == "finished":
                yield f.result()
                continue
            try:  # a worker died too often (KilledWorker), the task did not unpickle there, ...
                f.result()
            except Exception as exc:
                tb = f.traceback()
                text = "".join(traceback.format_exception(type(exc), exc, tb)) if tb is not None else None
                yield engine_failure(t, exc, text)

    def stop(self) -> None:
        """Cancel every job not finished; the local cluster's workers end when it closes. On a
        cluster of one's own, a job already running finishes there (Dask cannot stop a running
        task); queued ones see the stop file and do not start."""
        if self.client is not None and self.futures:
            with contextlib.suppress(Exception):
                self.client.cancel(self.futures, force=True)

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
