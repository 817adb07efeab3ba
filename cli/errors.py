"""Map library errors to a one-line message and a non-zero exit."""

from __future__ import annotations

import functools
from typing import Callable

import click

from femtools.errors import FemtoolsError, InputError

#: Exit status for bad input or options (click itself uses 2 for usage errors).
EXIT_INPUT = 2
#: Exit status for an I/O failure (disk full, permission denied).
EXIT_IO = 3


def handle_errors(f: Callable) -> Callable:
    """Run ``f``; print a ``femtools: error: ...`` line and exit non-zero on a known failure."""

    @functools.wraps(f)
    def wrapper(*args, **kwargs):
        try:
            return f(*args, **kwargs)
        except FemtoolsError as exc:
            kind = "input error" if isinstance(exc, InputError) else "error"
            click.echo(f"femtools: {kind}: {exc}", err=True)
            raise SystemExit(EXIT_INPUT) from None
        except OSError as exc:
            where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
            click.echo(f"femtools: i/o error: {where}{exc.strerror or exc}", err=True)
            raise SystemExit(EXIT_IO) from None

    return wrapper
