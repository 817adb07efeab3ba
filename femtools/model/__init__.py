"""The bilinear face shape model (paper II-A): HOSVD, priors, synthesis, projection, bundle, QA.

Modules: :mod:`.hosvd` (Gram-matrix HOSVD over vertex slabs), :mod:`.bilinear` (the model,
priors, synthesis and the linear bases used by registration), :mod:`.projection` (alternating
least squares), :mod:`.bundle` (on-disk format, ``docs/bundle.md``), :mod:`.recon_qa`
(reconstruction error vs dims), :mod:`.stage` (the ``build-model`` stage). Names are loaded
lazily so ``import femtools.model`` stays cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "BuildOptions": "bilinear", "BilinearModel": "bilinear", "build_bilinear": "bilinear",
    "compute_priors": "bilinear", "model_from_hosvd": "bilinear",
    "HosvdResult": "hosvd", "hosvd": "hosvd", "mode_grams": "hosvd", "eigenbasis": "hosvd",
    "ProjectionResult": "projection", "project": "projection",
    "save_bundle": "bundle", "load_bundle": "bundle",
    "ReconQA": "recon_qa", "GridErrors": "recon_qa", "grid_errors": "recon_qa",
    "BuildModelOptions": "stage", "BuildModelResult": "stage", "build_model_stage": "stage",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
