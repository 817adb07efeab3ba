"""The benchmarks' BLAS thread limit: ``--blas-threads`` (default 1), set in the environment
before numpy is first imported, which is when OpenBLAS, OpenMP and MKL read it.

A benchmark script calls :func:`add_option` on its parser and :func:`limit` on the parsed
arguments (``None`` when imported as a module: nothing is set) before ``import numpy``. The
variables are :data:`femtools.batch.worker.BLAS_ENV`'s (a stdlib-only module: importing it does
not import numpy); an explicit ``OPENBLAS_NUM_THREADS=...`` in the environment wins.
"""

from __future__ import annotations

import os

from femtools.batch.worker import BLAS_ENV


def add_option(parser) -> None:
    parser.add_argument("--blas-threads", default="1",
                        help="BLAS / OpenMP threads (set before numpy loads, unless the environment sets them)")


def limit(args) -> None:
    if args is None:
        return
    for var in BLAS_ENV:
        os.environ.setdefault(var, args.blas_threads)
