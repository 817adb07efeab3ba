"""The model bundle: a directory of ``.npy`` arrays described by ``bilinear.json``.

Format (version 1; documented in ``docs/bundle.md``)::

    bundle/bilinear.json    format name + version, dims, units, array table (file, shape,
                            dtype, sha256), tester names, build info, femtools version
    bundle/<array>.npy      one plain .npy per array (no pickles), memory-mappable
    bundle/options.json     provenance of the build (femtools.provenance.write_options)

Written with :func:`femtools.atomic.atomic_directory`, so an interrupted save leaves the
previous bundle untouched.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .. import __version__
from ..atomic import atomic_directory, check_replaceable, read_json, write_json
from ..errors import BundleError
from ..provenance import write_options
from .bilinear import BilinearModel, BuildOptions

__all__ = ["FORMAT", "FORMAT_VERSION", "save_bundle", "load_bundle", "write_bundle_files"]

FORMAT = "femtools-bilinear"
FORMAT_VERSION = 1
META = "bilinear.json"

#: array name -> (required, expected dtype, shape pattern over symbols K, L, I, E, n3, m, q, k, t)
_ARRAYS: dict[str, tuple[bool, str, tuple]] = {
    "core": (True, "float32", ("K", "L", "n3")),
    "U_id": (True, "float64", ("I", "K")),
    "U_exp": (True, "float64", ("E", "L")),
    "sv_id": (True, "float64", ("I",)),
    "sv_exp": (True, "float64", ("E",)),
    "mu_alpha": (True, "float64", ("K",)),
    "sigma_alpha": (True, "float64", ("K",)),
    "mu_beta": (True, "float64", ("L",)),
    "sigma_beta": (True, "float64", ("L",)),
    "faces": (True, "int64", ("m", 3)),
    "template_faces": (False, "int64", ("q", "k")),
    "uv": (False, "float64", ("t", 2)),
    "faces_uv": (False, "int64", ("q", "k")),
}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def write_bundle_files(
    directory: str | os.PathLike,
    model: BilinearModel,
    *,
    options: Any = None,
    inputs: Mapping[str, str | os.PathLike] | None = None,
    stage: str = "build-model",
) -> Path:
    """Write the bundle's files into an existing (temporary) directory; not atomic by itself.

    For stages assembling a larger directory inside their own ``atomic_directory``;
    everyone else calls :func:`save_bundle`. Returns the path of ``bilinear.json``.
    """
    directory = Path(directory)
    table = {}
    for name, (required, dtype, _) in _ARRAYS.items():
        a = getattr(model, name)
        if a is None:
            continue
        path = directory / f"{name}.npy"
        np.save(path, np.asarray(a, dtype=dtype), allow_pickle=False)
        table[name] = {"file": path.name, "shape": list(a.shape), "dtype": dtype,
                       "bytes": path.stat().st_size, "sha256": _sha256(path)}
    if options is None:
        opts = model.build_info.get("options", {})
        options = BuildOptions(**{k: v for k, v in opts.items() if k in BuildOptions.__dataclass_fields__})
    write_options(directory, stage, options, inputs)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "femtools_version": __version__,
        "units": "mm",
        "vertex_layout": "core[:, :, 3*v + c] is coordinate c (x, y, z) of vertex v",
        "mean_subtracted": False,
        "n_vertices": model.n_vertices,
        "n_identities": model.n_identities,
        "n_expressions": model.n_expressions,
        "id_dims": model.id_dims,
        "exp_dims": model.exp_dims,
        "n_faces": int(len(model.faces)),
        "arrays": table,
        "tester_names": list(model.tester_names),
        "build_info": model.build_info,
    }
    return write_json(directory / META, meta)


def save_bundle(
    path: str | os.PathLike,
    model: BilinearModel,
    *,
    options: Any = None,
    inputs: Mapping[str, str | os.PathLike] | None = None,
) -> Path:
    """Save ``model`` as a bundle directory at ``path`` atomically (replacing an old bundle).

    Parameters
    ----------
    path : path-like
        Bundle directory.
    model : BilinearModel
    options : options dataclass or None
        Recorded in ``options.json`` (default: the :class:`BuildOptions` in ``build_info``).
    inputs : mapping of name -> path or None
        Input files / directories fingerprinted into ``options.json``.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    # recorded as a build-model output (its options.json), so either writer may replace the other's
    check_replaceable(path, META, "model bundle", kind="build-model")
    with atomic_directory(path, kind="build-model", what="model bundle") as tmp:
        write_bundle_files(tmp, model, options=options, inputs=inputs)
    return path


