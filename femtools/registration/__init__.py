"""Registration of the bilinear model onto the albedo donor (paper II-B, Fig. 1-2).

Three steps, each returning a :class:`StepResult`:

1. :func:`fit_landmarks` (``landmarks.py``): rigid pose + identity on 26 (or any number of)
   landmarks, paper eq. (4).
2. :func:`fit_dense` (``dense.py``): the same objective on dense closest-point pairs with
   distance and normal rejection.
3. :func:`deform_nonrigid` (``laplacian.py``): Laplacian surface editing onto closest donor
   points, one factorisation per stiffness.

:func:`register_stage` (``stage.py``) runs the three and writes the artifacts and QA report.

Shared pieces: :class:`StepResult` (``results.py``); the rigid fit is
:func:`femtools.solvers.rigid.umeyama`; surface queries, normals, masks, boundary tests and distance statistics are in
:mod:`femtools.geometry`. Heavy libraries (open3d, igl) load on first use.

Known-truth testing only: :func:`correspondence_quality` (``quality.py``) measures registered
vertices against their true positions (mean / median / p95, tangential / normal, by region);
``register_stage(..., truth_vertices=...)`` records it per step.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "StepResult": "results",
    "LandmarkFitOptions": "landmarks", "fit_landmarks": "landmarks",
    "DenseFitOptions": "dense", "fit_dense": "dense",
    "LaplacianOptions": "laplacian", "LaplacianDeformer": "laplacian", "deform_nonrigid": "laplacian",
    "RegisterOptions": "stage", "RegisterResult": "stage", "register_stage": "stage",
    "CorrespondenceQuality": "quality", "correspondence_quality": "quality",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    # Lazy, so that importing one submodule (the step-3 or transfer code) does not pull the rest.
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'femtools.registration' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value
