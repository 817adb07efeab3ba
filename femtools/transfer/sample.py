"""Random faces from the textured expression model: identity, expression and albedo (paper Fig. 3b).

``alpha ~ N(mu_alpha, sigma_alpha^2)``, ``beta ~ N(mu_beta, sigma_beta^2)`` (the bilinear model's
Gaussian priors, II-A) and albedo coefficients ``c ~ N(0, I)`` in units of the donor's standard
deviations; each scale option multiplies the spread (0 gives the mean).

``femtools sample BUNDLE TRANSFER_DIR OUT_DIR`` writes::

    out_dir/faces.png               grid of the random faces (front view), like Fig. 3b
    out_dir/face_<k>.obj            the shapes (model topology)
    out_dir/face_<k>_colors.npy     (n, 3) float64 RGB in [0, 1] per vertex
    out_dir/parameters.npz          alpha (N, K_id), beta (N, K_exp), albedo_coeffs (N, M)
    out_dir/options.json
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_directory, atomic_path
from ..errors import InputError, OptionsError
from .albedo import AlbedoModel
from ..options import opt

__all__ = ["SampleOptions", "SampleResult", "sample_faces", "sample_parameters", "sample_stage",
           "SAMPLE_GRID", "SAMPLE_PARAMETERS"]

SAMPLE_GRID = "faces.png"
SAMPLE_PARAMETERS = "parameters.npz"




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
class SampleResult:
    """What :func:`sample_stage` wrote: ``out_dir``, the ``obj`` and ``colors`` paths, the grid PNG
    (None when ``figure`` is off) and ``parameters`` (the npz)."""

    out_dir: Path
    objs: tuple
    colors: tuple
    grid_png: Path | None
    parameters: Path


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
                 options: SampleOptions | None = None) -> SampleResult:
    """Run ``femtools sample``: random faces as OBJs + colours and a grid image (Fig. 3b).

    Parameters
    ----------
    bundle_dir : path-like
        Bilinear model bundle (``femtools build-model``).
    transfer_dir : path-like
        Output of ``femtools transfer`` (``albedo_*.npy``).
    out_dir : path-like
        Created or replaced as a whole (a non-empty directory that is not a sample output is
        refused).
    options : SampleOptions, optional
    """
    from ..mesh import write_obj
    from ..model import load_bundle
    from ..provenance import write_options
    from .albedo import load_albedo

    options = options or SampleOptions()
    out_dir = Path(out_dir)
    if out_dir.exists():
        if not out_dir.is_dir():
            raise InputError(out_dir, "output exists and is not a directory")
        if any(out_dir.iterdir()) and not (out_dir / SAMPLE_PARAMETERS).is_file():
            raise InputError(out_dir, f"refusing to replace a non-empty directory that is not a sample "
                             f"output (no {SAMPLE_PARAMETERS})")
    model = load_bundle(bundle_dir)
    albedo = load_albedo(transfer_dir)
    if albedo.n_vertices != model.n_vertices:
        raise InputError(transfer_dir, f"albedo model has {albedo.n_vertices} vertices but the bundle "
                         f"{bundle_dir} has {model.n_vertices}")
    kw = dict(seed=options.seed, id_scale=options.id_scale, exp_scale=options.exp_scale, tex_scale=options.tex_scale)
    params = sample_parameters(model, albedo, options.n, **kw)
    Vs = model.synthesize(params["alpha"], params["beta"])
    Cs = albedo.synthesize(params["albedo_coeffs"])
    faces = list(zip(Vs, Cs))  # what sample_faces(model, albedo, n, **kw) returns, with the parameters kept
    png = None
    if options.figure:
        from ..reporting.figures import render_grid

        png = render_grid([{"V": V, "F": model.faces, "colors": C} for V, C in faces], ncols=options.ncols,
                          size=tuple(int(s) for s in options.image_size),
                          labels=[f"face {k}" for k in range(options.n)])
    objs, cols = [], []
    with atomic_directory(out_dir) as tmp:
        for k, (V, C) in enumerate(faces):
            write_obj(tmp / f"face_{k:03d}.obj", V, model.faces)
            np.save(tmp / f"face_{k:03d}_colors.npy", C, allow_pickle=False)
            objs.append(out_dir / f"face_{k:03d}.obj")
            cols.append(out_dir / f"face_{k:03d}_colors.npy")
        with atomic_path(tmp / SAMPLE_PARAMETERS) as p:
            with open(p, "wb") as fh:
                np.savez(fh, **params)
        if png is not None:
            (tmp / SAMPLE_GRID).write_bytes(png)
        write_options(tmp, "sample", options, {"bundle": bundle_dir, "transfer": transfer_dir})
    return SampleResult(out_dir=out_dir, objs=tuple(objs), colors=tuple(cols),
                        grid_png=out_dir / SAMPLE_GRID if png is not None else None,
                        parameters=out_dir / SAMPLE_PARAMETERS)
