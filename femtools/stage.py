"""The stage skeleton: what every femtools stage does before and after its paper steps.

A stage body reads as its steps; :func:`run_stage` owns the rest::

    with run_stage("uv", out_dir, options, UVOptions, marker=UV_JSON, what="uv output",
                   steps=("read", "unwrap", "bake"), progress=progress) as run:
        with run.step("read"):
            ...                                  # read inputs (errors leave nothing behind)
        run.inputs.update(donor=donor_path)      # fingerprinted into options.json
        with run.step("unwrap"):
            ...
        save_npy(run.tmp / "donor_uv.npy", uv)   # write into the temporary directory
        run.write_report(report)                 # qa/index.html
    # here out_dir has been swapped in whole, with options.json beside the artifacts

It checks the options' type (``None`` gives the defaults), refuses a destination it may not
replace (:func:`check_output`: only an absent or empty folder, or an earlier output of the same
stage that femtools wrote and that holds nothing else, is replaced), builds the output in a
temporary sibling that is swapped in only when the body finished (:func:`femtools.atomic.atomic_directory`), times each
declared step and reports ``progress(done, total, label)``, and writes ``options.json``
(:func:`femtools.provenance.write_options`) with the resolved options and input fingerprints.

Results derive from :class:`StageResult`, whose :meth:`StageResult.summary` is the one source
of the headline figures the CLI prints, ``pipeline.json`` records and the build report shows.
"""

from __future__ import annotations

import contextlib
import errno
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

from .atomic import atomic_directory, check_replaceable
from .errors import OptionsError

__all__ = ["StageRun", "StageResult", "run_stage", "resolve_options", "record_path", "resolve_recorded", "open_output",
           "check_output", "BUILD_DIRS"]

#: The folder of each stage's output inside a ``femtools build`` folder: the build's layout, which
#: the pipeline writes (``femtools.pipeline.stages``) and synth-frames and the fitter read. Here,
#: below all of them, so that none imports the pipeline for it.
BUILD_DIRS = {"synth": "synthetic", "build-model": "model", "register": "register", "transfer": "transfer", "uv": "uv",
              "sample": "sample", "semantics": "semantics", "decimate": "pyramid"}


def resolve_options(options: Any, options_type: type) -> Any:
    """``options``, or the defaults of ``options_type`` when None; any other type, or a numeric
    value outside its declared range (:func:`femtools.options.check_options`), is an error."""
    if options is None:
        return options_type()
    if not isinstance(options, options_type):
        raise OptionsError(f"options must be {options_type.__name__}, got {type(options).__name__}")
    from .options import check_options

    check_options(options)
    return options


def record_path(path: str | os.PathLike, artifact_dir: str | os.PathLike) -> str:
    """How an artifact records an input path: relative to the artifact's own folder.

    A build folder can then be moved or read from any working directory: the recorded path is
    resolved against the artifact's location by :func:`resolve_recorded`. Paths on another
    file-system root (no relative form) are recorded absolute.
    """
    target = Path(path).resolve()
    try:
        return os.path.relpath(target, Path(artifact_dir).resolve())
    except ValueError:
        return str(target)


def resolve_recorded(artifact_dir: str | os.PathLike, recorded: str) -> Path:
    """The path an artifact recorded (:func:`record_path`), resolved against the artifact's folder.

    Older artifacts recorded paths as typed (relative to where the command ran); those resolve
    against the artifact's folder first and, failing that, are returned as recorded.
    """
    p = Path(recorded)
    if p.is_absolute():
        return p
    here = (Path(artifact_dir) / p).resolve()
    return here if here.exists() or not p.exists() else p


def open_output(directory: str | os.PathLike, marker: str, stage: str, *, what: str | None = None,
                json_record: bool = True) -> tuple[Path, dict | None]:
    """The prologue of every ``read_<stage>``: the folder exists and holds the stage's marker.

    Parameters
    ----------
    directory : path-like
    marker : str
        The file every output of the stage has.
    stage : str
        The stage's command (``transfer``), for the message's "run `femtools transfer` first".
    what : str, optional
        The output's name in messages (default ``"<stage> output"``).
    json_record : bool
        The marker is a JSON object, returned parsed (else None is returned).

    Returns
    -------
    (Path, dict or None)

    Raises
    ------
    InputError
        Naming the folder when it does not exist or is not such an output, or the marker when
        it is not a JSON object.
    """
    from .atomic import read_json
    from .errors import InputError

    d = Path(directory)
    what = what or f"{stage} output"
    if not d.is_dir():
        raise InputError(d, f"{stage} directory does not exist: run `femtools {stage}` first")
    p = d / marker
    if not p.is_file():
        raise InputError(d, f"not a {what} (no {marker}): run `femtools {stage}` first")
    if not json_record:
        return d, None
    meta = read_json(p)
    if not isinstance(meta, dict):
        raise InputError(p, "is not a JSON object")
    return d, meta


