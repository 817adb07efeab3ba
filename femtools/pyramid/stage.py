"""The ``decimate`` stage: the QSlim pyramid with correspondence maps (paper II-C, Fig. 6).

Reads a model bundle (and optionally a transfer output, a UV output and a semantics output, each
through its stage's reader), decimates the mean face once per level and writes, as one directory
swapped in atomically (names and the reader :func:`~femtools.pyramid.artifacts.read_pyramid` in
``artifacts.py``)::

    out_dir/level_<k>/              one per level (k = target vertex count)
        bilinear.json, core.npy, ... the level's model bundle (femtools.model bundle format)
        maps.npz                     level_to_full, face, bary, nearest, distance, ... (maps.py)
        core_rows.npy                the level's core, vertex-major (artifacts.vertex_major_core)
        albedo_mean.npy, albedo_basis.npy, albedo_std.npy, segments_*.npy, segments.json
                                     (with ``transfer_dir``)
        model_uv.npy                 (with ``uv_dir``)
        semantics.json               (with ``semantics_dir``)
    out_dir/maps_between.npz         every level-to-level map (maps.save_between)
    out_dir/pyramid.json             counts, quality per level, warnings, timings
    out_dir/options.json             provenance
    out_dir/qa/index.html            the mean face at every level side by side, quality table
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..atomic import save_npy, write_json
from ..errors import OptionsError
from ..options import opt
from ..stage import StageResult, run_stage
from .artifacts import CORE_ROWS, LEVEL_MAP, MAPS_BETWEEN, PYRAMID_JSON, level_dirname, vertex_major_core
from .decimate import DEFAULT_METHOD, Method

__all__ = ["DecimateOptions", "DecimateResult", "decimate_stage", "build_pyramid", "Pyramid"]

STEPS = ("read", "decimate", "quality", "carry", "report")


@dataclass(frozen=True, kw_only=True)
class DecimateOptions:
    """Options of the ``decimate`` stage (levels from the paper: 8K, 4K, 2K)."""

    levels: tuple[int, ...] = opt((8000, 4000, 2000), "target vertex counts, strictly decreasing (paper: 8K, 4K, 2K)", min=4)
    method: Method = opt(
        DEFAULT_METHOD, "QSlim back end: MeshLab's quadric edge collapse without optimal placement (vertex subset, "
        "no flips) or fast-simplification (faster; vertices snapped back, may flip a few faces)")
    chained: bool = opt(True, "decimate each level from the previous one (nested levels: coarse vertices are "
                              "vertices of every finer level) instead of each from full resolution")
    quality_pairs: int = opt(10, "seeded training (identity, expression) pairs whose quality is reported besides the "
                                 "mean face's", min=0, max=10_000)
    seed: int = opt(0, "seed of the quality sample", min=0)
    render: bool = opt(True, "write the QA report with renders (needs off-screen OpenGL)")
    image_size: tuple[int, ...] = opt((360, 420), "width,height of one render panel in pixels", min=16, max=8192)

    def __post_init__(self):
        levels = tuple(int(k) for k in self.levels)
        object.__setattr__(self, "levels", levels)
        if not levels:
            raise OptionsError("levels: at least one level is needed")
        if min(levels) < 4:
            raise OptionsError(f"levels must be positive vertex counts, got {list(levels)}")
        if any(b >= a for a, b in zip(levels, levels[1:])):
            raise OptionsError(f"levels must be strictly decreasing, got {list(levels)}")
        if self.method not in ("pymeshlab", "fast-simplification"):
            raise OptionsError(f"method must be pymeshlab or fast-simplification, got {self.method!r}")
        if self.quality_pairs < 0:
            raise OptionsError(f"quality_pairs must be >= 0, got {self.quality_pairs}")
        if len(self.image_size) != 2 or min(self.image_size) < 16:
            raise OptionsError(f"image_size must be width,height >= 16 pixels, got {self.image_size}")


@dataclass(frozen=True, eq=False)
class Pyramid:
    """Levels and maps of one model (in memory).

    Attributes
    ----------
    V_mean : (n, 3) float64, mm
        Full-resolution mean face the decimation ran on.
    levels : list of Decimation
    maps : dict of int -> LevelMap
        By target vertex count.
    seconds : dict
        ``decimate`` and ``maps`` wall times.
    """

    V_mean: np.ndarray
    levels: list
    maps: dict
    seconds: dict


def build_pyramid(model, levels=(8000, 4000, 2000), *, method: Method = DEFAULT_METHOD, chained: bool = True,
                  name: str = "model") -> Pyramid:
    """Decimate a model's mean face to several levels and compute the maps.

    Parameters
    ----------
    model : BilinearModel
    levels : sequence of int
        Target vertex counts, strictly decreasing.
    method : {"pymeshlab", "fast-simplification"}
    chained : bool
        Each level from the previous (nested) or each from full resolution.
    name : str
        Names the model in errors (the bundle path).

    Raises
    ------
    OptionsError
        A level above the full vertex count (or unable to keep the boundary).
    MeshValidationError
        A non-manifold model mesh.
    """
    from .decimate import check_decimatable, decimate_chain, decimate_mesh
    from .maps import level_map

    V = model.synthesize(model.mu_alpha, model.mu_beta)
    F = np.asarray(model.faces)
    levels = [int(k) for k in levels]
    if levels and max(levels) > len(V):
        raise OptionsError(f"{name}: requested level of {max(levels)} vertices is above the model's "
                           f"{len(V)} vertices")
    t0 = time.perf_counter()
    if chained:
        decs = decimate_chain(V, F, levels, method=method, name=name)
    else:
        V, F, _ = check_decimatable(V, F, name=name)
        decs = [decimate_mesh(V, F, k, method=method, name=name, checked=True) for k in levels]
    t1 = time.perf_counter()
    maps = {d.target: level_map(V, d.V, d.F, d.source_index) for d in decs}
    t2 = time.perf_counter()
    return Pyramid(V_mean=V, levels=decs, maps=maps,
                   seconds={"decimate": round(t1 - t0, 4), "maps": round(t2 - t1, 4)})


@dataclass(frozen=True)
class DecimateResult(StageResult):
    """What :func:`decimate_stage` produced (``out_dir``, ``seconds``, ``warnings`` from :class:`StageResult`).

    Attributes
    ----------
    levels : dict of int -> dict
        Per target: ``n_vertices``, ``n_faces``, ``dir`` (Path), ``files`` and ``quality``.
    n_full_vertices : int
    """

    levels: dict
    n_full_vertices: int

    def summary(self) -> dict:
        return {"full_vertices": self.n_full_vertices,
                "levels": {str(k): {"vertices": v["n_vertices"], "faces": v["n_faces"]} for k, v in self.levels.items()},
                "warnings": list(self.warnings)}


def _level_warnings(quality: dict, full_loops: int) -> list[str]:
    warnings = []
    for k, q in quality.items():
        if abs(q.n_vertices - k) > 0.02 * k:
            warnings.append(f"level {k}: {q.n_vertices} vertices, more than 2% off the target")
        if not q.boundary_loops_kept:
            warnings.append(f"level {k}: {q.topology['n_boundary_loops']} boundary loops, full resolution has "
                            f"{full_loops}")
        if q.topology["n_nonmanifold_edges"]:
            warnings.append(f"level {k}: {q.topology['n_nonmanifold_edges']} non-manifold edges")
        if q.n_flipped_faces:
            warnings.append(f"level {k}: up to {q.n_flipped_faces} faces flipped against the full surface")
    return warnings


def _level_record(run, d, files: list, quality) -> dict:
    """A level's entry of ``pyramid.json``, with its UV atlas's quality (written by ``carry_uv``) and a
    warning when that atlas is not one-to-one though full resolution's is."""
    from ..uv.level_uv import LEVEL_ATLAS_JSON

    out = {"n_vertices": d.n_vertices, "n_faces": int(len(d.F)), "dir": run.final(level_dirname(d.target)),
           "files": files, "quality": quality.to_dict(), "seconds": round(d.seconds, 4)}
    p = run.tmp / level_dirname(d.target) / LEVEL_ATLAS_JSON
    if p.is_file():
        a = out["atlas"] = json.loads(p.read_text())
        # (UVs that fold at full resolution already, per-vertex ones from before the atlas, are the uv
        # stage's to report; the level cannot be better)
        if a["full_atlas_one_to_one"] and not a["one_to_one"]:
            run.warnings.append(f"level {d.target}: its UV atlas is not one-to-one ({a['n_flipped']} flipped, "
                                f"{a['n_degenerate']} degenerate, {a['n_overlap_pixels']} overlapping raster samples)")
    return out


