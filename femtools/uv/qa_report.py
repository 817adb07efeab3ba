"""QA report of the ``uv`` stage: UV layout, texture maps like the paper's Fig. 4, textured model."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..reporting.report import Report

__all__ = ["uv_report", "layout_figure", "maps_figure", "level_atlas_rows", "level_atlas_section"]


def _edges(F: np.ndarray) -> np.ndarray:
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    return np.unique(E, axis=0)


def layout_figure(donor_uv, donor_F, model_uv=None, model_F=None, flipped=None, holes=()) -> bytes:
    """Wireframes in UV space: the donor layout, and the model's UVs over it (flips in red).

    Parameters
    ----------
    donor_uv : (k, 2) float64
    donor_F : (m, 3) int64
    model_uv : (n, 2) float64, optional
    model_F : (f, 3) int64, optional
    flipped : (g,) int64, optional
        Model faces drawn filled in red.
    holes : sequence of (h_i,) int64
        Donor hole rims (indices into ``donor_uv``), outlined in orange on both panels.
    """
    from matplotlib.collections import PolyCollection
    from matplotlib.patches import Rectangle

    from ..reporting.plots import _figure, _png

    panels = 1 if model_uv is None else 2
    fig = _figure((5.0 * panels, 5.2))
    axes = fig.subplots(1, panels, squeeze=False)[0]
    items = [(donor_uv, donor_F, "donor layout")]
    if model_uv is not None:
        items.append((model_uv, model_F, "model UVs (through the correspondence)"))
    for ax, (uv, F, title) in zip(axes, items):
        E = _edges(np.asarray(F))
        # One NaN-separated polyline instead of a LineCollection: a collection builds a Path per
        # segment (150K for the donor), which took seconds; the axes limits are fixed anyway.
        seg = np.asarray(uv)[E]
        nan = np.full(len(seg), np.nan)
        ax.plot(np.column_stack([seg[:, 0, 0], seg[:, 1, 0], nan]).ravel(),
                np.column_stack([seg[:, 0, 1], seg[:, 1, 1], nan]).ravel(),
                linewidth=0.15, color="#1f3b73", in_layout=False)
        for rim in holes:
            ring = np.asarray(donor_uv)[np.append(np.asarray(rim), rim[0])]
            ax.plot(ring[:, 0], ring[:, 1], color="#e07b00", linewidth=1.0, in_layout=False)
        if holes and title.startswith("donor"):
            title += f", {len(holes)} holes (orange)"
        if title.startswith("model") and flipped is not None and len(flipped):
            ax.add_collection(PolyCollection(np.asarray(uv)[np.asarray(F)[flipped]], facecolors="red",
                                             edgecolors="red", linewidths=0.5))
            title += f", {len(flipped)} flipped (red)"
        ax.add_patch(Rectangle(
            (0, 0), 1, 1, fill=False, edgecolor="grey", linewidth=0.8))
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.02, 1.02)
        ax.set_aspect("equal")
        ax.set_xlabel("u")
        ax.set_ylabel("v")
        ax.set_title(title, fontsize=10)
    return _png(fig)


def maps_figure(mean_map, pc_maps, std, mask) -> bytes:
    """Fig. 4: the mean texture and the first component maps (diverging colormap).

    Parameters
    ----------
    mean_map : (h, w, 3) float in [0, 1]
    pc_maps : list of (h, w, 3) float
        Unscaled component maps; each is shown scaled by its ``std`` and averaged over RGB
        (the luminance-like direction), clipped symmetrically at its 99th percentile.
    std : (K,) float
    mask : (h, w) bool
        Pixels with a value; the rest is left white.
    """
    from ..reporting.plots import _figure, _png

    n = 1 + len(pc_maps)
    ncols = 2 if n > 1 else 1
    nrows = int(np.ceil(n / ncols))
    fig = _figure((4.2 * ncols, 4.0 * nrows))
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    rgba = np.concatenate([np.clip(mean_map, 0, 1), mask[..., None].astype(float)], axis=2)
    axes[0].imshow(rgba, interpolation="antialiased")
    axes[0].set_title("mean", fontsize=10)
    for k, (ax, pc) in enumerate(zip(axes[1:], pc_maps)):
        m = np.asarray(pc, dtype=np.float64).mean(axis=2) * float(std[k])
        lim = float(np.quantile(np.abs(m[mask]), 0.99)) if mask.any() else 1.0
        lim = lim if lim > 0 else 1.0
        im = ax.imshow(np.where(mask, m, np.nan), cmap="RdBu_r", vmin=-lim, vmax=lim, interpolation="antialiased")
        ax.set_title(f"component {k + 1} (x std, mean of RGB)", fontsize=10)
        fig.colorbar(im, ax=ax, shrink=0.8)
    for ax in axes:
        ax.set_axis_off()
    return _png(fig)


def atlas_figure(atlas) -> bytes:
    """The model atlas in the unit square: the donor chart in blue, the own charts in green, seams in red."""
    from matplotlib.patches import Rectangle

    from ..reporting.plots import _figure, _png

    fig = _figure((5.5, 5.7))
    ax = fig.subplots(1, 1)
    uv = atlas.uv
    for mask, colour in ((atlas.donor_faces, "#1f3b73"), (~atlas.donor_faces, "#2a8a3a")):
        seg = uv[_edges(atlas.faces_uv[mask])] if mask.any() else np.zeros((0, 2, 2))
        nan = np.full(len(seg), np.nan)
        ax.plot(np.column_stack([seg[:, 0, 0], seg[:, 1, 0], nan]).ravel(),
                np.column_stack([seg[:, 0, 1], seg[:, 1, 1], nan]).ravel(), linewidth=0.15, color=colour,
                in_layout=False)
    ax.add_patch(Rectangle((0, 0), 1, 1, fill=False, edgecolor="grey", linewidth=0.8))
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
    ax.set_aspect("equal")
    ax.set_title(f"model atlas: {atlas.n_charts} charts (donor chart blue, own charts green), "
                 f"{len(atlas.seams)} seam edges", fontsize=9)
    return _png(fig)


def _atlas_section(rep: Report, summary: dict, atlas) -> None:
    a = summary.get("atlas")
    if not a or atlas is None:
        return
    rep.add_heading("Model atlas")
    rep.add_paragraph("The model's own atlas: the donor-mapped UVs where the donor covers the model (one similarity "
                      f"places the donor layout, scale {a['donor_scale']:.4g}), the faces beyond the donor (folded, "
                      "collapsed or off the donor surface) laid out as charts of their own by xatlas and packed "
                      "beside it. The texture maps are baked in this atlas; the counts that must be 0 are flipped, "
                      "degenerate, boundary crossings and overlapping raster samples.")
    keys = ("n_charts", "n_donor_faces", "n_own_faces", "n_uv_rows", "n_split_vertices", "n_seam_edges", "n_flipped",
            "n_degenerate", "n_boundary_intersections", "max_covering", "n_overlap_pixels", "overlap_raster_px",
            "coverage", "conformal_median", "conformal_p95")
    rep.add_key_values({k: a[k] for k in keys if k in a},
                       caption="Model atlas: charts, seams, the one-to-one counts (0 expected; max covering 1), "
                               "coverage (UV area of the model's triangles in the unit square) and angle distortion")
    charts = sorted(a["charts"], key=lambda c: -c["area_share_3d"])[:12]
    rep.add_table(charts, caption="Charts, largest 3D area first (at most 12): area share in 3D and in UV, stretch "
                                  "(texels per mm relative to the donor chart) and conformal ratio s1/s2")
    rep.add_image("model_atlas", atlas_figure(atlas), caption="The model atlas the texture maps are baked in.")


def level_atlas_rows(levels: dict) -> list[dict]:
    """One table row per pyramid level from its atlas quality (``model_atlas_quality.json``)."""
    rows = []
    for k, a in sorted(levels.items(), key=lambda kv: -int(kv[0])):
        m, e = a.get("make", {}), a.get("lookup_error", {})
        r3 = (lambda key: round(a[key], 3) if key in a else None)  # noqa: E731
        rows.append({"level": int(k), "one-to-one": a["one_to_one"], "flipped": a["n_flipped"],
                     "degenerate": a["n_degenerate"], "crossings": a.get("n_boundary_intersections"),
                     "overlap px": a.get("n_overlap_pixels"), "max covering": a.get("max_covering"),
                     "coverage": r3("coverage"), "conformal median": r3("conformal_median"),
                     "conformal p95": r3("conformal_p95"), "seam edges": a.get("n_seam_edges"),
                     "spanning seams": m.get("n_straddling"), "projected rows": m.get("n_projected_rows"),
                     "repaired rows": m.get("n_repaired_rows"),
                     "lookup median mm": round(e["median_mm"], 3) if e else None,
                     "lookup p95 mm": round(e["p95_mm"], 3) if e else None})
    return rows


def level_atlas_section(rep: Report, levels: dict) -> None:
    """The model atlas section of a report for the pyramid's levels (the decimate stage's report)."""
    rep.add_heading("Model atlas per level")
    rep.add_paragraph("Each level's UVs are the full atlas's where the level's face lies in one chart; a face whose "
                      "vertices share no chart (it spans a seam the decimation did not keep) takes its chart's UV "
                      "of the closest point of that chart's surface for the corner the chart lacks, and faces "
                      "left flipped, degenerate or overlapping are re-laid locally (LSCM, the seam held) or moved "
                      "to another chart of their vertices. The counts that must be 0 are flipped, degenerate, "
                      "boundary crossings and overlapping raster samples; the lookup error is the distance from "
                      "each level face's centroid to the full-resolution point whose texel its UV centroid reads.")
    rep.add_table(level_atlas_rows(levels), caption="Model atlas per pyramid level: the one-to-one counts (0 "
                                                    "expected; max covering 1), coverage (UV area), angle "
                                                    "distortion s1/s2, seams, how the UVs were made, and the "
                                                    "texel lookup error against full resolution (mm)")


def _holes_section(rep: Report, summary: dict) -> None:
    if not summary.get("holes"):
        return
    rows = [{k: v for k, v in h.items() if k != "uv_centre"} for h in summary["holes"]]
    rep.add_table(rows, caption="Donor holes: rim vertices, 3D perimeter (mm), UV area (fraction of the square), "
                                "and model vertices whose closest donor point is on the rim / over the hole. "
                                f"Policy: {summary.get('hole_policy', '')}")
    hp = summary["texture"].get("hole_pixels", {})
    if hp:
        rep.add_key_values(hp, caption="Texture pixels inside the donor holes: margin (dilated from the rim, "
                                       "128 in the mask) and empty (0 in the mask)")


def uv_report(summary: dict, layout, muv, model, art_dir: str | Path, n_pc: int, *, size=(400, 400),
              atlas=None) -> Report:
    """Build the uv-stage :class:`~femtools.reporting.Report` from the written artifacts in ``art_dir``.

    Parameters
    ----------
    summary : dict
        The ``uv.json`` content.
    layout : UVResult
    muv : ModelUV
    model : BilinearModel
    art_dir : path
        Directory holding ``texture_mean.npy``, ``texture_pc_*.npy``, ``texture_std.npy``.
    n_pc : int
        Number of component maps written.
    size : (width, height) pixels per rendered panel
    atlas : ModelAtlas, optional
        The model atlas the maps are baked in (default: the donor-mapped UVs of ``muv``).
    """
    from ..reporting.figures import compose
    from ..reporting.render import png_bytes, render_frames, rendering_backend
    from .bake import sample_texture

    rendering_backend()  # fail early, naming what to install
    art_dir = Path(art_dir)
    size = tuple(int(s) for s in size)
    F = np.asarray(model.faces, dtype=np.int64)
    rep = Report("UV atlas and texture maps")
    lay = summary["layout"]
    fill = (f" It has {lay['n_holes']} holes (open eyes, mouth): LSCM flattened it with their rims free; a repair "
            f"works on the disc with the holes filled virtually ({lay['n_fill_vertices']} centre vertices, "
            f"{lay['n_fill_faces']} fan triangles, dropped again). The holes are empty in the layout and the texture "
            "but for the dilation margin." if lay.get("n_holes") else "")
    if lay.get("repair_reason"):
        fill += f" Repair: {lay['repair_reason']}."
    if lay.get("fallback_reason"):
        fill += f" The donor is {lay['fallback_reason']}: xatlas charts."
    rep.add_paragraph(f"Donor unwrapped with {lay['method']} (solver {lay.get('solver', lay['method'])}) into "
                      f"{lay['n_charts']} chart(s): {lay['n_flipped']} flipped triangles, "
                      f"{lay['n_boundary_intersections']} boundary crossings, max covering {lay.get('max_covering', 1)} "
                      f"({'bijective' if lay['bijective'] else 'NOT bijective'}).{fill} Texture maps "
                      f"{summary['texture']['width']} x {summary['texture']['height']} px with a "
                      f"{summary['texture']['dilation_px']} px dilation margin; {n_pc} component maps.")
    for w in summary.get("warnings", ()):
        rep.add_paragraph(f"Warning: {w}")
    d = lay["distortion"]
    rep.add_table([{"measure": "conformal s1/s2", **d["conformal"]}, {"measure": "area ratio", **d["area"]}],
                  caption="Distortion of the donor layout (per-face singular values of the 3D -> UV Jacobian; "
                          "1 = none; mean weighted by 3D area)")
    rep.add_key_values({**summary["model"], **{f"roundtrip {k}": v for k, v in summary["roundtrip"].items()}},
                       caption="Model UVs: flipped / collapsed / seam triangles, and the mean texture sampled at the "
                               "model's UVs vs the per-vertex transferred albedo (RGB in [0, 1])")

    _holes_section(rep, summary)
    rep.add_heading("UV layout")
    mapped = muv.uv if atlas is None else atlas.place(muv.uv)  # the donor-mapped UVs where the layout is
    rep.add_image("uv_layout", layout_figure(layout.uv, layout.faces, mapped, F, muv.flipped, holes=layout.holes),
                  caption="Left: the donor's layout in the unit square (donor holes outlined in orange). Right: the "
                          "model's triangles at their UVs; the model's own holes (eyes, mouth) appear as gaps.")

    _atlas_section(rep, summary, atlas)
    model_uv = muv.uv if atlas is None else atlas.uv[:len(muv.uv)]

    rep.add_heading("Texture maps (Fig. 4)")
    mean_map = np.load(art_dir / "texture_mean.npy")
    std = np.load(art_dir / "texture_std.npy")
    pcs = [np.load(art_dir / f"texture_pc_{k:03d}.npy", mmap_mode="r") for k in range(min(3, n_pc))]
    from PIL import Image

    mask = np.asarray(Image.open(art_dir / "texture_mask.png"))[..., 0] > 0
    rep.add_image("texture_maps", maps_figure(mean_map, pcs, std, mask),
                  caption="The mean albedo map and the first principal-component maps (each times its standard "
                          "deviation, mean over RGB; red positive, blue negative), like the paper's Fig. 4.")

    rep.add_heading("Textured model")
    colors = np.clip(sample_texture(mean_map, model_uv), 0, 1)
    mean_face = model.synthesize(model.mu_alpha, model.mu_beta)
    frames = render_frames(mean_face, F, ["front", "three_quarter"], size=size, colors=colors)
    rep.add_image("textured_model", png_bytes(compose(frames, labels=["front", "3/4"])),
                  caption="The model's mean face coloured by the mean texture map sampled at its UVs.")
    if n_pc:
        rng = np.random.default_rng(0)
        k = min(n_pc, 10)
        c = rng.standard_normal((3, k)) * 2.0
        # Sampling is linear, so sample each map at the model's UVs once and combine per vertex:
        # the same colours as summing whole 1024^2 maps first, at a fraction of the cost.
        base = sample_texture(mean_map, model_uv)
        pcs_at_uv = [sample_texture(np.load(art_dir / f"texture_pc_{j:03d}.npy", mmap_mode="r"), model_uv)
                     for j in range(k)]
        faces = []
        for row in c:
            colors = base + sum(row[j] * std[j] * pcs_at_uv[j] for j in range(k))
            faces.append(render_frames(mean_face, F, ["front"], size=size, colors=np.clip(colors, 0, 1))[0])
        rep.add_image("textured_samples", png_bytes(compose(faces)),
                      caption=f"Random textures from the maps (first {k} components, coefficients ~ N(0, 2^2) "
                              "for visibility, seed 0) sampled at the model's UVs.")
    return rep
