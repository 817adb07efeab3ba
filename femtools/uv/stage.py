"""The ``uv`` stage: donor UV atlas, dense albedo texture maps, model UVs (paper II-B, Fig. 4).

Reads the donor (BFM 2009 ``.mat`` / 2017 ``.h5``), the transfer output's
``correspondence.npz`` and the model bundle (for the faces; ``bundle_dir`` or the one
``transfer.json`` / ``registration.json`` records) and writes, as one directory swapped in
atomically::

    out_dir/donor_uv.npy          (n_donor, 2) float64 UVs in [0, 1]^2 (LSCM: donor vertex order;
                                  xatlas: split vertices, with donor_uv_faces.npy and
                                  donor_uv_vertex_map.npy)
    out_dir/model_uv.npy          (n, 2) float64 UVs of the model's vertices (model order)
    out_dir/texture_mean.png      8-bit sRGB mean albedo map, (h, w) pixels, row 0 = v = 1
    out_dir/texture_mean.npy      (h, w, 3) float32 mean albedo, RGB in [0, 1]
    out_dir/texture_pc_000.npy..  (h, w, 3) float32 per component: the donor basis column's
                                  per-vertex values, *unscaled* (unit-norm columns)
    out_dir/texture_std.npy       (K,) float64 coefficient standard deviations, so a texture is
                                  mean + sum_k c_k * std[k] * pc_k with c_k ~ N(0, 1)
    out_dir/texture_mask.png      8-bit mask: 255 covered, 128 dilation margin, 0 empty
    out_dir/uv.json               layout (bijectivity, distortion), model flips and seams,
                                  texture round-trip error, timings
    out_dir/options.json          provenance
    out_dir/qa/index.html         UV layout, Fig. 4 maps, textured model
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from ..atomic import atomic_directory, check_replaceable, read_json, save_npy, write_json
from ..errors import InputError, OptionsError
from ..options import opt
from .unwrap import METHODS, UVResult
from ..progress import step_timer

__all__ = ["UVOptions", "UVStageResult", "uv_stage", "UV_FILES", "pc_file"]

UV_FILES = {
    "donor_uv": "donor_uv.npy",
    "donor_uv_faces": "donor_uv_faces.npy",
    "donor_uv_vertex_map": "donor_uv_vertex_map.npy",
    "model_uv": "model_uv.npy",
    "texture_mean_png": "texture_mean.png",
    "texture_mean": "texture_mean.npy",
    "texture_std": "texture_std.npy",
    "texture_mask": "texture_mask.png",
    "uv": "uv.json",
    "options": "options.json",
    "report": "qa/index.html",
}
_CORRESPONDENCE = "correspondence.npz"


def pc_file(k: int) -> str:
    """File name of the ``k``-th component map (0-based): ``texture_pc_000.npy``."""
    return f"texture_pc_{k:03d}.npy"


@dataclass(frozen=True, kw_only=True)
class UVOptions:
    """Options of the ``uv`` stage."""

    method: Literal["lscm", "xatlas"] = opt(
        "lscm", "unwrapping: one least-squares conformal chart of the donor disc (libigl; vertex order kept) or "
                "xatlas packed charts (splits vertices on seams)")
    texture_size: int = opt(1024, "texture width = height in pixels")
    dilation_px: int = opt(8, "margin in pixels filled around the charts from the nearest covered pixel")
    components: str = opt("all", "principal components to bake: 'all' or a count (the first N)")
    render: bool = opt(True, "write the QA report with figures (needs off-screen OpenGL)")
    image_size: tuple[int, ...] = opt((400, 400), "width,height of one rendered panel in pixels")
    roundtrip_tolerance: float = opt(
        0.02, "warn when the mean texture sampled at the model's UVs differs from the per-vertex transferred "
              "albedo by more than this (RGB in [0, 1], 99th percentile)")

    def __post_init__(self):
        if self.method not in METHODS:
            raise OptionsError(f"method must be one of {METHODS}, got {self.method!r}")
        if not 16 <= int(self.texture_size) <= 16384:
            raise OptionsError(f"texture_size must be in [16, 16384], got {self.texture_size}")
        if not 0 <= int(self.dilation_px) <= 256:
            raise OptionsError(f"dilation_px must be in [0, 256], got {self.dilation_px}")
        c = str(self.components)
        if c != "all" and not (c.isdigit() and int(c) >= 0):
            raise OptionsError(f"components must be 'all' or a count >= 0, got {self.components!r}")
        if len(self.image_size) != 2 or min(self.image_size) < 16:
            raise OptionsError(f"image_size must be width,height >= 16 pixels, got {self.image_size}")
        if not self.roundtrip_tolerance > 0:
            raise OptionsError(f"roundtrip_tolerance must be > 0, got {self.roundtrip_tolerance}")

    def n_components(self, available: int) -> int:
        """How many components to bake out of ``available``."""
        return available if self.components == "all" else min(int(self.components), available)


@dataclass(frozen=True)
class UVStageResult:
    """What :func:`uv_stage` produced.

    Attributes
    ----------
    out_dir : Path
    paths : dict of str -> Path
        Files written (keys of :data:`UV_FILES`, plus ``pc_000``...).
    layout : UVResult
        The donor layout (bijectivity, distortion).
    model : dict
        :meth:`ModelUV.summary` (flips, degenerate, seam faces).
    roundtrip : dict
        ``mean, p99, max`` abs difference (RGB [0, 1]) between the mean texture sampled at the
        model's UVs and the per-vertex transferred albedo.
    n_components : int
    coverage : float
        Fraction of texture pixels covered by the layout (before dilation).
    warnings : tuple of str
    seconds : dict
    """

    out_dir: Path
    paths: dict
    layout: UVResult
    model: dict
    roundtrip: dict
    n_components: int
    coverage: float
    warnings: tuple
    seconds: dict


def _read_json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    meta = read_json(path)
    return meta if isinstance(meta, dict) else None


def find_bundle(transfer_dir: Path) -> Path:
    """The model bundle a transfer output records (``transfer.json`` ``bundle_dir``).

    Falls back to ``registration.json`` (``model.bundle``) when it sits in ``transfer_dir``.
    """
    tj = _read_json(transfer_dir / "transfer.json") or {}
    v = tj.get("bundle_dir")
    if not v:
        model = (_read_json(transfer_dir / "registration.json") or {}).get("model")
        v = model.get("bundle") if isinstance(model, dict) else None
    if not isinstance(v, str) or not v:
        raise InputError(transfer_dir, "neither transfer.json nor registration.json records the model bundle; "
                                       "pass it with --bundle")
    p = Path(v)
    if not p.is_absolute() and not p.is_dir() and (transfer_dir / p).is_dir():
        p = transfer_dir / p
    return p


def _check_destination(out_dir: Path) -> None:
    check_replaceable(out_dir, UV_FILES["uv"], "uv output")


def _mask_image(raster) -> np.ndarray:
    m = np.zeros(raster.width * raster.height, dtype=np.uint8)
    m[raster.pixel] = np.where(raster.dilated, 128, 255)
    return np.repeat(m.reshape(raster.height, raster.width)[..., None], 3, axis=2)


def uv_stage(donor_path: str | os.PathLike, transfer_dir: str | os.PathLike, out_dir: str | os.PathLike,
             options: UVOptions | None = None, *, bundle_dir: str | os.PathLike | None = None,
             progress: Callable[..., None] | None = None) -> UVStageResult:
    """Run ``femtools uv``: unwrap the donor, bake the texture maps, give the model UVs.

    Parameters
    ----------
    donor_path : path-like
        The donor (BFM 2009 ``.mat`` / 2017 ``.h5``) the transfer used.
    transfer_dir : path-like
        Output of ``femtools transfer`` (holds ``correspondence.npz``).
    out_dir : path-like
        Created or replaced as a whole; a non-empty directory that is not a uv output is refused.
    options : UVOptions, optional
    bundle_dir : path-like, optional
        Model bundle (faces, mean face); default: the one ``transfer.json`` records.
    progress : callable(done, total, label), optional

    Raises
    ------
    InputError
        Naming the file: a donor that is not a disc ("donor with no UV-able disc"), a missing or
        mismatched correspondence map, a missing bundle, a bad destination. Nothing is written
        on failure.
    """
    from ..model import load_bundle
    from ..provenance import write_options
    from ..transfer.correspondence import load_map
    from ..transfer.stage import read_donor
    from .bake import rasterize, bake_vertex_maps, sample_texture, write_png
    from .model_uv import model_uv
    from .unwrap import unwrap_disc

    options = options or UVOptions()
    if not isinstance(options, UVOptions):
        raise OptionsError(f"options must be UVOptions, got {type(options).__name__}")
    t0 = time.perf_counter()
    seconds: dict = {}
    steps = 6

    step = step_timer(seconds, steps, progress)

    donor_path, transfer_dir, out_dir = Path(donor_path), Path(transfer_dir), Path(out_dir)
    _check_destination(out_dir)
    if not transfer_dir.is_dir():
        raise InputError(transfer_dir, "transfer directory does not exist: run `femtools transfer` first")
    map_path = transfer_dir / _CORRESPONDENCE
    if not map_path.is_file():
        raise InputError(map_path, "missing: run `femtools transfer` first (the model -> donor map)")
    cmap = load_map(map_path)
    donor = read_donor(donor_path)
    if cmap.n_donor != donor.n_vertices:
        raise InputError(map_path, f"map refers to {cmap.n_donor} donor vertices but {donor_path} has "
                                   f"{donor.n_vertices}: made against a different donor")
    bundle = Path(bundle_dir) if bundle_dir is not None else find_bundle(transfer_dir)
    model = load_bundle(bundle, mmap=True)
    if model.n_vertices != cmap.n_vertices:
        raise InputError(bundle, f"bundle has {model.n_vertices} vertices but {map_path} maps {cmap.n_vertices}")
    F_model = np.asarray(model.faces, dtype=np.int64)
    t = step(1, "read", t0)

    layout = unwrap_disc(donor.shape_mean, donor.F, method=options.method, name=str(donor_path))
    t = step(2, "unwrap", t)

    muv = model_uv(cmap, layout, F_model)
    t = step(3, "model_uv", t)

    raster = rasterize(layout.uv, layout.faces, options.texture_size, dilation_px=options.dilation_px)
    # xatlas splits vertices: per-vertex donor data is gathered onto the split vertices
    vmap = layout.vertex_map
    tex_mean = donor.tex_mean[vmap]
    basis = np.asarray(donor.tex_basis)
    n_pc = options.n_components(basis.shape[1])
    if layout.splits_vertices:
        basis = basis.reshape(donor.n_vertices, 3, -1)[vmap].reshape(3 * len(vmap), -1)
    t = step(4, "rasterize", t)

    summary = {"donor": str(donor_path), "transfer_dir": str(transfer_dir), "bundle_dir": str(bundle),
               "layout": layout.summary(), "model": muv.summary(len(F_model)),
               "texture": {"width": raster.width, "height": raster.height, "dilation_px": options.dilation_px,
                           "coverage": float(raster.covered.mean()),
                           "dilated_fraction": float(raster.dilated.sum() / raster.covered.size),
                           "n_components": n_pc, "pc_scaling": "unscaled basis columns; multiply by texture_std",
                           "image_convention": "row 0 = v 1; pixel centre u = (j + 0.5) / w, v = 1 - (i + 0.5) / h"}}
    warnings = []
    if not layout.bijective:
        warnings.append(f"donor UV layout is not bijective: {layout.n_flipped} flipped triangles, "
                        f"{layout.n_boundary_intersections} boundary crossings")
    if muv.n_flipped:
        warnings.append(f"{muv.n_flipped} model triangles ({muv.n_flipped / max(len(F_model), 1):.2%}) are flipped "
                        "in UV (model surface folding over the donor, e.g. beyond its border)")
    if muv.n_seam_faces:
        warnings.append(f"{muv.n_seam_faces} model triangles straddle a UV chart seam")

    paths: dict = {}
    with atomic_directory(out_dir) as tmp:
        save_npy(tmp / UV_FILES["donor_uv"], layout.uv)
        if layout.splits_vertices:
            save_npy(tmp / UV_FILES["donor_uv_faces"], layout.faces)
            save_npy(tmp / UV_FILES["donor_uv_vertex_map"], layout.vertex_map)
        save_npy(tmp / UV_FILES["model_uv"], muv.uv)
        mean_map = None
        for name, image in bake_vertex_maps(raster, tex_mean, basis, components=n_pc):
            if name == "mean":
                mean_map = image
                save_npy(tmp / UV_FILES["texture_mean"], image)
                write_png(tmp / UV_FILES["texture_mean_png"], image)
            else:
                save_npy(tmp / pc_file(int(name[3:])), image)
        save_npy(tmp / UV_FILES["texture_std"], np.asarray(donor.tex_std, dtype=np.float64)[:n_pc])
        write_png(tmp / UV_FILES["texture_mask"], _mask_image(raster))
        t = step(5, "bake", t)

        # the round trip the paper relies on: the map sampled at the model's UVs is its albedo
        per_vertex = cmap.with_mode("barycentric").apply(donor.tex_mean)
        diff = np.abs(sample_texture(mean_map, muv.uv) - per_vertex).max(1)
        roundtrip = {"mean": float(diff.mean()), "p99": float(np.quantile(diff, 0.99)), "max": float(diff.max())}
        summary["roundtrip"] = roundtrip
        if roundtrip["p99"] > options.roundtrip_tolerance:
            warnings.append(f"texture sampled at the model's UVs differs from the per-vertex albedo by "
                            f"{roundtrip['p99']:.3f} (p99) > {options.roundtrip_tolerance}")
        summary["warnings"] = warnings
        if options.render:
            from .qa_report import uv_report

            qa_dir = tmp / "qa"
            qa_dir.mkdir()
            uv_report(summary, layout, muv, model, tmp, n_pc, size=options.image_size).write_contents(qa_dir)
        seconds["qa"] = round(time.perf_counter() - t, 3)
        seconds["total"] = round(time.perf_counter() - t0, 3)
        write_json(tmp / UV_FILES["uv"], {**summary, "seconds": seconds})
        write_options(tmp, "uv", options, {"donor": donor_path, "correspondence": map_path, "bundle": bundle})
        for key, fname in UV_FILES.items():
            if (tmp / fname).is_file():
                paths[key] = out_dir / fname
        for k in range(n_pc):
            paths[f"pc_{k:03d}"] = out_dir / pc_file(k)
    if progress is not None:
        progress(steps, steps, "write")
    return UVStageResult(out_dir=out_dir, paths=paths, layout=layout, model=summary["model"], roundtrip=roundtrip,
                         n_components=n_pc, coverage=summary["texture"]["coverage"], warnings=tuple(warnings),
                         seconds=seconds)
