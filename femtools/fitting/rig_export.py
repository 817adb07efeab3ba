"""The model of a build as an animatable glTF rig: ``femtools export-rig BUILD OUT.glb [--level K]``.

The rig is :func:`femtools.mesh.gltf.model_rig` at the mean identity ``mu_alpha``: the mesh at the
mean expression with one exact morph target per expression dimension (all weights 0), textured
with the uv stage's mean albedo map, in metres. Any pyramid level is exported the same way, with
the UVs carried onto it. ``femtools fit`` and ``femtools track`` write the same rig at a fitted
identity (``fit.glb``, ``track.glb``); :func:`full_rig_inputs` opens what they share.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..stage import BUILD_DIRS

__all__ = ["RigExport", "export_rig", "full_rig_inputs"]


@dataclass(frozen=True)
class RigExport:
    """What :func:`export_rig` wrote.

    Attributes
    ----------
    path : Path
    level : str
        ``"full"`` or the pyramid target.
    n_vertices : int
        glTF vertices (model vertices plus seam copies).
    n_model_vertices, n_faces, n_targets : int
    n_split : int
        Vertices copied at UV seams.
    texture : Path
        The base colour image embedded.
    """

    path: Path
    level: str
    n_vertices: int
    n_model_vertices: int
    n_faces: int
    n_targets: int
    n_split: int
    texture: Path


def _uv_missing(build: Path, command: str) -> InputError:
    p = build / BUILD_DIRS["uv"] / "model_uv.npy"
    return InputError(p, f"missing: {command} needs the model's UVs (run `femtools uv`, or `femtools build {build}`)")


def full_rig_inputs(build: str | os.PathLike, command: str):
    """The full-resolution model of a build and its per-vertex UVs.

    Returns
    -------
    model : BilinearModel
    uv : (n, 2) float64 or None
        None for a build without a uv stage.
    """
    from ..model.artifacts import read_model
    from ..uv.artifacts import read_model_uv

    d = Path(build)
    mdir = d / BUILD_DIRS["build-model"]
    if not mdir.is_dir():
        raise InputError(d, f"is not a femtools build: no {mdir.name}/ folder (run `femtools build {d}` first)")
    model = read_model(mdir)
    uv_file = d / BUILD_DIRS["uv"] / "model_uv.npy"
    return model, (read_model_uv(uv_file, model.n_vertices) if uv_file.is_file() else None)


def _level_inputs(d: Path, level: str):
    """``(model, uv)`` of pyramid level ``level`` (a target vertex count, as text)."""
    from ..pyramid.artifacts import read_pyramid

    pdir = d / BUILD_DIRS["decimate"]
    if not pdir.is_dir():
        raise InputError(pdir, f"missing: `femtools export-rig --level {level}` needs the pyramid "
                               f"(run `femtools decimate`, or `femtools build {d}`)")
    lvl = read_pyramid(pdir).level(int(level))
    if not lvl.has("uv"):
        raise InputError(lvl.directory, "carries no model UVs: rerun `femtools decimate` after `femtools uv`")
    return lvl.model(), lvl.model_uv()


def export_rig(build: str | os.PathLike, out: str | os.PathLike, *, level=None) -> RigExport:
    """Write the model's mean identity with its expression morph targets as a ``.glb`` (module docstring).

    Parameters
    ----------
    build : path-like
        A ``femtools build`` folder (``model/``, ``uv/``; ``pyramid/`` for a level).
    out : path-like
        The ``.glb`` file, written atomically.
    level : int or str or None
        A pyramid level (``2000``, ``"2k"``) or ``"full"`` (the default).

    Raises
    ------
    InputError
        ``out`` not a ``.glb``; a build without the model, without UVs (naming ``uv/model_uv.npy``
        and `femtools uv`), without a pyramid or the level asked for.
    """
    from ..mesh.gltf import model_rig, write_glb
    from ..pyramid.artifacts import read_pyramid
    from ..uv.artifacts import read_model_uv, read_uv
    from .build import FULL, level_key

    d, out = Path(build), Path(out)
    if out.suffix.lower() != ".glb":
        raise InputError(out, "the output must be a binary glTF file ending in .glb")
    key = FULL if level is None else level_key(level)
    command = "`femtools export-rig`"
    model, uv = full_rig_inputs(d, command)
    if uv is None or not (d / BUILD_DIRS["uv"] / "uv.json").is_file():
        raise _uv_missing(d, command)
    texture = read_uv(d / BUILD_DIRS["uv"]).path("texture_mean_png")
    if not texture.is_file():
        raise InputError(texture, "missing: rerun `femtools uv`")
    if key != FULL:
        model, uv = _level_inputs(d, key)
        atlas = read_pyramid(d / BUILD_DIRS["decimate"]).level(int(key)).model_uv(atlas=True)
    else:
        atlas = read_model_uv(d / BUILD_DIRS["uv"], model.n_vertices, atlas=True, faces=model.faces)
    rig = model_rig(model, model.mu_alpha)
    # per corner, split at the atlas's seams (the texture is baked in the atlas, not per vertex)
    info = write_glb(out, rig, uv=atlas.uv, faces_uv=atlas.faces_uv, texture=texture, name="model",
                     extras={"kind": "model", "level": key, "alpha": np.asarray(model.mu_alpha).tolist(),
                             "identity": "mu_alpha (the mean identity)"})
    return RigExport(path=info.path, level=key, n_vertices=info.n_vertices, n_model_vertices=model.n_vertices,
                     n_faces=info.n_faces, n_targets=info.n_targets, n_split=info.n_split, texture=texture)