@dataclass
class StageRun:
    """The state of one stage run, handed to the stage body by :func:`run_stage`.

    Attributes
    ----------
    name : str
        The stage's CLI name (``uv``), recorded in ``options.json``.
    out_dir : Path
        The final output directory (absent or an earlier output until the swap).
    tmp : Path
        The temporary directory the body writes into.
    options : options dataclass
        The resolved options.
    seconds : dict
        Wall time per step (s, rounded to ms) and, after the body, ``total``.
    inputs : dict of str -> path
        Files and folders the stage read, fingerprinted into ``options.json``.
    warnings : list of str
    """

    name: str
    out_dir: Path
    tmp: Path
    options: Any
    steps: tuple
    progress: Callable[..., None] | None = None
    seconds: dict = field(default_factory=dict)
    inputs: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    _t0: float = field(default_factory=time.perf_counter)

    @contextlib.contextmanager
    def step(self, label: str) -> Iterator[None]:
        """Time one declared step and report progress when it ends."""
        if label not in self.steps:
            raise ValueError(f"stage {self.name}: undeclared step {label!r} (declared: {self.steps})")
        t = time.perf_counter()
        yield
        self.seconds[label] = round(time.perf_counter() - t, 3)
        if self.progress is not None:
            self.progress(self.steps.index(label) + 1, len(self.steps), label)

    def final(self, name: str) -> Path:
        """Where ``name`` (relative to the output) will be once the output is swapped in."""
        return self.out_dir / name

    def write_report(self, report, subdir: str = "qa") -> Path:
        """Write a :class:`femtools.reporting.Report` into ``tmp/subdir``; returns its final path."""
        (self.tmp / subdir).mkdir(exist_ok=True)
        report.write_contents(self.tmp / subdir)
        return self.final(f"{subdir}/index.html")

    def record(self, path: str | os.PathLike) -> str:
        """``path`` as this stage's output records it (relative to ``out_dir``)."""
        return record_path(path, self.out_dir)

    def elapsed(self) -> float:
        """Seconds since the run started."""
        return round(time.perf_counter() - self._t0, 3)


@contextlib.contextmanager
def run_stage(
    name: str,
    out_dir: str | os.PathLike,
    options: Any,
    options_type: type,
    *,
    marker: str,
    what: str,
    steps: tuple = (),
    progress: Callable[..., None] | None = None,
    inputs: Mapping[str, str | os.PathLike] | None = None,
    write_provenance: bool = True,
) -> Iterator[StageRun]:
    """Run a stage body with the shared prologue and epilogue (see the module docstring).

    Parameters
    ----------
    name : str
        The stage's CLI name.
    out_dir : path-like
        The output directory, created or replaced as a whole.
    options : options dataclass or None
        Checked to be an ``options_type`` (None: its defaults).
    marker : str
        A file every output of this stage has (named when a folder without it is refused).
    what : str
        The output's name for messages (``"uv output"``).
    steps : tuple of str
        The step labels in order (progress is reported as ``k / len(steps)``).
    progress : callable(done, total, label) or None
    inputs : mapping, optional
        Inputs known up front (more can be added to ``run.inputs`` in the body).
    write_provenance : bool
        Write ``options.json`` (a stage whose output format carries it itself may say no).

    Yields
    ------
    StageRun

    Raises
    ------
    OptionsError
        Options of the wrong type.
    InputError
        A destination it may not replace (:func:`check_output`); anything the body raises
        propagates, and then ``out_dir`` is left exactly as it was.
    OSError
        A full disk (ENOSPC, EDQUOT), naming the file of ``out_dir`` being written.
    """
    options = resolve_options(options, options_type)
    out = check_output(out_dir, name, marker=marker, what=what)
    try:
        with atomic_directory(out, kind=name, what=what) as tmp:
            run = StageRun(name=name, out_dir=out, tmp=tmp, options=options, steps=tuple(steps), progress=progress,
                           inputs=dict(inputs or {}))
            yield run
            run.seconds["total"] = run.elapsed()
            if write_provenance:
                from .provenance import write_options

                write_options(tmp, name, options, run.inputs)
    except OSError as exc:
        if exc.errno not in _NO_SPACE:
            raise
        raise _no_space(exc, out) from None


#: A full disk or quota: reported naming the output being written (not the internal temporary).
_NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def _no_space(exc: OSError, out: Path) -> OSError:
    """``exc`` naming the file of ``out`` being written (``out`` itself when the write named none)."""
    from .atomic import final_path

    where = out if exc.filename is None else final_path(exc.filename)
    return OSError(exc.errno, f"{os.strerror(exc.errno).lower()} while writing it ({out} was left as it was)",
                   str(where))


def check_output(out_dir: str | os.PathLike, stage: str, *, marker: str, what: str) -> Path:
    """The up-front check of a stage's output folder, before any expensive work.

    :func:`run_stage` calls it first; a stage command that computes before entering
    :func:`run_stage` calls it at its very start. ``out_dir`` may be absent, empty, or an earlier
    output of ``stage`` written by femtools and holding only the entries that run wrote (its
    ``options.json`` records them; :func:`femtools.atomic.stamp_output`). A symbolic link to such
    a folder is followed: its target is replaced, the link kept.

    Raises
    ------
    InputError
        Naming ``out_dir``: a file, a dangling symbolic link, someone else's folder, another
        stage's output, an output holding a file its run did not write (named), an output from
        before femtools recorded its entries. Nothing is deleted or written.
    """
    return check_replaceable(Path(out_dir), marker, what, kind=stage)


@dataclass(frozen=True)
class StageResult:
    """Base of every stage's typed result.

    Subclasses add their own fields and implement :meth:`summary`.

    Attributes
    ----------
    out_dir : Path
    seconds : dict
        Wall time per step and ``total``.
    warnings : tuple of str
    """

    out_dir: Path
    seconds: dict
    warnings: tuple

    def summary(self) -> dict:
        """The headline figures (JSON-ready): printed by the CLI, kept in ``pipeline.json``."""
        raise NotImplementedError(f"{type(self).__name__}.summary")
