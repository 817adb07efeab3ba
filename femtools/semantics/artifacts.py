"""The ``semantics`` stage's artifact contract: its file name and :func:`read_semantics_output`."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import InputError

__all__ = ["SEMANTICS_FILE", "read_semantics_output"]

#: the one artifact of a semantics output (also each pyramid level's carried copy)
SEMANTICS_FILE = "semantics.json"


def semantics_path(directory: str | os.PathLike) -> Path:
    """Where a semantics output (or a pyramid level) keeps its semantics file."""
    return Path(directory) / SEMANTICS_FILE


def read_semantics_output(directory: str | os.PathLike, *, n_vertices: int | None = None, faces=None):
    """Read and validate the semantics of a ``femtools semantics`` output or a pyramid level.

    Parameters
    ----------
    directory : path-like
        The output folder (a ``semantics.json`` file is accepted as well).
    n_vertices, faces : optional
        The mesh they will be used with (see :func:`femtools.semantics.io.read_semantics`).

    Raises
    ------
    InputError
        Naming the folder when it holds no semantics, or the file when it is invalid.
    """
    from .io import read_semantics

    d = Path(directory)
    p = d if d.is_file() else semantics_path(d)
    if not p.is_file():
        raise InputError(d, f"no {SEMANTICS_FILE}: run `femtools semantics` first")
    return read_semantics(p, n_vertices=n_vertices, faces=faces)
