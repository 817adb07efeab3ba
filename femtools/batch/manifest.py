"""The batch manifest: which jobs to run (format in docs/batch.md).

A JSON file (``.json``)::

    {
      "format": "femtools.batch.v1",              optional; if given, this value
      "defaults": {"fit": {"max_iterations": 5}}, optional; options per kind, under each job's own
      "jobs": [
        {"id": "s01", "kind": "track", "sequence": "sequences/s01"},
        {"id": "f01", "kind": "fit", "frame": "frames/seq_000", "options": {"level": "2000"}}
      ]
    }

or JSON lines (``.jsonl``): one job object per line, blank lines ignored, no defaults.

Rules, checked all at once (every problem is listed in one :class:`~femtools.errors.InputError`
naming the manifest, the job's number and its id):

- ``id``: letters, digits, ``_ - .``, at most 100 characters, starting with a letter or digit
  (it names the job's folder ``OUT/jobs/<id>/``); unique, ignoring case (folders on macOS and
  Windows would collide).
- ``kind``: one of the kinds the batch knows (:mod:`.kinds`).
- the kind's path fields: non-empty strings; relative paths are resolved against the manifest's
  folder, ``~`` is expanded. A path that does not exist is **not** a manifest error: that job
  fails with the reason when it runs, and the others run.
- ``options``: an object (JSON values), given to the job function over the kind's defaults.
  A kind that declares its options dataclass (``fit``, ``track``: :attr:`.kinds.JobKind.options`)
  has them checked here, in ``defaults`` and in every job: an unknown name (with the nearest
  one, ``did you mean 'level_schedule'?``) or a value the options refuse is a manifest error.
- a kind's frame-number fields (``index`` of ``fit``): whole numbers >= 0.
- no other fields (a misspelt ``"sequnce"`` would otherwise be silently ignored).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from ..errors import InputError
from .kinds import JobKind

__all__ = ["MANIFEST_FORMAT", "Job", "Manifest", "read_manifest", "parse_manifest", "option_problems"]

MANIFEST_FORMAT = "femtools.batch.v1"
ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
#: Problems listed in one error before "... and N more".
MAX_LISTED = 20


@dataclass(frozen=True)
class Job:
    """One validated manifest entry.

    Attributes
    ----------
    id, kind : str
    paths : dict of str -> str
        Path fields resolved to absolute paths.
    raw : dict
        Path and other fields as written in the manifest (the fingerprint uses these, so a
        manifest moved with its data does not rerun its jobs).
    fields : dict
        The kind's other fields, as written.
    options : dict
        The kind's defaults with the job's own options over them.
    number : int
        1-based position in the manifest (the line number of a ``.jsonl``).
    """

    id: str
    kind: str
    paths: dict
    raw: dict
    fields: dict
    options: dict
    number: int

    def spec(self) -> dict:
        """The ``job`` dict the kind's function receives."""
        return {"id": self.id, "kind": self.kind, **self.paths, **self.fields, "options": dict(self.options)}


@dataclass(frozen=True)
class Manifest:
    """A validated manifest: its file, its jobs in order, and the per-kind defaults."""

    path: Path
    jobs: tuple
    defaults: dict

    def job(self, job_id: str) -> Job:
        return next(j for j in self.jobs if j.id == job_id)


def _json_value(v) -> bool:
    try:
        json.dumps(v, allow_nan=False)
    except (TypeError, ValueError):
        return False
    return True


def _resolve(base: Path, text: str) -> str:
    p = Path(os.path.expanduser(text))
    return str(p if p.is_absolute() else (base / p).resolve())


