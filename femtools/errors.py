"""Typed errors raised by femtools.

Every error a user can cause by handing femtools bad input is an :class:`InputError` whose
message starts with the offending path, so the CLI can print it as one line.
"""

from __future__ import annotations

from os import PathLike


class FemtoolsError(Exception):
    """Base class of all femtools errors; the CLI prints it as one line and exits non-zero."""


class OptionsError(FemtoolsError, ValueError):
    """An option value is invalid (out of range, inconsistent with another option)."""


class InputError(FemtoolsError, ValueError):
    """Bad input data: the message names the file (or array) and the problem.

    Parameters
    ----------
    path : str or PathLike or None
        The file or directory at fault, or a short name of the array (``"V"``) when no file
        is involved.
    problem : str
        What is wrong, in words a user can act on.
    """

    def __init__(self, path: str | PathLike | None, problem: str):
        self.path = None if path is None else str(path)
        self.problem = problem
        super().__init__(problem if path is None else f"{self.path}: {problem}")


class MeshFormatError(InputError):
    """A mesh file cannot be parsed (truncated, malformed line, bad index)."""


class MeshValidationError(InputError):
    """Mesh arrays are parsed but invalid (shape, dtype, NaN, index range, degenerate faces)."""


class DatasetError(InputError):
    """A dataset on disk does not match its manifest (missing files, wrong counts or shapes)."""


class BundleError(InputError):
    """A femtools model bundle is missing, incomplete or of an unknown format version."""


class NoDataError(InputError):
    """A solve has nothing to fit in the data it was given: no visible pixels, all black or all
    weighted 0, too few pixels for its unknowns. A fit lets such a term drop out, with a warning,
    where a wrong array (shape, NaN) is an error."""
