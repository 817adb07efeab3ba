"""The ``build-model`` stage's artifact contract: its file names and :func:`read_model`.

The output of ``femtools build-model`` is a model bundle (``docs/bundle.md``; format and array
files owned by :mod:`femtools.model.bundle`) with the build's QA report in ``qa/``. Other stages
and the pipeline read it only through :func:`read_model`.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import InputError
from .bundle import META

__all__ = ["MODEL_FILES", "MODEL_JSON", "read_model"]

#: artifact name -> file name inside a build-model output (the arrays are listed in ``bilinear.json``)
MODEL_FILES = {
    "meta": META,
    "options": "options.json",
    "report": "qa/index.html",
    "recon_qa": "qa/recon_qa.json",
    # (n, 2) float64: mean and max reconstruction error over the training meshes, per vertex, mm
    "per_vertex_error": "qa/per_vertex_error_mm.npy",
}
#: the record every model bundle has (the stage's marker)
MODEL_JSON = META


def read_model(directory: str | os.PathLike, *, mmap: bool = True, verify: bool = False):
    """Read the model bundle a ``femtools build-model`` run wrote.

    Parameters
    ----------
    directory : path-like
        The bundle directory.
    mmap : bool
        Memory-map the arrays read-only (the default: stages read a few of the core's bytes).
    verify : bool
        Check every array's sha256 against ``bilinear.json``.

    Returns
    -------
    femtools.model.BilinearModel

    Raises
    ------
    InputError
        Naming the folder when it does not exist or is not a bundle (no ``bilinear.json``);
        :class:`~femtools.errors.BundleError` naming the file that is missing, corrupt or
        inconsistent.
    """
    from .bundle import load_bundle

    d = Path(directory)
    if not d.is_dir():
        raise InputError(d, "model bundle directory does not exist: run `femtools build-model` first")
    if not (d / MODEL_JSON).is_file():
        raise InputError(d, f"not a model bundle (no {MODEL_JSON}): run `femtools build-model` first")
    return load_bundle(d, mmap=mmap, verify=verify)
