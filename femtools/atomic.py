"""Atomic writes: temp then rename, so a failed stage never leaves a half-written artifact.

A single file is written next to its destination and moved over it with :func:`os.replace`
(atomic on POSIX within one file system). A directory artifact (a model bundle, a dataset) is
built in a sibling temporary directory and swapped in only when complete: an earlier version
survives any failure before the swap.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .writers import TMP_MARK, is_temporary, stale


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _tmp_prefix(path: Path) -> str:
    # The writer's pid is part of the name, so a later write can tell a stale temporary (its
    # process is gone: killed, power cut) from one a live process is still filling.
    return f"{_any_writer_prefix(path)}{os.getpid()}-"


def _any_writer_prefix(path: Path) -> str:
    return f".{path.name}{TMP_MARK}"


def temporaries(path: str | os.PathLike) -> list[Path]:
    """The temporaries of ``path`` in its folder (an atomic write of it under way, or left by a
    writer that died), whichever process made them."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    prefix = _any_writer_prefix(path)
    return [p for p in path.parent.iterdir() if p.name.startswith(prefix)]


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Delete temporaries of ``path`` left by writers that no longer run (a SIGKILLed stage).

    Returns the paths removed. Temporaries of live processes (this one included) are kept.
    """
    removed = []
    for p in temporaries(path):
        if not stale(p.name):
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
        removed.append(p)
    return removed


def _tmp_sibling(path: Path, kind: str) -> Path:
    # mkstemp/mkdtemp create 0600/0700 entries; artifacts are meant to be shared, so give them
    # the modes an ordinary open()/mkdir() would (0666/0777 less the umask).
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    if kind == "dir":
        tmp = Path(tempfile.mkdtemp(prefix=_tmp_prefix(path), dir=path.parent))
        os.chmod(tmp, 0o777 & ~_umask())
        return tmp
    fd, name = tempfile.mkstemp(prefix=_tmp_prefix(path), dir=path.parent)
    os.close(fd)
    os.chmod(name, 0o666 & ~_umask())
    return Path(name)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary file path; on success it replaces ``path``, on error it is removed.

    Use for writers that want a file name (``np.save``, ``h5py.File``, ``scipy.io.savemat``).
    """
    path = Path(path)
    tmp = _tmp_sibling(path, "file")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        if isinstance(exc, OSError) and exc.errno is not None and exc.filename in (None, str(tmp), tmp):
            # a failed write() (disk full) names no file, and the temporary means nothing to a
            # user: name the file being written
            raise OSError(exc.errno, exc.strerror or os.strerror(exc.errno), str(path)) from None
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically and return the path."""
    return write_bytes(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented JSON (numpy scalars and arrays converted) atomically."""
    return write_text(path, json.dumps(obj, indent=2, default=json_default) + "\n")


