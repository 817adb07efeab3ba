"""Random faces from the textured expression model: identity, expression and albedo (paper Fig. 3b).

``alpha ~ N(mu_alpha, sigma_alpha^2)``, ``beta ~ N(mu_beta, sigma_beta^2)`` (the bilinear model's
Gaussian priors, II-A) and albedo coefficients ``c ~ N(0, I)`` in units of the donor's standard
deviations; each scale option multiplies the spread (0 gives the mean).

``femtools sample BUNDLE TRANSFER_DIR OUT_DIR [--uv-dir UV_DIR]`` writes (file names in
:data:`SAMPLE_FILES` and :func:`face_files`; reader :func:`read_sample`)::

    out_dir/faces.png               grid of the random faces (front view), like Fig. 3b
    out_dir/face_<kkk>.obj          the shapes (model topology), k = 000, 001, ...
    out_dir/face_<kkk>_colors.npy   (n, 3) float64 RGB in [0, 1] per vertex
    out_dir/face_<kkk>.ply          shape + per-vertex albedo as 8-bit vertex colours (opens in
                                    colour in MeshLab and Blender)
    out_dir/face_<kkk>_textured.obj with a uv output only: the shape with the model UVs,
    out_dir/face_<kkk>_textured.mtl   its material (map_Kd) and the face's albedo texture,
    out_dir/face_<kkk>_textured.png   baked from the uv stage's maps (see below)
    out_dir/parameters.npz          alpha (N, K_id), beta (N, K_exp), albedo_coeffs (N, M)
    out_dir/options.json

The texture of face ``k`` is the uv stage's generative texture at the face's albedo
coefficients: ``texture_mean + sum_j c_j * texture_std[j] * texture_pc_j``, clipped to [0, 1]
(:func:`albedo_textures`), so sampled at the model UVs it is the face's per-vertex albedo up
to the baking error. When the uv stage baked fewer components than the albedo model has, the
texture uses the first ones only (a warning says so).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..atomic import atomic_path, save_npy, write_bytes
from ..errors import InputError, OptionsError
from ..options import opt
from ..stage import StageResult, run_stage
from .albedo import AlbedoModel

__all__ = ["SampleOptions", "SampleResult", "sample_faces", "sample_parameters", "synthesize_faces", "sample_stage", "albedo_textures",
           "SAMPLE_FILES", "SAMPLE_GRID", "SAMPLE_PARAMETERS", "FACE_FILES", "TEXTURED_FILES", "face_files",
           "SampleOutput", "read_sample"]

#: artifact name -> file name inside a sample output (the faces: :func:`face_files`)
SAMPLE_FILES = {"grid": "faces.png", "parameters": "parameters.npz", "options": "options.json"}
SAMPLE_GRID = SAMPLE_FILES["grid"]
#: the file every sample output has (the stage's marker)
SAMPLE_PARAMETERS = SAMPLE_FILES["parameters"]
#: keys of :func:`face_files` every face has, and those a face has when a uv output was given
FACE_FILES = ("obj", "colors", "ply")
TEXTURED_FILES = ("textured_obj", "textured_mtl", "textured_png")

STEPS = ("read", "sample", "render", "write", "bake")
#: faces whose textures are held in memory at once while baking (8 x 1024^2 RGB float32: 100 MB)
_BAKE_CHUNK = 8
#: texture rows per block of :func:`albedo_textures` (a 1024-wide RGB float32 block: 768 KiB)
_TEXTURE_ROWS = 64


def face_files(k: int) -> dict:
    """File names of face ``k`` (0-based): ``obj`` (the shape), ``colors`` (per-vertex RGB),
    ``ply`` (shape with vertex colours) and, with a uv output, ``textured_obj``,
    ``textured_mtl`` and ``textured_png`` (the textured OBJ triple)."""
    stem = f"face_{k:03d}"
    return {"obj": f"{stem}.obj", "colors": f"{stem}_colors.npy", "ply": f"{stem}.ply",
            "textured_obj": f"{stem}_textured.obj", "textured_mtl": f"{stem}_textured.mtl",
            "textured_png": f"{stem}_textured.png"}


@dataclass(frozen=True, kw_only=True)
class SampleOptions:
    """Options of ``femtools sample``."""

    n: int = opt(8, "number of random faces (the paper's Fig. 3b shows 8)", min=1, max=10_000)
    seed: int = opt(0, "random seed; the same seed gives the same faces", min=0)
    id_scale: float = opt(1.0, "multiplier of the identity prior's standard deviations (0: mean identity)", min=0, max=10)
    exp_scale: float = opt(1.0, "multiplier of the expression prior's standard deviations (0: mean expression)", min=0, max=10)
    # a faint albedo basis (an analytic donor's) needs a large multiplier to be seen; the colours are clipped
    tex_scale: float = opt(1.0, "multiplier of the albedo standard deviations (0: mean albedo)", min=0, max=1000)
    ncols: int = opt(4, "faces per row of the grid image", min=1)
    image_size: tuple[int, ...] = opt((300, 300), "width,height of one grid panel in pixels", min=16, max=8192)
    figure: bool = opt(True, "render the grid image (needs off-screen OpenGL)")

    def __post_init__(self):
        if self.n < 1:
            raise OptionsError(f"n must be >= 1, got {self.n}")
        for name in ("id_scale", "exp_scale", "tex_scale"):
            if not getattr(self, name) >= 0:
                raise OptionsError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.ncols < 1:
            raise OptionsError(f"ncols must be >= 1, got {self.ncols}")
        if len(self.image_size) != 2 or min(self.image_size) < 16:
            raise OptionsError(f"image_size must be width,height >= 16 pixels, got {self.image_size}")


@dataclass(frozen=True)
class SampleResult(StageResult):
    """What :func:`sample_stage` wrote (``out_dir``, ``seconds``, ``warnings`` from :class:`StageResult`):
    the ``objs``, ``colors`` and ``plys`` paths, the grid PNG (None when ``figure`` is off),
    ``parameters`` (the npz) and ``textured`` (the textured OBJs; empty without a uv output)."""

    objs: tuple
    colors: tuple
    grid_png: Path | None
    parameters: Path
    plys: tuple = ()
    textured: tuple = ()

    def summary(self) -> dict:
        return {"faces": len(self.objs), "grid": str(self.grid_png) if self.grid_png else None}


@dataclass(frozen=True, eq=False)
class SampleOutput:
    """A ``femtools sample`` output as read back by :func:`read_sample`.

    Attributes
    ----------
    directory : Path
    objs, colors : tuple of Path
        Face ``k``'s shape (OBJ, model topology) and ``(n, 3)`` RGB colours in [0, 1].
    grid_png : Path or None
        The grid image (None when it was not rendered).
    parameters : dict of str -> ndarray
        ``alpha (N, K_id)``, ``beta (N, K_exp)``, ``albedo_coeffs (N, M)``.
    plys : tuple of Path
        Face ``k``'s shape with 8-bit vertex colours.
    textured : tuple of Path
        Face ``k``'s textured OBJ (its ``.mtl`` and ``.png`` beside it); empty when the
        sample ran without a uv output.
    """

    directory: Path
    objs: tuple
    colors: tuple
    grid_png: Path | None
    parameters: dict
    plys: tuple = ()
    textured: tuple = ()

    @property
    def n_faces(self) -> int:
        return len(self.objs)


def read_sample(directory: str | os.PathLike) -> SampleOutput:
    """Read and validate a ``femtools sample`` output.

    Raises
    ------
    InputError
        Naming the folder when it is not a sample output, or the file that is missing or bad.
    """
    from ..stage import open_output

    d, _ = open_output(directory, SAMPLE_PARAMETERS, "sample", json_record=False)
    p = d / SAMPLE_PARAMETERS
    try:
        with np.load(p, allow_pickle=False) as z:
            params = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(p, f"not a readable .npz archive ({exc})") from None
    keys = ("alpha", "beta", "albedo_coeffs")
    if any(k not in params or params[k].ndim != 2 for k in keys) or len({len(params[k]) for k in keys}) != 1:
        raise InputError(p, f"expected 2-D arrays {', '.join(keys)} with one row per face")
    files = [face_files(k) for k in range(len(params["alpha"]))]
    # textured outputs have the triple for face 0; then every face must have it
    textured = (d / files[0]["textured_obj"]).is_file()
    for f in files:
        for key in FACE_FILES + (TEXTURED_FILES if textured else ()):
            if not (d / f[key]).is_file():
                raise InputError(d / f[key], f"missing: {p.name} lists {len(files)} faces")
    grid = d / SAMPLE_GRID
    return SampleOutput(directory=d, objs=tuple(d / f["obj"] for f in files),
                        colors=tuple(d / f["colors"] for f in files),
                        grid_png=grid if grid.is_file() else None, parameters=params,
                        plys=tuple(d / f["ply"] for f in files),
                        textured=tuple(d / f["textured_obj"] for f in files) if textured else ())


def albedo_textures(uv, coeffs) -> np.ndarray:
    """Albedo texture maps of faces with albedo coefficients ``coeffs``, from a uv output's maps.

    ``texture_mean + sum_j c_j * texture_std[j] * texture_pc_j`` (paper II-B: the generative
    albedo as texture maps), clipped to [0, 1]. Each component map is read once.

    Parameters
    ----------
    uv : femtools.uv.artifacts.UVOutput
        From :func:`~femtools.uv.artifacts.read_uv`.
    coeffs : (B, k) float, units of the standard deviations
        The first ``min(k, uv.n_components)`` columns are used.

    Returns
    -------
    (B, h, w, 3) float32, RGB in [0, 1]; row 0 is ``v = 1``
    """
    c = np.atleast_2d(np.asarray(coeffs, dtype=np.float64))
    k = min(c.shape[1], uv.n_components)
    weights = (c[:, :k] * uv.texture_std[:k]).astype(np.float32)
    mean = uv.texture_mean(mmap=True)
    pcs = [uv.texture_pc(j, mmap=True) for j in range(k)]
    for j, pc in enumerate(pcs):
        if pc.shape != mean.shape:
            raise InputError(uv.directory, f"albedo map {j} has shape {pc.shape}, the mean map {mean.shape}")
    out = np.repeat(np.asarray(mean, dtype=np.float32)[None], len(c), axis=0)
    # block by block of rows, every component into each block while it is in the cache, from the
    # memory-mapped maps (one pass over them, not one over the output per component); each texel
    # sums the same terms in the same order as a whole-map loop
    tmp = np.empty((_TEXTURE_ROWS, *mean.shape[1:]), np.float32)
    for r0 in range(0, mean.shape[0], _TEXTURE_ROWS):
        rows = slice(r0, r0 + _TEXTURE_ROWS)
        for j, pc in enumerate(pcs):
            block = np.asarray(pc[rows], dtype=np.float32)
            for b in range(len(c)):
                out[b, rows] += np.multiply(weights[b, j], block, out=tmp[:len(block)])
    return np.clip(out, 0.0, 1.0, out=out)


def sample_parameters(model, albedo: AlbedoModel, n: int, *, seed: int, id_scale: float = 1.0,
                      exp_scale: float = 1.0, tex_scale: float = 1.0) -> dict[str, np.ndarray]:
    """Draw ``n`` parameter sets: ``alpha (n, K_id)``, ``beta (n, K_exp)``, ``albedo_coeffs (n, M)``.

    One generator seeded with ``seed`` draws, face by face, alpha, beta, then the albedo
    coefficients, so face ``k`` does not depend on ``n``.
    """
    if n < 1:
        raise InputError("n", f"need at least one face, got {n}")
    rng = np.random.default_rng(seed)
    alpha = np.empty((n, model.id_dims))
    beta = np.empty((n, model.exp_dims))
    tex = np.empty((n, albedo.n_components))
    for k in range(n):
        alpha[k] = model.mu_alpha + id_scale * model.sigma_alpha * rng.standard_normal(model.id_dims)
        beta[k] = model.mu_beta + exp_scale * model.sigma_beta * rng.standard_normal(model.exp_dims)
        tex[k] = tex_scale * rng.standard_normal(albedo.n_components)
    return {"alpha": alpha, "beta": beta, "albedo_coeffs": tex}


def sample_faces(model, albedo: AlbedoModel, n: int, *, seed: int, id_scale: float = 1.0, exp_scale: float = 1.0,
                 tex_scale: float = 1.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Random textured faces: random identity, expression and albedo.

    Parameters
    ----------
    model : femtools.model.BilinearModel
    albedo : AlbedoModel
        On the model's vertices (from :func:`~femtools.transfer.transfer_albedo`).
    n : int
    seed : int
    id_scale, exp_scale, tex_scale : float
        Multipliers of the prior standard deviations.

    Returns
    -------
    list of (V (n_v, 3) float64 mm, colors (n_v, 3) float64 RGB in [0, 1])
    """
    if albedo.n_vertices != model.n_vertices:
        raise InputError("albedo", f"albedo model has {albedo.n_vertices} vertices, the shape model "
                         f"{model.n_vertices}: was it transferred for another model?")
    p = sample_parameters(model, albedo, n, seed=seed, id_scale=id_scale, exp_scale=exp_scale, tex_scale=tex_scale)
    return synthesize_faces(model, albedo, p)


