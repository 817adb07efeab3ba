"""Options of ``femtools batch`` (how jobs are run; what each job does is in the manifest)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..errors import OptionsError
from ..options import opt

__all__ = ["BatchOptions", "ENGINES"]

ENGINES = ("auto", "dask", "process", "serial")


@dataclass(frozen=True, kw_only=True)
class BatchOptions:
    """Options of ``femtools batch``. None of them enters a job's key: results do not depend on them."""

    engine: Literal["auto", "dask", "process", "serial"] = opt(
        "auto", "where jobs run: dask (a LocalCluster, or --scheduler's), process (a local process pool), serial "
                "(in this process, in turn), auto (dask when femtools[batch] is installed, else process)")
    scheduler: str = opt(
        "", "address of a running Dask scheduler (tcp://host:8786, from `dask scheduler`); empty: start a local "
            "cluster. The build, the manifest's inputs and OUT must be reachable by these paths on every worker")
    n_workers: int = opt(0, "local workers (LocalCluster or process pool), one thread each; 0: one per core "
                            "(ignored with --scheduler)", min=0, max=1024)
    connect_timeout_s: float = opt(5.0, "give up connecting to --scheduler after this many seconds, with an error "
                                        "(an unreachable address never hangs the batch)", gt=0, max=86400)
    build_transfer: Literal["scatter", "load"] = opt(
        "scatter", "how Dask workers get the build: scatter (loaded here once, sent to every worker once) or load "
                   "(each worker reads BUILD once: the build must be at the same path on every worker)")
    force: bool = opt(False, "rerun every job, also those finished with the same key")
    report: bool = opt(True, "write the HTML report OUT/report/index.html")

    def __post_init__(self):
        if self.n_workers < 0:
            raise OptionsError(f"n_workers must be >= 0, got {self.n_workers}")
        if not self.connect_timeout_s > 0:
            raise OptionsError(f"connect_timeout_s must be > 0, got {self.connect_timeout_s}")
        if self.scheduler and self.engine in ("process", "serial"):
            raise OptionsError(f"scheduler is a Dask address: it needs engine dask or auto, not {self.engine}")