def _check_job(entry, number: int, kinds: Mapping[str, JobKind], defaults: dict, base: Path,
               problems: list, bad_defaults: set = frozenset()) -> Job | None:
    where = f"job {number}"
    if not isinstance(entry, dict):
        problems.append(f"{where}: is a {type(entry).__name__}, expected an object")
        return None
    job_id = entry.get("id")
    if not isinstance(job_id, str) or not ID_RE.match(job_id):
        problems.append(f"{where}: id {job_id!r} must be letters, digits, '_', '-', '.' (at most 100, starting with "
                        "a letter or digit): it names the job's folder")
        return None
    where = f"job {number} ({job_id!r})"
    kind = entry.get("kind")
    if kind not in kinds:
        problems.append(f"{where}: kind {kind!r} is not one of {', '.join(sorted(kinds))}")
        return None
    k = kinds[kind]
    n0 = len(problems)
    extra = sorted(set(entry) - set(k.allowed))
    if extra:
        problems.append(f"{where}: unknown field{'s' if len(extra) > 1 else ''} {', '.join(map(repr, extra))} "
                        f"(a {kind} job has {', '.join(k.allowed)})")
    paths, raw = {}, {}
    for name in (*k.paths, *k.optional_paths):
        if name not in entry:
            if name in k.paths:
                problems.append(f"{where}: no {name!r} (the path of its input)")
            continue
        v = entry[name]
        if not isinstance(v, str) or not v.strip():
            problems.append(f"{where}: {name!r} must be a non-empty path string, got {v!r}")
            continue
        raw[name] = v
        paths[name] = _resolve(base, v)
    fields = {n: entry[n] for n in k.fields if n in entry}
    for n, v in fields.items():
        if not _json_value(v):
            problems.append(f"{where}: {n!r} is not a JSON value")
        elif n in k.index_fields and (not isinstance(v, int) or isinstance(v, bool) or v < 0):
            problems.append(f"{where}: {n!r} must be a frame number (a whole number >= 0), got {v!r}")
    own = entry.get("options", {})
    if not isinstance(own, dict):
        problems.append(f"{where}: options must be an object, got {type(own).__name__}")
        own = {}
    elif not _json_value(own):
        problems.append(f"{where}: options hold a value that is not JSON (NaN or infinity)")
    else:  # the defaults' own problems are listed once, under defaults
        merged = own if kind in bad_defaults else {**defaults.get(kind, {}), **own}
        problems += [f"{where}: {p}" for p in option_problems(k, merged)]
    if len(problems) > n0:
        return None
    return Job(id=job_id, kind=kind, paths=paths, raw={**raw, **fields}, fields=fields,
               options={**defaults.get(kind, {}), **own}, number=number)


def _check_defaults(defaults, kinds: Mapping[str, JobKind], problems: list) -> tuple[dict, set]:
    """The valid defaults per kind, and the kinds whose defaults hold bad options."""
    if not isinstance(defaults, dict):
        problems.append(f"defaults: must be an object of kind -> options, got {type(defaults).__name__}")
        return {}, set()
    out, bad = {}, set()
    for kind, opts in defaults.items():
        if kind not in kinds:
            problems.append(f"defaults: kind {kind!r} is not one of {', '.join(sorted(kinds))}")
        elif not isinstance(opts, dict) or not _json_value(opts):
            problems.append(f"defaults: options of {kind!r} must be an object of JSON values")
        else:
            found = option_problems(kinds[kind], opts)
            problems += [f"defaults: {p}" for p in found]
            if found:
                bad.add(kind)
            out[kind] = opts
    return out, bad


def option_problems(kind: JobKind, options: dict) -> list[str]:
    """What is wrong with ``options`` for ``kind`` (empty when it declares no options dataclass).

    Unknown names first, each with the nearest known one; then, if every name is known, what
    building the dataclass refused (a value that does not parse, or that its checks reject).
    """
    cls = kind.options_type() if options else None
    if cls is None:
        return []
    import difflib

    from ..errors import OptionsError
    from ..options import build_options, flat_fields

    names = [f.name for f in flat_fields(cls)]
    unknown = []
    for n in options:
        if n not in names:
            near = difflib.get_close_matches(n, names, n=1, cutoff=0.75)
            unknown.append(f"{kind.name} has no option {n!r}" + (f"; did you mean {near[0]!r}?" if near else ""))
    if unknown:
        return unknown
    nulls = [f"option {n!r}: null is not a value (leave the option out for its default)"
             for n, v in options.items() if v is None]
    if nulls:  # coerce would read it as the text 'None'
        return nulls
    try:
        build_options(cls, options, where=lambda n: f"option {n!r}")
    except OptionsError as exc:
        return [str(exc)]
    return []