def save_npy(path: str | os.PathLike, array: np.ndarray) -> Path:
    """Save one array as ``.npy`` atomically (no pickles)."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(array), allow_pickle=False)
    return write_bytes(path, buf.getvalue())


def json_default(o: Any) -> Any:
    """``json.dumps`` default: numpy scalars/arrays to Python, paths to str."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def json_ready(x: Any) -> Any:
    """``x`` for strict JSON: arrays and numpy scalars to Python, NaN and infinities to null, keys to str."""
    if isinstance(x, dict):
        return {str(k): json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_ready(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_ready(x.tolist())
    if isinstance(x, (float, np.floating)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


#: The file of a stage's output that records, under :data:`OUTPUT_KEY`, that femtools wrote the
#: folder, for which stage, and every top-level entry it wrote (the provenance's own file).
OPTIONS_RECORD = "options.json"
#: The same record for folders without an ``options.json`` of their own (reports, datasets).
HIDDEN_RECORD = ".femtools-output.json"
OUTPUT_KEY = "output"


def _swap_target(path: Path) -> Path:
    # OUT given as a symbolic link (``latest -> fit_0412``) is followed: the folder it points to
    # is replaced and the link kept, as a user who made the link expects
    return Path(os.path.realpath(path)) if path.is_symlink() else path


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, *, kind: str | None = None, what: str | None = None,
                     record: str = OPTIONS_RECORD) -> Iterator[Path]:
    """Build a directory artifact in a temporary sibling and swap it in on success.

    Yields the temporary directory to fill. On success an existing ``path`` is replaced (the
    old one is moved aside first and deleted only after the new one is in place); on any
    exception the temporary directory is deleted and ``path`` is left exactly as it was.

    Parameters
    ----------
    path : path-like
        The folder; a symbolic link to a folder is followed (its target is replaced, the link
        kept).
    kind : str, optional
        The writer (a stage's name, ``report``, ``facewarehouse``). The finished folder is stamped
        (:func:`stamp_output`) and an existing one is replaced only when its record says ``kind``
        wrote it and it holds nothing else (:func:`check_replaceable`), checked again at the swap
        so that files added during the run are never deleted. Without ``kind`` only an absent or
        empty folder is replaced.
    what : str, optional
        The output's name for messages (default ``"<kind> output"``).
    record : str
        The JSON file inside the folder holding the record (created when the writer made none).

    Raises
    ------
    InputError
        At the swap, when ``path`` has become something this writer may not replace; the new
        output is then deleted and ``path`` left as it is.
    """
    if Path(path).is_symlink():
        remove_stale_temporaries(path)  # the hidden links earlier versions left beside such a link
    path = _swap_target(Path(path))
    tmp = _tmp_sibling(path, "dir")
    try:
        yield tmp
        if kind is not None:
            stamp_output(tmp, kind, record=record)
        check_replaceable(path, record, what or f"{kind} output", kind=kind or "", record=record)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if path.exists():
        old = _tmp_sibling(path, "dir")
        old.rmdir()
        os.replace(path, old)
    try:
        os.replace(tmp, path)
    except BaseException:
        if old is not None:
            os.replace(old, path)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def stamp_output(directory: str | os.PathLike, kind: str, *, record: str = OPTIONS_RECORD) -> Path:
    """Record in ``directory/record`` that femtools wrote ``directory`` as a ``kind`` output.

    The record (key :data:`OUTPUT_KEY`: ``{"writer": "femtools", "stage": kind, "entries": [...]}``)
    lists every top-level entry, so a later run replaces the folder only while it holds nothing
    else (:func:`check_replaceable`). Other keys of an existing record file are kept.

    Returns
    -------
    Path
        The record file.
    """
    directory = Path(directory)
    p = directory / record
    entries = sorted({e.name for e in directory.iterdir()} | {record})
    meta = read_json(p) if p.is_file() else {}
    if not isinstance(meta, dict):
        raise TypeError(f"{p} is not a JSON object: cannot record the output in it")
    meta[OUTPUT_KEY] = {"writer": "femtools", "stage": kind, "entries": entries}
    return write_json(p, meta)


def check_replaceable(directory: str | os.PathLike, marker: str, what: str, *, kind: str | None = None,
                      record: str = OPTIONS_RECORD) -> Path:
    """Refuse a destination femtools may not write: the up-front check of every output folder.

    Cheap (a listing and one small JSON file), so stages call it before any work. A symbolic
    link is followed to an existing folder; a dangling one, or a link to a file, is refused.

    Parameters
    ----------
    directory : path-like
    marker : str
        A file every output of the writer has (``fit.json``).
    what : str
        The output's name, for the message (``"fit output"``).
    kind : str, optional
        The writer that will replace ``directory`` whole (a stage's name): a non-empty folder is
        accepted only when its ``record`` says femtools wrote it as a ``kind`` output and every
        entry in it is one that run wrote (:func:`stamp_output`). ``""``: only an absent or
        empty folder. None: a folder that is written into, never replaced (``femtools batch``'s
        OUT): it must be empty or hold ``marker``.
    record : str
        The file holding the record (:data:`OPTIONS_RECORD` or :data:`HIDDEN_RECORD`).

    Returns
    -------
    Path
        ``directory`` (a link as given).

    Raises
    ------
    InputError
        Naming ``directory``: a file, a dangling link, someone else's folder (naming its first
        entry), another stage's output, an output holding an entry its run did not write
        (naming it), or an output from before femtools recorded its entries.
    """
    from .errors import InputError

    directory = check_link(directory)
    if not directory.exists():
        return directory
    if not directory.is_dir():
        raise InputError(directory, "output exists and is not a directory")
    names = sorted(p.name for p in directory.iterdir())
    if not names:
        return directory
    if kind is None:
        names = [n for n in names if not is_temporary(n)]  # a writer killed in it left them: no one's data
        if names and not (directory / marker).is_file():
            raise InputError(directory, f"refusing to write into a non-empty directory that is not a {what} "
                                        f"(no {marker}; first entry: {names[0]})")
        return directory
    problem = _not_replaceable(directory, names, marker, what, kind, record)
    if problem:
        raise InputError(directory, f"refusing to replace it: {problem}")
    return directory


def check_link(path: str | os.PathLike) -> Path:
    """``path``, unless it is a dangling symbolic link: InputError naming the link and its target.

    Writing through such a link would fail only at the end, naming an internal temporary.
    """
    from .errors import InputError

    path = Path(path)
    if path.is_symlink() and not path.exists():
        raise InputError(path, f"is a symbolic link to {os.readlink(path)}, which does not exist: "
                               "create that folder or remove the link")
    return path


def final_path(path: str | os.PathLike) -> Path:
    """Where ``path``, inside (nested) temporary folders of atomic writes, will be once swapped in.

    ``.out.femtools-tmp-12-ab/.seq_000.femtools-tmp-12-cd/x.csv`` -> ``out/seq_000/x.csv``: the
    path a message should name (the temporaries mean nothing to a user).
    """
    parts = []
    for part in Path(path).parts:
        while is_temporary(part):  # a temporary of a temporary (a stage run inside a batch job's)
            part = part[1:part.rindex(TMP_MARK)]
        parts.append(part)
    return Path(*parts) if parts else Path(path)


def _not_replaceable(directory: Path, names: list, marker: str, what: str, kind: str, record: str) -> str:
    """Why ``directory`` (non-empty, listing ``names``) may not be replaced by ``kind``; "" if it may."""
    n_more = f" and {len(names) - 1} more" if len(names) > 1 else ""
    loses = f"replacing it would delete {names[0]}{n_more}; move {'them' if n_more else 'it'} or choose another OUT"
    meta = None
    if kind and (directory / record).is_file():
        with contextlib.suppress(OSError, UnicodeDecodeError, ValueError):
            meta = json.loads((directory / record).read_text(encoding="utf-8"))
    out = meta.get(OUTPUT_KEY) if isinstance(meta, dict) else None
    if not kind:
        return f"not empty: {loses}"
    if not (isinstance(out, dict) and out.get("writer") == "femtools" and isinstance(out.get("entries"), list)):
        if isinstance(meta, dict) and "femtools_version" in meta and meta.get("stage", kind) == kind:
            return (f"a {what} written before femtools recorded the entries of its outputs ({record} has no "
                    f"'{OUTPUT_KEY}'), so it may hold files of yours; delete it yourself or choose another OUT")
        if not (directory / marker).is_file():
            return f"not a {what} (no {marker}): {loses}"
        return f"not a {what} written by femtools (it has {marker} but {record} records no femtools {kind} output): {loses}"
    if out.get("stage") != kind:
        return f"a femtools {out.get('stage')} output, not a {what}; choose another OUT"
    wrote = set(out["entries"])
    extra = [n for n in names if n not in wrote]
    if extra:
        more = f" (and {len(extra) - 1} more)" if len(extra) > 1 else ""
        return (f"{extra[0]}{more} was not written by femtools {kind}, and replacing the {what} would delete it; "
                "move it out or choose another OUT")
    return ""


def load_npy(path: str | os.PathLike, *, missing: str = "missing") -> np.ndarray:
    """One ``.npy`` array (the reading counterpart of :func:`save_npy`; no pickles).

    Raises
    ------
    InputError
        Naming the file: ``missing`` (the message when it does not exist) or not a readable array.
    """
    from .errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(path, missing)
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(path, f"not a readable .npy array ({exc})") from None


def read_json(path: str | os.PathLike, *, error: type | None = None) -> Any:
    """Parse a JSON file (the reading counterpart of :func:`write_json`).

    Raises
    ------
    InputError (or ``error``, an InputError subclass)
        Naming the file when it cannot be read or parsed.
    """
    from .errors import InputError

    error = error or InputError
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(path, f"cannot be parsed as JSON ({exc})") from None