def synthesize_faces(model, albedo: AlbedoModel, params: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """The faces of drawn parameters (:func:`sample_parameters`): ``[(V (n_v, 3) mm, colors (n_v, 3))]``."""
    # One product per face, not one batched product: BLAS picks its kernel (and so its float32
    # rounding, ~3e-5 mm here) by CPU and batch shape, and face k must not depend on n.
    return [(model.synthesize(a, b), albedo.synthesize(c))
            for a, b, c in zip(params["alpha"], params["beta"], params["albedo_coeffs"])]


def sample_stage(bundle_dir: str | os.PathLike, transfer_dir: str | os.PathLike, out_dir: str | os.PathLike,
                 options: SampleOptions | None = None, *, uv_dir: str | os.PathLike | None = None,
                 progress: Callable[..., None] | None = None) -> SampleResult:
    """Run ``femtools sample``: random faces as OBJs + colours, coloured PLYs, textured OBJs (with
    a uv output) and a grid image (Fig. 3b).

    Parameters
    ----------
    bundle_dir : path-like
        Bilinear model bundle (``femtools build-model``; read by :func:`~femtools.model.read_model`).
    transfer_dir : path-like
        Output of ``femtools transfer`` (its albedo model; read by
        :func:`~femtools.transfer.artifacts.read_transfer`).
    out_dir : path-like
        Created or replaced as a whole (a non-empty directory that is not a sample output is
        refused).
    options : SampleOptions, optional
    uv_dir : path-like, optional
        Output of ``femtools uv`` for this model and donor (read by
        :func:`~femtools.uv.artifacts.read_uv`): each face also gets a textured OBJ whose
        texture is its albedo baked from the uv maps (module notes).
    progress : callable(done, total, label), optional

    Raises
    ------
    InputError
        Naming the file: a missing or bad bundle, transfer or uv output, an albedo model or
        model UVs made for another model, texture maps of another donor, a bad destination.
        Nothing is written on failure.
    """
    from ..mesh import write_obj
    from ..mesh.export import write_colored_ply, write_textured_obj
    from ..model.artifacts import read_model
    from .artifacts import read_transfer

    with run_stage("sample", out_dir, options, SampleOptions, marker=SAMPLE_PARAMETERS, what="sample output",
                   steps=STEPS, progress=progress) as run:
        options = run.options
        with run.step("read"):
            model = read_model(bundle_dir)
            albedo = read_transfer(transfer_dir, n_vertices=model.n_vertices).albedo
            run.inputs.update(bundle=bundle_dir, transfer=transfer_dir)
            uv = None if uv_dir is None else _read_uv_for(uv_dir, model.n_vertices, albedo)
            if uv is not None:
                run.inputs.update(uv=uv_dir)
                if uv.n_components < albedo.n_components:
                    run.warnings.append(f"the textures use the first {uv.n_components} of the {albedo.n_components} "
                                        f"albedo components (the uv stage baked {uv.n_components}); the vertex "
                                        "colours use all")
        with run.step("sample"):
            params = sample_parameters(model, albedo, options.n, seed=options.seed, id_scale=options.id_scale,
                                       exp_scale=options.exp_scale, tex_scale=options.tex_scale)
            faces = synthesize_faces(model, albedo, params)
        with run.step("render"):
            png = None
            if options.figure:
                from ..reporting.figures import render_grid

                png = render_grid([{"V": V, "F": model.faces, "colors": C} for V, C in faces], ncols=options.ncols,
                                  size=tuple(int(s) for s in options.image_size),
                                  labels=[f"face {k}" for k in range(options.n)])
        with run.step("write"):
            for k, (V, C) in enumerate(faces):
                write_obj(run.tmp / face_files(k)["obj"], V, model.faces)
                save_npy(run.tmp / face_files(k)["colors"], C)
                write_colored_ply(run.tmp / face_files(k)["ply"], V, model.faces, C)
            with atomic_path(run.tmp / SAMPLE_PARAMETERS) as p, open(p, "wb") as fh:
                np.savez(fh, **params)
            if png is not None:
                write_bytes(run.tmp / SAMPLE_GRID, png)
        with run.step("bake"):
            tex_uv, faces_uv = _texture_uvs(uv, model.faces)
            for start in range(0, len(faces) if uv is not None else 0, _BAKE_CHUNK):
                textures = albedo_textures(uv, params["albedo_coeffs"][start:start + _BAKE_CHUNK])
                for k, tex in enumerate(textures, start=start):
                    write_textured_obj(run.tmp / face_files(k)["textured_obj"], faces[k][0], model.faces,
                                       tex_uv, faces_uv, tex)
    files = [face_files(k) for k in range(len(faces))]
    return SampleResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings),
                        objs=tuple(run.final(f["obj"]) for f in files),
                        colors=tuple(run.final(f["colors"]) for f in files),
                        grid_png=run.final(SAMPLE_GRID) if png is not None else None,
                        parameters=run.final(SAMPLE_PARAMETERS),
                        plys=tuple(run.final(f["ply"]) for f in files),
                        textured=tuple(run.final(f["textured_obj"]) for f in files) if uv is not None else ())


