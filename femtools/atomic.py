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


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _tmp_prefix(path: Path) -> str:
    # The writer's pid is part of the name, so a later write can tell a stale temporary (its
    # process is gone: killed, power cut) from one a live process is still filling.
    return f"{_any_writer_prefix(path)}{os.getpid()}-"


def _any_writer_prefix(path: Path) -> str:
    return f".{path.name}.femtools-tmp-"


def temporaries(path: str | os.PathLike) -> list[Path]:
    """The temporaries of ``path`` in its folder (an atomic write of it under way, or left by a
    writer that died), whichever process made them."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    prefix = _any_writer_prefix(path)
    return [p for p in path.parent.iterdir() if p.name.startswith(prefix)]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Delete temporaries of ``path`` left by writers that no longer run (a SIGKILLed stage).

    Returns the paths removed. Temporaries of live processes (this one included) are kept.
    """
    path = Path(path)
    removed = []
    prefix = _any_writer_prefix(path)
    for p in temporaries(path):
        pid_text = p.name[len(prefix):].split("-", 1)[0]
        if not pid_text.isdigit() or _pid_alive(int(pid_text)):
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
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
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


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike) -> Iterator[Path]:
    """Build a directory artifact in a temporary sibling and swap it in on success.

    Yields the temporary directory to fill. On success an existing ``path`` is replaced (the
    old one is moved aside first and deleted only after the new one is in place); on any
    exception the temporary directory is deleted and ``path`` is left exactly as it was.
    """
    path = Path(path)
    tmp = _tmp_sibling(path, "dir")
    try:
        yield tmp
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


def check_replaceable(directory: str | os.PathLike, marker: str, what: str) -> Path:
    """Refuse to let a stage replace ``directory`` unless it is absent, empty or its own output.

    A stage swaps its whole output directory in (:func:`atomic_directory`), so a non-empty
    directory that is not an earlier output of the same stage (someone's data) would be deleted.

    Parameters
    ----------
    directory : path-like
    marker : str
        A file every output of the stage has (``bilinear.json``, ``registration.json``, ...).
    what : str
        The stage's output, for the message (``"model bundle"``).

    Raises
    ------
    InputError
        If ``directory`` is a file, or a non-empty directory without ``marker``.
    """
    from .errors import InputError

    directory = Path(directory)
    if directory.exists():
        if not directory.is_dir():
            raise InputError(directory, "output exists and is not a directory")
        if any(directory.iterdir()) and not (directory / marker).is_file():
            raise InputError(directory, f"refusing to replace a non-empty directory that is not a {what} (no {marker})")
    return directory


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
