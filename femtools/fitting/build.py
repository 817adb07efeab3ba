"""A ``femtools build`` folder opened for fitting: the full model and its pyramid levels, each
with its semantics, albedo model, faces and UVs, loaded once and shared by many fits.

The fitter, the tracker and the batch runner take a :class:`FitBuild`; a batch scatters one to
its workers. Every level's vertices are rows of the full model (``level_to_full``), so the
parameters ``alpha, beta`` (and the albedo coefficients and SH lighting) mean the same on every
level: a fit moves from one level to the next without any conversion.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["FitLevel", "FitBuild", "load_fit_build", "level_key", "FULL", "BUILD_FOLDERS", "build_fixed_contours"]

#: Name of the full-resolution level in a level schedule.
FULL = "full"

#: The build's folders :func:`load_fit_build` reads, with whether each is required (the uv
#: stage's textures are optional); what a fit or track job's key and a stage's inputs record.
BUILD_FOLDERS = {"model": True, "semantics": True, "pyramid": True, "transfer": True, "uv": False}


def level_key(name) -> str:
    """Canonical level name: ``"full"`` or the target vertex count as text (``"2000"``)."""
    s = str(name).strip().lower()
    if s in ("full", "f", "0"):
        return FULL
    s = s[:-1] + "000" if s.endswith("k") else s
    try:
        return str(int(s))
    except ValueError:
        raise InputError("level", f"{name!r} is not a pyramid level (a vertex count such as 2000, 2k, or full)") from None


@dataclass(frozen=True, eq=False)
class FitLevel:
    """One resolution of the model, ready to fit.

    Attributes
    ----------
    name : str
        ``"full"`` or the pyramid target (``"2000"``).
    model : BilinearModel
        Its vertices are rows ``level_to_full`` of the full model.
    semantics : Semantics
        Landmark and contour vertices of this level.
    albedo : AlbedoModel or None
        Transferred PCA albedo (``mean (n, 3)`` RGB in [0, 1]) on this level's vertices.
    uv : (n, 2) float64 or None
        Texture coordinates of this level's vertices.
    level_to_full : (n,) int64
        Full-model vertex of each level vertex (``arange`` for the full level).
    face_region : (n,) bool
        The face proper (:func:`~femtools.fitting.landmarks_depth.face_region`).
    atlas : ModelAtlas or None
        The level's UV atlas, per face corner (:func:`~femtools.uv.artifacts.read_model_uv` with
        ``atlas=True``: its charts split at their seams; a build made before the atlas gives its
        per-vertex UVs as one chart); None without UVs. What the texture, ``fit.obj`` and ``fit.glb``
        are laid out with: ``uv`` alone samples across charts in the triangles beside a seam.
    """

    name: str
    model: object
    semantics: object
    albedo: object
    uv: np.ndarray | None
    level_to_full: np.ndarray
    face_region: np.ndarray
    atlas: object = None

    @property
    def faces(self) -> np.ndarray:
        return self.model.faces

    @property
    def n_vertices(self) -> int:
        return self.model.n_vertices


@dataclass(frozen=True, eq=False)
class FitBuild:
    """A build opened for fitting (:func:`load_fit_build`).

    Attributes
    ----------
    directory : Path
    levels : dict of str -> FitLevel
        ``"full"`` and each pyramid level, finest first.
    texture_dir : Path or None
        The uv stage's folder (mean and component texture maps, for a baked texture).
    """

    directory: Path
    levels: dict
    texture_dir: Path | None

    @property
    def full(self) -> FitLevel:
        return self.levels[FULL]

    def level(self, name) -> FitLevel:
        """The level ``name`` (``2000``, ``"2k"``, ``"full"``); InputError listing the levels."""
        key = level_key(name)
        try:
            return self.levels[key]
        except KeyError:
            raise InputError(self.directory, f"has no pyramid level {key}; levels: {', '.join(self.levels)}") from None


def _need(d: Path, sub: str, run: str) -> Path:
    p = d / sub
    if not p.is_dir():
        raise InputError(d, f"is not a complete build: no {sub}/ folder (run `{run}`, or `femtools build`)")
    return p


def load_fit_build(directory: str | os.PathLike, *, levels=None, albedo: bool = True) -> FitBuild:
    """Open a ``femtools build`` output for fitting.

    Parameters
    ----------
    directory : path-like
        The build folder: ``model/``, ``semantics/``, ``pyramid/`` and (for albedo) ``transfer/``.
    levels : iterable or None
        Level names to load (``"full"``, ``2000``...); None: all.
    albedo : bool
        Load the albedo models (needed for the appearance stages).

    Every level's fixed jaw vertices (``contour_mode="fixed"``) are derived here, deterministically
    (:func:`build_fixed_contours`), and registered per model
    (:func:`~femtools.fitting.core_rows.use_fixed_contours`).

    Each pyramid level's vertex-major core rows come memory-mapped from its ``core_rows.npy``
    (:meth:`~femtools.pyramid.artifacts.PyramidLevel.core_rows`,
    :func:`~femtools.fitting.core_rows.use_model_rows`); a build made before that file existed is
    fitted all the same, the rows then built in memory on first use, as before.

    Raises
    ------
    InputError
        Naming the build and what to run when a stage's output is missing; naming a level's
        ``core_rows.npy`` when it is corrupt or another model's (rerun `femtools decimate`).
    """
    from ..model.artifacts import read_model
    from ..pyramid.artifacts import read_pyramid
    from ..semantics.artifacts import read_semantics_output
    from ..transfer.artifacts import read_transfer
    from ..uv.artifacts import read_model_uv
    from .core_rows import use_fixed_contours, use_model_rows
    from .landmarks_depth import face_region

    d = Path(directory)
    if not d.is_dir():
        raise InputError(d, "build folder does not exist (run `femtools build OUT` first)")
    want = None if levels is None else {level_key(n) for n in levels}
    model_dir = _need(d, "model", "femtools build-model")
    sem_dir = _need(d, "semantics", "femtools semantics")
    pyr_dir = _need(d, "pyramid", "femtools decimate")
    transfer_dir = _need(d, "transfer", "femtools transfer") if albedo else None
    model = read_model(model_dir)
    sem = read_semantics_output(sem_dir, n_vertices=model.n_vertices)
    uv_dir = d / "uv"
    atlas = read_model_uv(uv_dir, model.n_vertices, atlas=True, faces=model.faces) \
        if (uv_dir / "model_uv.npy").is_file() else None
    uv = None if atlas is None else np.asarray(atlas.uv[:model.n_vertices])
    alb = read_transfer(transfer_dir, n_vertices=model.n_vertices, correspondence=False).albedo if albedo else None
    full_region = face_region(model, sem)
    out = {}
    if want is None or FULL in want:
        out[FULL] = FitLevel(FULL, model, sem, alb, uv, np.arange(model.n_vertices), full_region, atlas)
    pyramid = read_pyramid(pyr_dir)
    for target, lvl in pyramid.levels.items():
        key = str(int(target))
        if want is not None and key not in want:
            continue
        if not lvl.has("semantics"):
            raise InputError(lvl.directory, "carries no semantics: rerun `femtools decimate` after `femtools semantics`")
        if albedo and not lvl.has("albedo"):
            raise InputError(lvl.directory, "carries no albedo: rerun `femtools decimate` after `femtools transfer`")
        lm = lvl.model()
        rows = lvl.core_rows(lm)  # memory-mapped; None from a build made before it (rebuilt on first use)
        if rows is not None:
            use_model_rows(lm, rows)
        l2f = np.asarray(lvl.level_map().level_to_full, dtype=np.int64)
        la = lvl.model_uv(atlas=True) if lvl.has("uv") else None
        out[key] = FitLevel(key, lm, lvl.semantics(), lvl.transfer().albedo if albedo else None,
                            None if la is None else np.asarray(la.uv[:lm.n_vertices]), l2f, full_region[l2f], la)
    if want is not None and want - set(out):
        raise InputError(d, f"has no pyramid level {', '.join(sorted(want - set(out)))}; levels: "
                            f"{', '.join([FULL, *[str(k) for k in pyramid.levels]])}")
    fixed = build_fixed_contours(model, sem, pyramid)
    for lvl in out.values():
        use_fixed_contours(lvl.model, fixed[lvl.name])
    tex = uv_dir if (uv_dir / "uv.json").is_file() else None
    return FitBuild(d, out, tex)


def build_fixed_contours(model, semantics, pyramid) -> dict:
    """The fixed jaw vertex of each contour line on the full model and every pyramid level of a
    build: ``{"full": (17,) int64, "2000": (17,) int64, ...}`` (-1: none), derived, not stored:
    :func:`~femtools.geometry.silhouette.pyramid_fixed_contours` of the model's mean face (the
    same build always gives the same vertices; ``femtools synth-frames`` takes them too)."""
    from ..geometry.silhouette import pyramid_fixed_contours

    maps = {str(int(k)): lvl.level_map().level_to_full for k, lvl in pyramid.levels.items()}
    return pyramid_fixed_contours(model.synthesize(model.mu_alpha, model.mu_beta), model.faces, semantics.contours,
                                  maps)