def _texture_uvs(uv, faces):
    """``(uv, faces_uv)`` of the textured OBJs: the model atlas's per-corner rows (seam vertices split), or
    an output's per-vertex UVs from before the atlas."""
    atlas = uv.model_atlas if uv is not None else None
    if atlas is not None:
        return atlas.uv, atlas.faces_uv
    return (uv.model_uv if uv is not None else None), faces


def _read_uv_for(uv_dir, n_vertices: int, albedo: AlbedoModel):
    """The uv output, checked to belong to this model (UV count) and this albedo (its stds)."""
    from ..uv.artifacts import read_uv

    uv = read_uv(uv_dir)
    atlas = uv.model_atlas
    if atlas is not None and len(atlas.faces_uv) and atlas.n_vertices != n_vertices:
        raise InputError(uv.path("model_atlas_vertex_map"), f"the model atlas refers to {atlas.n_vertices} vertices "
                                                            f"but the model has {n_vertices}")
    if len(uv.model_uv) != n_vertices:
        raise InputError(uv.path("model_uv"), f"{len(uv.model_uv)} model UVs but the model has {n_vertices} "
                                              "vertices: was the uv stage run for another model?")
    k = min(uv.n_components, albedo.n_components)
    if len(uv.texture_std) < k or not np.allclose(uv.texture_std[:k], albedo.std[:k], rtol=1e-6, atol=0.0):
        raise InputError(uv.path("texture_std"), "the texture maps' standard deviations differ from the transferred "
                                                 "albedo's: was the uv stage run with another donor?")
    return uv
