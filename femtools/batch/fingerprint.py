"""When a batch job is finished: the job's key, as ``femtools build`` keys its stages.

A job's key is the SHA-256 of its *key parts*: the femtools version, the kind and its function,
the job's fields as written in the manifest, its resolved options, fingerprints of its input
files and of the build. A finished job's folder holds them in ``job.json``; a rerun skips a job
whose recorded key equals the new one, and otherwise says why it runs (:func:`rerun_reasons`).

Fingerprints are :func:`femtools.provenance.input_fingerprint` (a file's SHA-256, a folder's
listing of names, sizes and modification times) without the path itself, so moving a build or a
manifest together with its data keeps the keys, while regenerating a frame or rebuilding a stage
changes them. The engine (Dask, process pool, serial) and its options are not part of the key:
results do not depend on them (on one machine ``tests/test_batch.py`` checks that they are
bit-identical; another CPU rounds differently, docs/batch.md).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .. import __version__
from ..errors import InputError
from ..fitting.build import BUILD_FOLDERS
from ..provenance import input_fingerprint
from .kinds import JobKind
from .manifest import Job

__all__ = ["build_fingerprint", "job_key_parts", "rerun_reasons"]



def _content(fp: dict) -> dict:
    return {k: v for k, v in fp.items() if k != "path"}


def build_fingerprint(build_dir: str | os.PathLike) -> dict:
    """Fingerprints of the build folders a fit reads, ``{"model": {...}, ...}``.

    Raises
    ------
    InputError
        Naming the build when it or a required folder is missing (before any worker starts).
    """
    d = Path(build_dir)
    if not d.is_dir():
        raise InputError(d, "build folder does not exist (run `femtools build OUT` first)")
    out = {}
    for name, required in BUILD_FOLDERS.items():
        p = d / name
        if not p.is_dir():
            if required:
                raise InputError(d, f"is not a complete build: no {name}/ folder (run `femtools build`)")
            continue
        out[name] = _content(input_fingerprint(p))
    return out


def job_key_parts(job: Job, kind: JobKind, build_fp: dict) -> dict:
    """What a job's key is made of (recorded in its ``job.json``)."""
    return {
        "femtools_version": __version__,
        "kind": job.kind,
        "function": kind.target,
        "spec": dict(sorted(job.raw.items())),
        "options": job.options,
        "inputs": {name: _content(input_fingerprint(p)) for name, p in sorted(job.paths.items())},
        "build": build_fp,
    }


def _short(v) -> str:
    # every value as JSON (strings quoted, as a manifest spells them), where the build's reasons
    # (pipeline.runner) print scalars bare, as the command line does
    text = json.dumps(v, sort_keys=True, default=str)
    return text if len(text) <= 40 else text[:37] + "..."


def rerun_reasons(old: dict | None, new: dict) -> list[str]:
    """Why a job whose earlier key parts were ``old`` runs again, in plain words."""
    if not isinstance(old, dict):
        return ["no earlier record of its inputs"]
    reasons = []
    if old.get("femtools_version") != new["femtools_version"]:
        reasons.append(f"femtools {old.get('femtools_version')} -> {new['femtools_version']}")
    for part in ("kind", "function"):
        if old.get(part) != new[part]:
            reasons.append(f"{part} {old.get(part)} -> {new[part]}")
    for part, label in (("spec", "field"), ("options", "option")):
        o, n = old.get(part) or {}, new[part]
        for k in sorted(set(o) | set(n)):
            if o.get(k, "(unset)") != n.get(k, "(unset)"):
                reasons.append(f"{label} {k}: {_short(o.get(k, '(unset)'))} -> {_short(n.get(k, '(unset)'))}")
    for k, v in new["inputs"].items():
        if (old.get("inputs") or {}).get(k) != v:
            reasons.append(f"input {k} changed")
    changed = [k for k in sorted(set(old.get("build") or {}) | set(new["build"]))
               if (old.get("build") or {}).get(k) != new["build"].get(k)]
    if changed:
        reasons.append(f"build changed ({', '.join(changed)})")
    return reasons or ["its recorded key differs"]