def parse_manifest(doc, path: str | os.PathLike, kinds: Mapping[str, JobKind], *,
                   numbers: list | None = None) -> Manifest:
    """Validate a parsed manifest (a dict, or the list of a ``.jsonl``'s jobs).

    Parameters
    ----------
    doc : dict or list
    path : path-like
        The manifest file: messages name it and relative paths resolve against its folder.
    kinds : mapping of name -> JobKind
    numbers : list of int, optional
        The number shown for each job (a ``.jsonl``'s line numbers); default 1, 2, ...

    Raises
    ------
    InputError
        Naming ``path`` and listing every problem (``job 3 ('f02'): no 'frame' ...``).
    """
    path = Path(path)
    problems: list[str] = []
    defaults: dict = {}
    bad_defaults: set = set()
    if isinstance(doc, dict):
        unknown = sorted(set(doc) - {"format", "defaults", "jobs"})
        if unknown:
            problems.append(f"unknown top-level field{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} "
                            "(a manifest has format, defaults, jobs)")
        if "format" in doc and doc["format"] != MANIFEST_FORMAT:
            problems.append(f"format {doc['format']!r} is not {MANIFEST_FORMAT!r}")
        defaults, bad_defaults = _check_defaults(doc.get("defaults", {}), kinds, problems)
        if "jobs" not in doc:
            raise InputError(path, "; ".join(["has no 'jobs' list", *problems]))
        entries = doc["jobs"]
    else:
        entries = doc
    if not isinstance(entries, list):
        raise InputError(path, f"'jobs' must be a list, got {type(entries).__name__}")
    if not entries:
        raise InputError(path, "lists no jobs")
    numbers = numbers or list(range(1, len(entries) + 1))
    jobs, seen = [], {}
    base = path.resolve().parent
    for number, entry in zip(numbers, entries):
        job = _check_job(entry, number, kinds, defaults, base, problems, bad_defaults)
        if job is None:
            continue
        other = seen.get(job.id.lower())
        if other is not None:
            same = "the same id" if other[1] == job.id else f"the id {other[1]!r}, differing only in case"
            problems.append(f"job {number} ({job.id!r}): job {other[0]} has {same} (ids name folders)")
            continue
        seen[job.id.lower()] = (number, job.id)
        jobs.append(job)
    if problems:
        shown = problems[:MAX_LISTED] + ([f"... and {len(problems) - MAX_LISTED} more"] if len(problems) > MAX_LISTED
                                          else [])
        head = "1 problem" if len(problems) == 1 else f"{len(problems)} problems"
        raise InputError(path, f"invalid batch manifest, {head}: " + "; ".join(shown))
    return Manifest(path=path, jobs=tuple(jobs), defaults=defaults)


def read_manifest(path: str | os.PathLike, kinds: Mapping[str, JobKind]) -> Manifest:
    """Read and validate a manifest (``.json`` or ``.jsonl``; rules in the module docstring).

    Raises
    ------
    InputError
        Naming the file: missing, unparsable (with the line), or invalid (every problem listed).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "batch manifest does not exist")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot be read ({exc})") from None
    if path.suffix.lower() == ".jsonl":
        entries, numbers = [], []
        for i, line in enumerate(text.splitlines(), 1):
            if not line.strip():
                continue
            try:
                entries.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise InputError(path, f"line {i} is not JSON ({exc.msg} at column {exc.colno})") from None
            numbers.append(i)
        return parse_manifest(entries, path, kinds, numbers=numbers)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(path, f"is not JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    if not isinstance(doc, dict):
        raise InputError(path, f"must be a JSON object with a 'jobs' list (or a .jsonl file), got {type(doc).__name__}")
    return parse_manifest(doc, path, kinds)
