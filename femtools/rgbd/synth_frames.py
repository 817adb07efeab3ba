"""``femtools synth-frames BUILD OUT``: synthetic Kinect v1 frames and sequences with truth (issue 8.4).

Frames are rendered from a finished ``femtools build`` (model, transferred albedo, pyramid,
semantics; read only through the stages' readers) with the ray-cast renderer, so that any
fitter, ours or a peer's, can be scored against known parameters and vertices.

Per sequence (``motion="smooth"``): one person (identity ``alpha``, albedo coefficients) under
one light, with smooth pose and expression trajectories; with ``motion="independent"`` every
frame is a new draw of everything. Draws are described in :mod:`.synth_frames_sample`, the
sensor in :mod:`.synth_frames_sensor`, the files in :mod:`.synth_frames_artifacts`.

Cameras
    Colour: Kinect v1 (``fx = fy = 525``, 640x480) scaled by ``scale``. Depth: the IR camera,
    ``fx = fy = depth.focal_px`` (580) at 640x480, same principal point, scaled alike, placed by
    ``depth_to_color`` (``X_color = R X_depth + t``; ``R`` from ``depth.to_color_deg`` as a
    rotation vector, ``t = depth.to_color_mm``). Depth images are in the depth camera, as a
    Kinect delivers them; :func:`femtools.rgbd.frame.register_depth_to_color` brings them into
    the colour camera. Truth poses and vertices are in the **colour camera** frame.
Landmarks
    Scheme ``inner49_contour17``: the semantics' 49 inner landmark vertices, then the 17
    contour points picked by :func:`femtools.geometry.silhouette.silhouette_vertices` on the
    rendered mesh, projected into the colour image, plus Gaussian pixel noise. Points whose
    vertex the colour camera does not see, that fall outside the image, or (with
    ``occluder.hides_landmarks``) that lie behind the occluder are NaN.
Occluder
    A flat rectangle ``occluder.gap_mm`` in front of the centre of the mouth landmarks,
    perpendicular to the ray through it, rendered into both cameras with the face (the depth
    sees it nearer; the colour its albedo under the same light).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..atomic import json_ready, write_bytes, write_json
from ..errors import InputError
from ..stage import StageResult, run_stage
from .synth_frames_artifacts import SYNTH_FRAMES_JSON, TRUTH_FILES, biwi_dirname, sequence_dirname, truth_dirname
from .synth_frames_options import PRESETS, SynthFramesOptions, preset_options
from .synth_frames_render import SCHEME, FrameSynthesizer, sequence_parameters

__all__ = ["SynthFramesOptions", "SynthFramesResult", "synth_frames_stage", "read_build", "BuildInputs",
           "FrameSynthesizer", "sequence_parameters", "PRESETS", "preset_options"]

STEPS = ("read", "sample", "render", "biwi", "report")


@dataclass(frozen=True, eq=False)
class BuildInputs:
    """What synth-frames reads from a build.

    Attributes
    ----------
    directory : Path
    model : BilinearModel
        The full-resolution model (truth vertices).
    F : (m, 3) int64
        Faces of the rendered mesh (full resolution or the pyramid level).
    albedo : AlbedoModel
        On the rendered mesh's vertices.
    semantics : Semantics
        On the rendered mesh's vertices.
    level_to_full : (k,) int64 or None
        Full vertex of each rendered vertex (None at full resolution).
    level : int
        0 or the pyramid level's target.
    pyramid_levels : tuple of int
    folders : dict of str -> Path
        The stage folders read (fingerprinted into ``options.json``).
    contour_fixed : (17,) int64
        The fixed jaw vertex of each contour line on the rendered mesh
        (:func:`femtools.fitting.build.build_fixed_contours`' rule, so the fitter's fixed mode takes
        the same vertices), for ``landmarks.contour = "fixed"``.
    """

    directory: Path
    model: object
    F: np.ndarray
    albedo: object
    semantics: object
    level_to_full: np.ndarray | None
    level: int
    pyramid_levels: tuple
    folders: dict
    contour_fixed: np.ndarray | None = None

    @property
    def n_render(self) -> int:
        """Vertices of the rendered mesh."""
        return int(self.model.n_vertices) if self.level_to_full is None else len(self.level_to_full)


def read_build(build_dir: str | os.PathLike, level: int = 0) -> BuildInputs:
    """Read the model, albedo, pyramid and semantics of a finished ``femtools build``.

    Raises
    ------
    InputError
        Naming the missing folder and what to run, or (through the stage readers) the bad file.
    """
    from ..model.artifacts import read_model
    from ..pyramid.artifacts import read_pyramid
    from ..semantics.artifacts import read_semantics_output
    from ..stage import BUILD_DIRS
    from ..transfer.artifacts import read_transfer

    d = Path(build_dir)
    if not d.is_dir():
        raise InputError(d, "build folder does not exist: run `femtools build BUILD` first")
    folders = {name: d / BUILD_DIRS[name] for name in ("build-model", "transfer", "semantics", "decimate")}
    for name, f in folders.items():
        if not f.is_dir():
            raise InputError(f, f"missing: synth-frames renders from a finished build; run `femtools build {d}` "
                                f"(it runs `femtools {name}`)")
    model = read_model(folders["build-model"])
    pyramid = read_pyramid(folders["decimate"])
    full_sem = read_semantics_output(folders["semantics"], n_vertices=model.n_vertices)
    fixed = _fixed_contours(model, full_sem, pyramid)
    if level == 0:
        albedo = read_transfer(folders["transfer"], n_vertices=model.n_vertices, correspondence=False).albedo
        sem = full_sem
        F, to_full = np.asarray(model.faces, dtype=np.int64), None
    else:
        lvl = pyramid.level(level)
        if not (lvl.has("albedo") and lvl.has("semantics")):
            raise InputError(lvl.directory, "carries no albedo or semantics: rerun `femtools decimate` with the "
                                            "transfer and semantics outputs")
        albedo, sem = lvl.transfer().albedo, lvl.semantics()
        F = np.asarray(lvl.model().faces, dtype=np.int64)
        to_full = np.asarray(lvl.level_map().level_to_full, dtype=np.int64)
    return BuildInputs(directory=d, model=model, F=F, albedo=albedo, semantics=sem, level_to_full=to_full,
                       level=int(level), pyramid_levels=tuple(pyramid.levels),
                       folders={BUILD_DIRS[k]: f for k, f in folders.items()},
                       contour_fixed=fixed["full" if level == 0 else str(int(level))])


def _fixed_contours(model, semantics, pyramid) -> dict:
    """The fixed jaw vertices of every level, by the fitter's rule (:func:`~femtools.fitting.build.load_fit_build`)."""
    from ..geometry.silhouette import pyramid_fixed_contours

    maps = {str(int(k)): lvl.level_map().level_to_full for k, lvl in pyramid.levels.items()}
    return pyramid_fixed_contours(model.synthesize(model.mu_alpha, model.mu_beta), model.faces, semantics.contours,
                                  maps)