def _read_meta(path: Path) -> dict:
    meta_path = path / META
    if not path.is_dir():
        raise BundleError(path, "bundle directory does not exist")
    if not meta_path.is_file():
        raise BundleError(meta_path, "missing: not a femtools model bundle")
    meta = read_json(meta_path, error=BundleError)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise BundleError(meta_path, f"format is {meta.get('format') if isinstance(meta, dict) else None!r}, expected {FORMAT!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise BundleError(meta_path, f"format version {meta.get('format_version')!r} is not supported "
                          f"(this femtools reads version {FORMAT_VERSION})")
    for key in ("n_vertices", "n_identities", "n_expressions", "id_dims", "exp_dims", "arrays"):
        if key not in meta:
            raise BundleError(meta_path, f"missing field {key!r}")
    return meta


def load_bundle(path: str | os.PathLike, *, mmap: bool = False, verify: bool = False) -> BilinearModel:
    """Load a bundle written by :func:`save_bundle`.

    Parameters
    ----------
    path : path-like
        Bundle directory.
    mmap : bool
        Memory-map the arrays read-only instead of reading them.
    verify : bool
        Check every file's sha256 against ``bilinear.json`` (reads every byte).

    Returns
    -------
    BilinearModel

    Raises
    ------
    BundleError
        Naming the file: missing, unreadable or corrupt, checksum mismatch, wrong format or
        version, dtype or shape inconsistent with the bundle's dims.
    """
    path = Path(path)
    meta = _read_meta(path)
    sym = {"K": meta["id_dims"], "L": meta["exp_dims"], "I": meta["n_identities"],
           "E": meta["n_expressions"], "n3": 3 * meta["n_vertices"]}
    arrays: dict[str, np.ndarray | None] = {}
    for name, (required, dtype, pattern) in _ARRAYS.items():
        entry = meta["arrays"].get(name)
        if entry is None:
            if required:
                raise BundleError(path / META, f"array {name!r} is not listed")
            arrays[name] = None
            continue
        f = path / str(entry.get("file", f"{name}.npy"))
        if not f.is_file():
            raise BundleError(f, "missing bundle file")
        if verify and entry.get("sha256") != _sha256(f):
            raise BundleError(f, "sha256 does not match bilinear.json (file changed or corrupt)")
        try:
            a = np.load(f, mmap_mode="r" if mmap else None, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise BundleError(f, f"corrupt .npy ({exc})") from None
        if str(a.dtype) != dtype:
            raise BundleError(f, f"dtype {a.dtype}, expected {dtype}")
        if a.ndim != len(pattern):
            raise BundleError(f, f"shape {a.shape}, expected {len(pattern)} dimensions")
        for size, p in zip(a.shape, pattern):
            if isinstance(p, int):
                ok = size == p
            elif p in sym:
                ok = size == sym[p]
            else:  # free symbol (m, q, k, t): bind on first use, then must agree
                ok = sym.setdefault(p, size) == size
            if not ok:
                raise BundleError(f, f"shape {a.shape} does not match the bundle "
                                  f"(expected {tuple(sym.get(q, q) for q in pattern)})")
        arrays[name] = a
    if (arrays["uv"] is None) != (arrays["faces_uv"] is None):
        raise BundleError(path / META, "uv and faces_uv must both be present or both absent")
    try:
        return BilinearModel(**arrays, tester_names=tuple(meta.get("tester_names", ())),
                             build_info=dict(meta.get("build_info", {})))
    except Exception as exc:  # the model's own validation (index ranges)
        raise BundleError(path, f"inconsistent bundle: {exc}") from None