def _write_level(ldir: Path, d, lmap, model, options, *, bundle_dir: Path, source: str, transfer, model_uv,
                 semantics) -> list[str]:
    """One level folder: its model bundle, maps and the carried data (each by its owner's writer)."""
    from ..model.bundle import META as BUNDLE_META
    from ..model.bundle import write_bundle_files
    from ..semantics import carry_semantics, write_semantics
    from ..semantics.artifacts import SEMANTICS_FILE
    from .carry import carry_transfer, carry_uv, level_model
    from .maps import save_level_map

    ldir.mkdir()
    info = {"target": d.target, "method": d.method, "chained": options.chained, "source": source}
    lm = level_model(model, d.source_index, d.F, info=info)
    write_bundle_files(ldir, lm, options=options, inputs={"bundle": bundle_dir / BUNDLE_META}, stage="decimate")
    save_level_map(ldir / LEVEL_MAP, lmap)
    # written once here, so that no fitting process rebuilds it (fitting.build.load_fit_build maps it)
    save_npy(ldir / CORE_ROWS, vertex_major_core(lm.core))
    files = [LEVEL_MAP, CORE_ROWS]
    n = model.n_vertices
    if transfer is not None:
        files += carry_transfer(transfer, d.source_index, ldir, n_full=n)
    if model_uv is not None:
        files += carry_uv(model_uv, d.source_index, ldir, n_full=n, full_faces=model.faces, level_faces=d.F,
                          full_V=model.synthesize(model.mu_alpha, model.mu_beta))
    if semantics is not None:
        # the level's own positions let contours be re-snapped as smooth paths on the level mesh
        write_semantics(ldir / SEMANTICS_FILE, carry_semantics(semantics, lmap, lmap.level_to_full, d.F, level_V=d.V))
        files.append(SEMANTICS_FILE)
    return files


