"""Random faces from the textured expression model: identity, expression and albedo (paper Fig. 3b).

``alpha ~ N(mu_alpha, sigma_alpha^2)``, ``beta ~ N(mu_beta, sigma_beta^2)`` (the bilinear model's
Gaussian priors, II-A) and albedo coefficients ``c ~ N(0, I)`` in units of the donor's standard
deviations; each scale option multiplies the spread (0 gives the mean).

``femtools sample BUNDLE TRANSFER_DIR OUT_DIR`` writes (file names in :data:`SAMPLE_FILES` and
:func:`face_files`; reader :func:`read_sample`)::

    out_dir/faces.png               grid of the random faces (front view), like Fig. 3b
    out_dir/face_<kkk>.obj          the shapes (model topology), k = 000, 001, ...
    out_dir/face_<kkk>_colors.npy   (n, 3) float64 RGB in [0, 1] per vertex
    out_dir/parameters.npz          alpha (N, K_id), beta (N, K_exp), albedo_coeffs (N, M)
    out_dir/options.json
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

__all__ = ["SampleOptions", "SampleResult", "sample_faces", "sample_parameters", "sample_stage",
           "SAMPLE_FILES", "SAMPLE_GRID", "SAMPLE_PARAMETERS", "face_files", "SampleOutput", "read_sample"]

#: artifact name -> file name inside a sample output (the faces: :func:`face_files`)
SAMPLE_FILES = {"grid": "faces.png", "parameters": "parameters.npz", "options": "options.json"}
SAMPLE_GRID = SAMPLE_FILES["grid"]
#: the file every sample output has (the stage's marker)
SAMPLE_PARAMETERS = SAMPLE_FILES["parameters"]

STEPS = ("read", "sample", "render", "write")


def face_files(k: int) -> dict:
    """File names of face ``k`` (0-based): ``obj`` (the shape) and ``colors`` (per-vertex RGB)."""
    return {"obj": f"face_{k:03d}.obj", "colors": f"face_{k:03d}_colors.npy"}


@dataclass(frozen=True, kw_only=True)
class SampleOptions:
    """Options of ``femtools sample``."""

    n: int = opt(8, "number of random faces (the paper's Fig. 3b shows 8)")
    seed: int = opt(0, "random seed; the same seed gives the same faces")
    id_scale: float = opt(1.0, "multiplier of the identity prior's standard deviations (0: mean identity)")
    exp_scale: float = opt(1.0, "multiplier of the expression prior's standard deviations (0: mean expression)")
    tex_scale: float = opt(1.0, "multiplier of the albedo standard deviations (0: mean albedo)")
    ncols: int = opt(4, "faces per row of the grid image")
    image_size: tuple[int, ...] = opt((300, 300), "width,height of one grid panel in pixels")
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
    the ``objs`` and ``colors`` paths, the grid PNG (None when ``figure`` is off) and ``parameters``
    (the npz)."""

    objs: tuple
    colors: tuple
    grid_png: Path | None
    parameters: Path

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
    """

    directory: Path
    objs: tuple
    colors: tuple
    grid_png: Path | None
    parameters: dict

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
    d = Path(directory)
    if not d.is_dir():
        raise InputError(d, "sample directory does not exist: run `femtools sample` first")
    p = d / SAMPLE_PARAMETERS
    if not p.is_file():
        raise InputError(d, f"not a sample output (no {SAMPLE_PARAMETERS}): run `femtools sample` first")
    try:
        with np.load(p, allow_pickle=False) as z:
            params = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(p, f"not a readable .npz archive ({exc})") from None
    keys = ("alpha", "beta", "albedo_coeffs")
    if any(k not in params or params[k].ndim != 2 for k in keys) or len({len(params[k]) for k in keys}) != 1:
        raise InputError(p, f"expected 2-D arrays {', '.join(keys)} with one row per face")
    files = [face_files(k) for k in range(len(params["alpha"]))]
    for f in files:
        for name in f.values():
            if not (d / name).is_file():
                raise InputError(d / name, f"missing: {p.name} lists {len(files)} faces")
    grid = d / SAMPLE_GRID
    return SampleOutput(directory=d, objs=tuple(d / f["obj"] for f in files),
                        colors=tuple(d / f["colors"] for f in files),
                        grid_png=grid if grid.is_file() else None, parameters=params)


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
    V = model.synthesize(p["alpha"], p["beta"])
    C = albedo.synthesize(p["albedo_coeffs"])
    return [(V[k], C[k]) for k in range(n)]


def sample_stage(bundle_dir: str | os.PathLike, transfer_dir: str | os.PathLike, out_dir: str | os.PathLike,
                 options: SampleOptions | None = None, *,
                 progress: Callable[..., None] | None = None) -> SampleResult:
    """Run ``femtools sample``: random faces as OBJs + colours and a grid image (Fig. 3b).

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
    progress : callable(done, total, label), optional

    Raises
    ------
    InputError
        Naming the file: a missing or bad bundle or transfer output, an albedo model made for
        another model, a bad destination. Nothing is written on failure.
    """
    from ..mesh import write_obj
    from ..model.artifacts import read_model
    from .artifacts import read_transfer

    with run_stage("sample", out_dir, options, SampleOptions, marker=SAMPLE_PARAMETERS, what="sample output",
                   steps=STEPS, progress=progress) as run:
        options = run.options
        with run.step("read"):
            model = read_model(bundle_dir)
            albedo = read_transfer(transfer_dir, n_vertices=model.n_vertices).albedo
            run.inputs.update(bundle=bundle_dir, transfer=transfer_dir)
        with run.step("sample"):
            params = sample_parameters(model, albedo, options.n, seed=options.seed, id_scale=options.id_scale,
                                       exp_scale=options.exp_scale, tex_scale=options.tex_scale)
            # what sample_faces returns, with the parameters kept
            faces = list(zip(model.synthesize(params["alpha"], params["beta"]),
                             albedo.synthesize(params["albedo_coeffs"])))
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
            with atomic_path(run.tmp / SAMPLE_PARAMETERS) as p, open(p, "wb") as fh:
                np.savez(fh, **params)
            if png is not None:
                write_bytes(run.tmp / SAMPLE_GRID, png)
    files = [face_files(k) for k in range(len(faces))]
    return SampleResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings),
                        objs=tuple(run.final(f["obj"]) for f in files),
                        colors=tuple(run.final(f["colors"]) for f in files),
                        grid_png=run.final(SAMPLE_GRID) if png is not None else None,
                        parameters=run.final(SAMPLE_PARAMETERS))
