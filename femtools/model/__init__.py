"""The bilinear face shape model (paper II-A): HOSVD, priors, synthesis, projection, bundle, QA.

Modules: :mod:`.decomposition` (Gram-matrix HOSVD over vertex slabs), :mod:`.bilinear` (the model,
priors, synthesis and the linear bases used by registration), :mod:`.projection` (joint
Levenberg-Marquardt on :mod:`femtools.solvers.lm`), :mod:`.bundle` (on-disk format,
``docs/bundle.md``), :mod:`.recon_qa` (reconstruction error vs dims), :mod:`.stage` (the
``build-model`` stage) and :mod:`.artifacts` (its file names and :func:`read_model`, through
which other stages read a bundle). Only numpy is imported at module level.
"""

from __future__ import annotations

# Eager: these modules import only numpy at the top level, and binding the names here keeps
# ``femtools.model.decomposition`` the function even after the ``hosvd`` submodule is imported.
from .artifacts import MODEL_FILES, read_model
from .bilinear import BilinearModel, BuildOptions, build_bilinear, compute_priors, model_from_hosvd
from .bundle import load_bundle, save_bundle
from .decomposition import HosvdResult, eigenbasis, hosvd, mode_grams
from .projection import ProjectionResult, ProjectionWarning, project
from .projector import Projector
from .recon_qa import GridErrors, ReconQA, grid_errors
from .stage import BuildModelOptions, BuildModelResult, build_model_stage

__all__ = [
    "BilinearModel", "BuildOptions", "build_bilinear", "compute_priors", "model_from_hosvd",
    "load_bundle", "save_bundle", "HosvdResult", "eigenbasis", "hosvd", "mode_grams",
    "ProjectionResult", "ProjectionWarning", "project", "Projector", "GridErrors", "ReconQA", "grid_errors",
    "BuildModelOptions", "BuildModelResult", "build_model_stage", "MODEL_FILES", "read_model",
]