def decimate_stage(bundle_dir: str | os.PathLike, out_dir: str | os.PathLike, options: DecimateOptions | None = None,
                   *, transfer_dir: str | os.PathLike | None = None, uv_dir: str | os.PathLike | None = None,
                   semantics_dir: str | os.PathLike | None = None,
                   progress: Callable[..., None] | None = None) -> DecimateResult:
    """Run ``femtools decimate``: levels, maps, carried model and data, quality, QA report.

    Parameters
    ----------
    bundle_dir : path-like
        Full-resolution model bundle.
    out_dir : path-like
        Created or replaced as a whole (a non-empty directory that is not a decimate output is
        refused). Nothing is written on failure.
    options : DecimateOptions, optional
    transfer_dir : path-like, optional
        A ``femtools transfer`` output: its albedo and segment arrays are carried per level.
    uv_dir : path-like, optional
        A ``femtools uv`` output: its model atlas is carried (``femtools.uv.level_uv.level_atlas``).
    semantics_dir : path-like, optional
        A ``femtools semantics`` output (or its ``semantics.json``), handed to
        ``femtools.semantics.carry_semantics`` per level.
    progress : callable(done, total, label), optional

    Raises
    ------
    OptionsError
        A level above the model's vertex count.
    MeshValidationError
        A non-manifold model mesh.
    InputError
        Bad bundle, transfer, UV or semantics inputs, or a destination that is not ours.
    """
    from ..geometry.topology import mesh_stats
    from ..model import load_bundle
    from ..semantics.artifacts import read_semantics_output
    from ..transfer.artifacts import read_transfer
    from ..uv.artifacts import read_model_uv
    from .maps import save_between
    from .quality import level_quality

    with run_stage("decimate", out_dir, options, DecimateOptions, marker=PYRAMID_JSON, what="decimate output",
                   steps=STEPS, progress=progress) as run:
        options = run.options
        with run.step("read"):
            bundle_dir = Path(bundle_dir)
            model = load_bundle(bundle_dir, mmap=True)
            n = model.n_vertices
            transfer = read_transfer(transfer_dir, n_vertices=n, correspondence=False) if transfer_dir is not None else None
            model_uv = read_model_uv(uv_dir, n, atlas=True, faces=model.faces) if uv_dir is not None else None
            sem = read_semantics_output(semantics_dir, n_vertices=n) if semantics_dir is not None else None
            run.inputs.update({k: v for k, v in (("bundle", bundle_dir), ("transfer_dir", transfer_dir),
                                                 ("uv_dir", uv_dir), ("semantics", semantics_dir)) if v is not None})
        with run.step("decimate"):
            pyr = build_pyramid(model, options.levels, method=options.method, chained=options.chained,
                                name=str(bundle_dir / "faces.npy"))
        with run.step("quality"):
            full_loops = mesh_stats(pyr.V_mean, model.faces).n_boundary_loops
            quality = level_quality(model, [(d.target, d.source_index, d.F) for d in pyr.levels],
                                    n_pairs=options.quality_pairs, seed=options.seed, full_loops=full_loops)
            run.warnings.extend(_level_warnings(quality, full_loops))
        levels_out: dict = {}
        with run.step("carry"):
            for d in pyr.levels:
                files = _write_level(run.tmp / level_dirname(d.target), d, pyr.maps[d.target], model, options,
                                     bundle_dir=bundle_dir, source=run.record(bundle_dir), transfer=transfer,
                                     model_uv=model_uv, semantics=sem)
                levels_out[d.target] = _level_record(run, d, files, quality[d.target])
            save_between(run.tmp / MAPS_BETWEEN, pyr.maps)
        with run.step("report"):
            if options.render:
                from .report import pyramid_report

                run.write_report(pyramid_report(model, pyr, quality, run.warnings, size=options.image_size,
                                                atlas={k: v["atlas"] for k, v in levels_out.items() if "atlas" in v}))
        seconds = {**run.seconds, **pyr.seconds, "total": run.elapsed()}
        write_json(run.tmp / PYRAMID_JSON, {
            "n_full_vertices": n, "n_full_faces": int(len(model.faces)), "full_boundary_loops": full_loops,
            "method": options.method, "chained": options.chained,
            "levels": {str(k): {**{a: b for a, b in v.items() if a != "dir"}, "dir": v["dir"].name}
                       for k, v in levels_out.items()},
            "warnings": run.warnings, "seconds": seconds, "bundle": run.record(bundle_dir)})
    return DecimateResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings), levels=levels_out,
                          n_full_vertices=n)
