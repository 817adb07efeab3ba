"""``femtools batch``: many fit and track jobs from a manifest, on Dask distributed or a process pool.

Modules:

- :mod:`.manifest` the manifest format (JSON or JSON lines) and its validation;
- :mod:`.kinds` job kinds (``fit``, ``track``, and one's own via ``kinds=``), imported lazily;
- :mod:`.fingerprint` a job's key (spec, options, inputs, build): finished jobs are skipped;
- :mod:`.job` one job on a worker, its folder through the stage skeleton, its error kept;
- :mod:`.engines` serial and process-pool engines; :mod:`.dask_engine` the Dask one;
- :mod:`.worker` what a worker process sets up (one BLAS thread, one build, ending with the
  batch), stdlib-only;
- :mod:`.temporaries` where a job is staged and what killed jobs left; :mod:`.signals` Ctrl-C
  and SIGTERM held back where the batch must not be cut in two;
- :mod:`.stage` :func:`batch_stage` and ``batch.json``; :mod:`.report` the HTML report.

The names below are imported on first use, so a process-pool worker that unpickles
:func:`.worker.init_process_worker` has not imported numpy before its BLAS limits are set.
"""

from __future__ import annotations

import importlib

__all__ = ["batch_stage", "BatchOptions", "BatchResult", "JobKind", "DEFAULT_KINDS", "read_manifest", "read_batch",
           "JobRecord"]

_WHERE = {"batch_stage": "stage", "BatchResult": "stage", "read_batch": "stage", "BatchOptions": "options",
          "JobKind": "kinds", "DEFAULT_KINDS": "kinds", "read_manifest": "manifest", "JobRecord": "job"}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
