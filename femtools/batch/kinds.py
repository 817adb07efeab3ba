"""Job kinds: what a manifest's ``"kind"`` runs, resolved lazily by import path.

A kind is a function ``fn(build: FitBuild, job: dict, out_dir: Path) -> dict``: it fits or
tracks what ``job`` names, writes its artifacts into ``out_dir`` (a temporary folder swapped in
as ``OUT/jobs/<id>/`` when the function returns) and returns a JSON-ready summary. ``job`` is
the manifest entry with its paths resolved: ``{"id", "kind", <path fields> (absolute, str),
<other declared fields>, "options": dict}``.

The functions are imported on the worker, when a job of the kind runs, so a kind whose module
is missing (not installed on that machine, not written yet) fails those jobs with the reason
and the other kinds still run. :data:`DEFAULT_KINDS` holds ``fit`` and ``track``; a caller adds
or replaces kinds with the ``kinds=`` argument of :func:`femtools.batch.batch_stage` (a mapping
of name to :class:`JobKind`, to an import path ``"package.module:function"`` or to a function).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, is_dataclass, replace
from typing import Callable, Mapping

from ..errors import FemtoolsError, OptionsError

__all__ = ["JobKind", "JobKindError", "DEFAULT_KINDS", "resolve_kinds"]


class JobKindError(FemtoolsError):
    """A job kind's function cannot be imported or is not callable."""


@dataclass(frozen=True)
class JobKind:
    """One kind of batch job.

    Attributes
    ----------
    name : str
        The manifest's ``"kind"``.
    function : str or callable
        ``"package.module:function"`` (imported when a job runs) or the function itself (it must
        pickle by reference to reach process and Dask workers: a module-level function).
    paths : tuple of str
        Required fields that are input paths: resolved against the manifest's folder, checked to
        exist before the function runs (a missing one fails that job, naming it), and
        fingerprinted (a changed input reruns the job).
    optional_paths : tuple of str
        Path fields a job may give.
    fields : tuple of str
        Other fields a job may give (passed through as written).
    index_fields : tuple of str
        Those of ``fields`` that are frame numbers: whole numbers >= 0, checked with the manifest
        (whether the frame exists is known only when the job opens its input).
    help : str
        One line for docs and messages.
    options : str or type, optional
        The options dataclass the function builds a job's ``options`` into (flat names, as
        :func:`femtools.options.build_options`), as ``"package.module:Class"`` or the class: the
        manifest check then refuses unknown names and bad values before any job starts. None:
        the options are the function's own business.
    """

    name: str
    function: str | Callable
    paths: tuple = ()
    optional_paths: tuple = ()
    fields: tuple = ()
    help: str = ""
    options: str | type | None = None
    index_fields: tuple = ()

    @property
    def target(self) -> str:
        """The function as ``module:qualname`` (part of every job's fingerprint)."""
        if isinstance(self.function, str):
            return self.function
        return f"{getattr(self.function, '__module__', '?')}:{getattr(self.function, '__qualname__', repr(self.function))}"

    @property
    def allowed(self) -> tuple:
        """Every field a job of this kind may have."""
        return ("id", "kind", "options", *self.paths, *self.optional_paths, *self.fields)

    def load(self) -> Callable:
        """The job function (imported now if given by path).

        Raises
        ------
        JobKindError
            Naming the kind and the import path: a missing module or attribute, or not callable.
        """
        fn = self.function
        if isinstance(fn, str):
            module, _, attr = fn.partition(":")
            try:
                mod = importlib.import_module(module)
            except ImportError as exc:
                raise JobKindError(f"job kind {self.name!r} is not available here: cannot import {module} ({exc})") from None
            try:
                fn = getattr(mod, attr)
            except AttributeError:
                raise JobKindError(f"job kind {self.name!r} is not available here: {module} has no {attr!r}") from None
        if not callable(fn):
            raise JobKindError(f"job kind {self.name!r}: {self.target} is not callable")
        return fn

    def options_type(self) -> type | None:
        """The options dataclass (imported now if given by path), or None when there is none or
        its module cannot be imported here (the kind's jobs then fail with the reason when they
        run, as a missing function does)."""
        cls = self.options
        if isinstance(cls, str):
            module, _, attr = cls.partition(":")
            try:
                cls = getattr(importlib.import_module(module), attr)
            except (ImportError, AttributeError):
                return None
        return cls if isinstance(cls, type) and is_dataclass(cls) else None


#: The kinds every batch knows (issue 10): one-frame fits and sequence tracking.
DEFAULT_KINDS: dict[str, JobKind] = {
    "fit": JobKind("fit", "femtools.fitting.fit_stage:fit_job", paths=("frame",),
                   optional_paths=("landmarks", "intrinsics"), fields=("index", "fx", "fy", "cx", "cy"),
                   index_fields=("index",), options="femtools.fitting.fit:FitOptions",
                   help="fit the model to one RGB-D frame (femtools fit): frame, the frame number index within it, "
                        "a landmarks file, the camera (intrinsics file, fx, fy, cx, cy)"),
    "track": JobKind("track", "femtools.tracking.stage:track_job", paths=("sequence",),
                     optional_paths=("landmarks", "intrinsics"), fields=("fx", "fy", "cx", "cy"),
                     options="femtools.tracking.options:TrackOptions",
                     help="track expressions over an RGB-D sequence (femtools track): sequence, a landmarks file, "
                          "the camera (intrinsics file, fx, fy, cx, cy)"),
}


def _check_spec(name: str, function: str) -> None:
    module, sep, attr = function.partition(":")
    if not (sep and module and attr):
        raise OptionsError(f"job kind {name!r}: {function!r} is not an import path 'package.module:function'")


def resolve_kinds(kinds: Mapping[str, JobKind | str | Callable] | None = None) -> dict[str, JobKind]:
    """:data:`DEFAULT_KINDS` with ``kinds`` added or replacing them.

    Parameters
    ----------
    kinds : mapping of name -> JobKind, ``"module:function"`` or callable, optional
        A string or callable becomes a kind without path fields.

    Raises
    ------
    OptionsError
        A value of another type, or a string that is not ``module:function``.
    """
    out = dict(DEFAULT_KINDS)
    for name, k in (kinds or {}).items():
        if not isinstance(name, str) or not name:
            raise OptionsError(f"job kind names are non-empty strings, got {name!r}")
        if isinstance(k, JobKind):
            if isinstance(k.function, str):
                _check_spec(name, k.function)
            out[name] = k if k.name == name else replace(k, name=name)
        elif isinstance(k, str):
            _check_spec(name, k)
            out[name] = JobKind(name, k)
        elif callable(k):
            out[name] = JobKind(name, k)
        else:
            raise OptionsError(f"job kind {name!r}: expected a JobKind, 'module:function' or a function, "
                               f"got {type(k).__name__}")
    return out
