"""Provenance written next to every artifact: resolved options, femtools version, inputs.

Each stage has one frozen dataclass of options; :func:`write_options` records it (as the CLI
resolved it) with the femtools version and checksums of the inputs, so an artifact can be
traced and a pipeline can tell whether a stage must rerun.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
from pathlib import Path
from typing import Any, Mapping

from . import __version__
from .atomic import write_json

#: Files larger than this are fingerprinted by size and mtime instead of hashed in full.
HASH_LIMIT_BYTES = 64 * 1024 * 1024


def digest(parts: dict) -> str:
    """SHA-256 of canonical JSON (sorted keys, other objects by ``str``): the resumability key of a
    build stage (:mod:`femtools.pipeline.runner`) and of a batch job (:mod:`femtools.batch.fingerprint`)."""
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


def options_dict(options: Any) -> dict:
    """A JSON-ready dict of a (frozen) options dataclass, tuples as lists, paths as str.

    Nested step options are flattened as the CLI spells them (``dense_max_distance_mm``;
    :func:`femtools.options.flat_fields`), so ``options.json`` maps one to one onto the options
    of the stage's command and of ``femtools build --set``.
    """
    from .options import options_summary

    if not dataclasses.is_dataclass(options):
        raise TypeError(f"expected an options dataclass, got {type(options).__name__}")
    out = {}
    for k, v in options_summary(options).items():
        out[k] = str(v) if isinstance(v, os.PathLike) else v
    return out


def file_checksum(path: str | os.PathLike) -> dict:
    """``{"sha256": ...}`` for files up to :data:`HASH_LIMIT_BYTES`, else a size/mtime stamp."""
    path = Path(path)
    st = path.stat()
    if st.st_size > HASH_LIMIT_BYTES:
        return {"size": st.st_size, "mtime_ns": st.st_mtime_ns}
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return {"sha256": h.hexdigest(), "size": st.st_size}


def input_fingerprint(path: str | os.PathLike) -> dict:
    """Checksum of a file, or of a directory's listing (relative names, sizes, mtimes).

    A directory is fingerprinted by its listing rather than hashed byte for byte: a 1 GB
    dataset would otherwise cost seconds on every run.
    """
    path = Path(path)
    if path.is_file():
        return {"path": str(path), **file_checksum(path)}
    if path.is_dir():
        h = hashlib.sha256()
        n = 0
        for p in sorted(path.rglob("*")):
            if p.is_file():
                st = p.stat()
                h.update(f"{p.relative_to(path)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
                n += 1
        return {"path": str(path), "listing_sha256": h.hexdigest(), "files": n}
    return {"path": str(path), "missing": True}


def provenance(stage: str, options: Any, inputs: Mapping[str, str | os.PathLike] | None = None) -> dict:
    """The provenance record of one stage run (see :func:`write_options`)."""
    return {
        "stage": stage,
        "femtools_version": __version__,
        "python": platform.python_version(),
        "options": options_dict(options),
        "inputs": {k: input_fingerprint(v) for k, v in (inputs or {}).items()},
    }


def write_options(
    directory: str | os.PathLike,
    stage: str,
    options: Any,
    inputs: Mapping[str, str | os.PathLike] | None = None,
    *,
    name: str = "options.json",
) -> Path:
    """Write ``options.json`` (resolved options, version, input checksums) into ``directory``."""
    return write_json(Path(directory) / name, provenance(stage, options, inputs))
