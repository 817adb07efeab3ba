"""The ``uv`` stage: donor UV atlas, dense albedo texture maps, model UVs (paper II-B, Fig. 4).

Reads the donor (BFM 2009 ``.mat`` / 2017 ``.h5``), the transfer output (its correspondence map,
through :func:`~femtools.transfer.artifacts.read_transfer`) and the model bundle (for the faces;
``bundle_dir`` or the one the transfer records) and writes, as one directory swapped in
atomically (file names in :data:`UV_FILES`, reader :func:`~femtools.uv.artifacts.read_uv`)::

    out_dir/donor_uv.npy          (n_donor, 2) float64 UVs in [0, 1]^2 (LSCM: donor vertex order;
                                  xatlas: split vertices, with donor_uv_faces.npy and
                                  donor_uv_vertex_map.npy)
    out_dir/model_uv.npy          (n, 2) float64 UVs of the model's vertices (model order) in the model
                                  atlas (:mod:`femtools.uv.atlas`): exact on every face off a seam
    out_dir/model_atlas_uv.npy    (k, 2) float64 atlas UVs: the n rows of model_uv.npy, then the
                                  copies of seam vertices
    out_dir/model_atlas_faces.npy (m, 3) int64 rows of model_atlas_uv.npy per model face corner
    out_dir/model_atlas_vertex_map.npy  (k,) int64 model vertex of each row
    out_dir/model_atlas_chart.npy (m,) int64 chart of each model face (0: the donor chart)
    out_dir/model_atlas_seams.npy (s, 2) int64 model edges whose faces give them different UV rows
    out_dir/texture_mean.png      8-bit sRGB mean albedo map, (h, w) pixels, row 0 = v = 1
    out_dir/texture_mean.npy      (h, w, 3) float32 mean albedo, RGB in [0, 1]
    out_dir/texture_pc_000.npy..  (h, w, 3) float32 per component: the donor basis column's
                                  per-vertex values, *unscaled* (unit-norm columns)
    out_dir/texture_std.npy       (K,) float64 coefficient standard deviations, so a texture is
                                  mean + sum_k c_k * std[k] * pc_k with c_k ~ N(0, 1)
    out_dir/texture_mask.png      8-bit mask: 255 covered, 128 dilation margin, 0 empty (donor
                                  holes such as open eyes and mouth are empty but for the margin)
    out_dir/uv.json               layout (solver, bijectivity, distortion, filled holes), model
                                  flips and seams, model vertices on / over donor holes, texture
                                  round-trip error, timings
    out_dir/options.json          provenance
    out_dir/qa/index.html         UV layout, Fig. 4 maps, textured model
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from ..atomic import save_npy, write_json
from ..errors import InputError, OptionsError
from ..options import opt
from ..stage import StageResult, run_stage
from .artifacts import UV_FILES, UV_JSON, pc_file
from .atlas import atlas_quality
from .unwrap import METHODS, UVResult

__all__ = ["UVOptions", "UVStageResult", "uv_stage"]

STEPS = ("read", "unwrap", "model_uv", "atlas", "rasterize", "bake", "qa")


@dataclass(frozen=True, kw_only=True)
class UVOptions:
    """Options of the ``uv`` stage."""

    method: Literal["lscm", "xatlas"] = opt(
        "lscm", "unwrapping: lscm (one least-squares conformal chart, libigl; holes stay holes, vertex order kept; "
                "xatlas if the donor is no disc with its holes filled) or xatlas (packed charts, seams split)")
    repair: bool = opt(True, "when the LSCM layout is not one-to-one, re-lay a patch around its folds (Tutte + SLIM on "
                             "a conformal energy, which never flips a triangle), else the whole disc")
    hole_tolerance_mm: float = opt(
        1.0, "a model vertex whose closest donor point is on a hole's rim and farther than this (mm) counts as over "
             "the hole (it takes the rim's UV; counted in uv.json)", min=0)
    texture_size: int = opt(1024, "texture width = height in pixels", min=16, max=16384)
    atlas: bool = opt(True, "give the model parts beyond the donor (scalp, ears, neck: faces folded or collapsed in the "
                            "donor-mapped UVs) charts of their own, packed beside the donor chart; off: donor-mapped UVs only")
    beyond_mm: float = opt(2.0, "a model vertex farther than this (mm) from the donor surface is beyond the donor: its "
                                "faces leave the donor chart for charts of their own", gt=0)
    atlas_density: float = opt(0.5, "texels per mm of the charts beyond the donor, relative to the donor chart's "
                                    "(1: the same)", gt=0, max=4)
    dilation_px: int = opt(8, "margin in pixels filled around the charts from the nearest covered pixel", min=0, max=256)
    components: str = opt("all", "principal components to bake: 'all' or a count (the first N)")
    render: bool = opt(True, "write the QA report with figures (needs off-screen OpenGL)")
    image_size: tuple[int, ...] = opt((400, 400), "width,height of one rendered panel in pixels", min=16, max=8192)
    roundtrip_tolerance: float = opt(
        0.02, "warn when the mean texture sampled at the model's UVs differs from the per-vertex transferred "
              "albedo by more than this (RGB in [0, 1], 99th percentile)", gt=0)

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
        if not self.hole_tolerance_mm >= 0:
            raise OptionsError(f"hole_tolerance_mm must be >= 0, got {self.hole_tolerance_mm}")
        if not self.beyond_mm > 0:
            raise OptionsError(f"beyond_mm must be > 0, got {self.beyond_mm}")
        if not 0 < self.atlas_density <= 4:
            raise OptionsError(f"atlas_density must be in (0, 4], got {self.atlas_density}")
        if not self.roundtrip_tolerance > 0:
            raise OptionsError(f"roundtrip_tolerance must be > 0, got {self.roundtrip_tolerance}")

    def n_components(self, available: int) -> int:
        """How many components to bake out of ``available``."""
        return available if self.components == "all" else min(int(self.components), available)


@dataclass(frozen=True)
class UVStageResult(StageResult):
    """What :func:`uv_stage` produced (``out_dir``, ``seconds``, ``warnings`` from :class:`StageResult`).

    Attributes
    ----------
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
    """

    paths: dict
    layout: UVResult
    model: dict
    roundtrip: dict
    n_components: int
    coverage: float

    def summary(self) -> dict:
        lay = self.layout.summary()
        return {"method": lay["method"], "bijective": lay["bijective"], "flipped": lay["n_flipped"],
                "coverage": round(self.coverage, 3), "components": self.n_components, "roundtrip": self.roundtrip,
                "warnings": list(self.warnings)}


def _mask_image(raster) -> np.ndarray:
    m = np.zeros(raster.width * raster.height, dtype=np.uint8)
    m[raster.pixel] = np.where(raster.dilated, 128, 255)
    return np.repeat(m.reshape(raster.height, raster.width)[..., None], 3, axis=2)


def hole_pixels(layout, raster) -> dict:
    """Texture pixels whose centre lies in a donor hole, split by what the mask gives them.

    A hole is the inside of its rim polygon in UV (the layout certifies the rims simple);
    ``empty`` pixels have no value, ``margin`` pixels were filled by the dilation from the rim.
    """
    from matplotlib.path import Path as Polygon

    from .bake import pixel_centres

    if not layout.n_holes:
        return {"total": 0, "margin": 0, "empty": 0}
    centres = pixel_centres(raster.width, raster.height).reshape(-1, 2)
    inside = np.zeros(len(centres), dtype=bool)
    for rim in layout.holes:
        ring = layout.uv[rim]
        # only the pixels in the rim's box: a hole is a small part of a 1024^2 texture
        box = np.flatnonzero(((centres >= ring.min(0)) & (centres <= ring.max(0))).all(1))
        inside[box] |= Polygon(ring).contains_points(centres[box])
    inside = inside.reshape(raster.height, raster.width) & ~raster.covered
    filled = raster.filled
    return {"total": int(inside.sum()), "margin": int((inside & filled).sum()), "empty": int((inside & ~filled).sum())}


def layout_warnings(layout) -> list[str]:
    """What the donor layout needs to be told about: a fallback, a repair, no bijectivity."""
    out = []
    if layout.fallback_reason:
        out.append(f"donor {layout.fallback_reason}: laid out with xatlas charts ({layout.n_charts} charts)")
    if layout.repair_reason:
        out.append(layout.repair_reason)
    if layout.n_unreferenced:
        out.append(f"{layout.n_unreferenced} donor vertices are used by no face: they take their nearest vertex's UV "
                   "(no texel and no model UV depends on them)")
    if not layout.bijective:
        out.append(f"donor UV layout is not bijective: {layout.n_flipped} flipped triangles, "
                   f"{layout.n_boundary_intersections} boundary crossings, max covering {layout.max_covering}")
    return out


def _read_inputs(donor_path: Path, transfer_dir, bundle_dir):
    """The transfer output, the donor and the model bundle, checked to belong together."""
    from ..datasets.bfm import read_donor
    from ..model import load_bundle
    from ..transfer.artifacts import read_transfer

    tr = read_transfer(transfer_dir)
    donor = read_donor(donor_path)
    if tr.cmap.n_donor != donor.n_vertices:
        raise InputError(tr.path("correspondence"), f"map refers to {tr.cmap.n_donor} donor vertices but "
                         f"{donor_path} has {donor.n_vertices}: made against a different donor")
    bundle = Path(bundle_dir) if bundle_dir is not None else tr.bundle_dir
    if bundle is None:
        raise InputError(tr.directory, "the transfer does not record the model bundle; pass it with --bundle")
    model = load_bundle(bundle, mmap=True)
    if model.n_vertices != tr.cmap.n_vertices:
        raise InputError(bundle, f"bundle has {model.n_vertices} vertices but {tr.path('correspondence')} "
                                 f"maps {tr.cmap.n_vertices}")
    return tr, donor, model, bundle


def _model_warnings(muv, m: dict, n_faces: int, atlas: bool = False) -> list[str]:
    out = []
    if muv.n_flipped:
        over = f"; {m['n_flipped_over_hole']} of them over donor holes" if m["n_flipped_over_hole"] else ""
        out.append(f"{muv.n_flipped} model triangles ({muv.n_flipped / max(n_faces, 1):.2%}) are flipped in UV "
                   f"(model surface folding over the donor, e.g. beyond its border{over}) in the donor-mapped UVs"
                   + ("; the model atlas lays them out as charts of their own" if atlas else ""))
    if muv.n_seam_faces:
        out.append(f"{muv.n_seam_faces} model triangles straddle a UV chart seam")
    return out


def _write_maps(tmp: Path, layout, atlas, raster, tex_mean, basis, tex_std, n_pc: int) -> np.ndarray:
    """The layout (placed in the atlas), the model atlas and every texture map into ``tmp``; returns the mean map."""
    from .artifacts import write_model_atlas
    from .bake import bake_vertex_maps, write_png

    save_npy(tmp / UV_FILES["donor_uv"], layout.uv)
    if layout.splits_vertices:
        save_npy(tmp / UV_FILES["donor_uv_faces"], layout.faces)
        save_npy(tmp / UV_FILES["donor_uv_vertex_map"], layout.vertex_map)
    write_model_atlas(tmp, atlas)
    mean_map = None
    for name, image in bake_vertex_maps(raster, tex_mean, basis, components=n_pc):
        if name == "mean":
            mean_map = image
            save_npy(tmp / UV_FILES["texture_mean"], image)
            write_png(tmp / UV_FILES["texture_mean_png"], image)
        else:
            save_npy(tmp / pc_file(int(name[3:])), image)
    save_npy(tmp / UV_FILES["texture_std"], np.asarray(tex_std, dtype=np.float64)[:n_pc])
    write_png(tmp / UV_FILES["texture_mask"], _mask_image(raster))
    return mean_map


def _model_atlas(model, F_model, muv, cmap, layout, options):
    """The model atlas (:func:`~.atlas.build_atlas`), or the donor-mapped UVs as one chart when ``atlas`` is off."""
    from .atlas import ModelAtlas, build_atlas

    n = len(muv.uv)
    if not options.atlas:
        return ModelAtlas(uv=muv.uv, faces_uv=F_model, vertex_map=np.arange(n), chart=np.zeros(len(F_model), np.int64))
    V = model.synthesize(model.mu_alpha, model.mu_beta)
    return build_atlas(V, F_model, muv.uv, cmap.surface_distance, layout.uv, beyond_mm=options.beyond_mm,
                       density=options.atlas_density, gap_px=max(4, 2 * options.dilation_px + 4),
                       texture_size=options.texture_size)


def place_layout(layout, atlas):
    """The donor layout moved to where the atlas puts the donor chart (itself when the atlas keeps it): the
    texture maps are baked where it lands."""
    import dataclasses

    if atlas.donor_scale == 1.0 and not atlas.donor_offset.any():
        return layout
    return dataclasses.replace(layout, uv=atlas.place(layout.uv), fill_uv=atlas.place(layout.fill_uv))


def atlas_raster(layout, atlas, donor, cmap, options, n_pc: int):
    """One raster of the atlas: the donor layout's triangles (baked from the donor's per-vertex albedo, as
    before) and the own charts' triangles (from the albedo the transfer gives the model's vertices).

    Returns ``(raster, tex_mean (k, 3), basis (3k, n_pc))`` over the raster's vertices: the donor
    layout's, then the atlas rows the own charts use.
    """
    from .bake import rasterize

    # xatlas splits vertices: per-vertex donor data is gathered onto the split vertices
    vmap = layout.vertex_map
    tex_mean = donor.tex_mean[vmap]
    basis = np.asarray(donor.tex_basis)[:, :n_pc]
    if layout.splits_vertices:
        basis = basis.reshape(donor.n_vertices, 3, -1)[vmap].reshape(3 * len(vmap), -1)
    own = ~atlas.donor_faces
    if not own.any():
        raster = rasterize(layout.uv, layout.faces, options.texture_size, dilation_px=options.dilation_px)
        return raster, tex_mean, basis
    rows, local = np.unique(atlas.faces_uv[own], return_inverse=True)
    L = len(layout.uv)
    uv = np.concatenate([layout.uv, atlas.uv[rows]])
    faces = np.concatenate([layout.faces, L + local.reshape(-1, 3)])
    bary = cmap.with_mode("barycentric")
    model_vertex = atlas.vertex_map[rows]
    # the PCA albedo is per vertex on the model too (the transfer's map), so the own charts bake like the donor's
    own_mean = bary.apply(donor.tex_mean)[model_vertex]
    own_basis = bary.apply(np.asarray(donor.tex_basis)[:, :n_pc].reshape(donor.n_vertices, 3, -1))[model_vertex]
    raster = rasterize(uv, faces, options.texture_size, dilation_px=options.dilation_px)
    return (raster, np.concatenate([tex_mean, own_mean]),
            np.concatenate([basis, own_basis.reshape(3 * len(rows), -1)]))


def uv_stage(donor_path: str | os.PathLike, transfer_dir: str | os.PathLike, out_dir: str | os.PathLike,
             options: UVOptions | None = None, *, bundle_dir: str | os.PathLike | None = None,
             progress: Callable[..., None] | None = None) -> UVStageResult:
    """Run ``femtools uv``: unwrap the donor, bake the texture maps, give the model UVs.

    Parameters
    ----------
    donor_path : path-like
        The donor (BFM 2009 ``.mat`` / 2017 ``.h5``) the transfer used.
    transfer_dir : path-like
        Output of ``femtools transfer`` (its correspondence map).
    out_dir : path-like
        Created or replaced as a whole; a non-empty directory that is not a uv output is refused.
    options : UVOptions, optional
    bundle_dir : path-like, optional
        Model bundle (faces, mean face); default: the one the transfer records.
    progress : callable(done, total, label), optional

    Raises
    ------
    InputError
        Naming the file: a donor no unwrapper takes ("donor with no UV-able surface": non-manifold,
        duplicate faces, inconsistent winding), a missing or
        mismatched correspondence map, a missing bundle, a bad destination. Nothing is written
        on failure.
    """
    from .bake import sample_texture
    from .model_uv import HOLE_POLICY, model_uv
    from .unwrap import unwrap_disc

    with run_stage("uv", out_dir, options, UVOptions, marker=UV_JSON, what="uv output", steps=STEPS,
                   progress=progress) as run:
        options = run.options
        with run.step("read"):
            donor_path = Path(donor_path)
            tr, donor, model, bundle = _read_inputs(donor_path, transfer_dir, bundle_dir)
            cmap, F_model = tr.cmap, np.asarray(model.faces, dtype=np.int64)
            run.inputs.update(donor=donor_path, correspondence=tr.path("correspondence"), bundle=bundle)
        with run.step("unwrap"):
            layout = unwrap_disc(donor.shape_mean, donor.F, method=options.method, name=str(donor_path),
                                 repair=options.repair)
        with run.step("model_uv"):
            muv = model_uv(cmap, layout, F_model, hole_tolerance_mm=options.hole_tolerance_mm)
        with run.step("atlas"):
            atlas = _model_atlas(model, F_model, muv, cmap, layout, options)
            layout = place_layout(layout, atlas)
        with run.step("rasterize"):
            n_pc = options.n_components(np.shape(donor.tex_basis)[1])
            raster, tex_mean, basis = atlas_raster(layout, atlas, donor, cmap, options, n_pc)
            holes = hole_pixels(layout, raster)
        summary = {"donor": run.record(donor_path), "transfer_dir": run.record(tr.directory),
                   "bundle_dir": run.record(bundle), "layout": layout.summary(), "model": muv.summary(len(F_model)),
                   "atlas": atlas_quality(atlas, model.synthesize(model.mu_alpha, model.mu_beta), F_model),
                   "texture": {"width": raster.width, "height": raster.height, "dilation_px": options.dilation_px,
                               "coverage": float(raster.covered.mean()),
                               "dilated_fraction": float(raster.dilated.sum() / raster.covered.size),
                               "hole_pixels": holes,
                               "n_components": n_pc, "pc_scaling": "unscaled basis columns; multiply by texture_std",
                               "image_convention": "row 0 = v 1; pixel centre u = (j + 0.5) / w, "
                                                   "v = 1 - (i + 0.5) / h"},
                   "holes": [{**h, **c} for h, c in zip(layout.hole_summaries(), muv.hole_counts(layout.n_holes))],
                   "hole_policy": HOLE_POLICY}
        run.warnings.extend(layout_warnings(layout) + _model_warnings(muv, summary["model"], len(F_model),
                                                                        options.atlas))
        tmp = run.tmp
        with run.step("bake"):
            mean_map = _write_maps(tmp, layout, atlas, raster, tex_mean, basis, donor.tex_std, n_pc)
        with run.step("qa"):
            # the round trip the paper relies on: the map sampled at the model's UVs is its albedo
            per_vertex = cmap.with_mode("barycentric").apply(donor.tex_mean)
            diff = np.abs(sample_texture(mean_map, atlas.uv[:len(per_vertex)]) - per_vertex).max(1)
            roundtrip = {"mean": float(diff.mean()), "p99": float(np.quantile(diff, 0.99)), "max": float(diff.max())}
            summary["roundtrip"] = roundtrip
            if roundtrip["p99"] > options.roundtrip_tolerance:
                run.warnings.append(f"texture sampled at the model's UVs differs from the per-vertex albedo by "
                                    f"{roundtrip['p99']:.3f} (p99) > {options.roundtrip_tolerance}")
            summary["warnings"] = run.warnings
            if options.render:
                from .qa_report import uv_report

                run.write_report(uv_report(summary, layout, muv, model, tmp, n_pc, size=options.image_size,
                                           atlas=atlas))
        write_json(tmp / UV_JSON, {**summary, "seconds": {**run.seconds, "total": run.elapsed()}})
        paths = {key: run.final(f) for key, f in UV_FILES.items() if (tmp / f).is_file() or key == "options"}
        paths.update({f"pc_{k:03d}": run.final(pc_file(k)) for k in range(n_pc)})
    return UVStageResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings), paths=paths,
                         layout=layout, model=summary["model"], roundtrip=roundtrip, n_components=n_pc,
                         coverage=summary["texture"]["coverage"])
