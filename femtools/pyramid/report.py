"""QA report of the pyramid: the mean face at every level side by side (paper Fig. 6) and the
quality table."""

from __future__ import annotations

import numpy as np

__all__ = ["pyramid_report", "quality_rows"]


def quality_rows(quality: dict, n_full: int) -> list[dict]:
    """One table row per level from :class:`~femtools.pyramid.quality.LevelQuality` values."""
    rows = []
    for k, q in quality.items():
        rows.append({"level": k, "vertices": q.n_vertices, "faces": q.topology["n_faces"],
                     "off target %": round(100.0 * (q.n_vertices - k) / k, 2),
                     "kept %": round(100.0 * q.n_vertices / n_full, 1),
                     "Hausdorff max mm": round(q.hausdorff_mm["max"], 4),
                     "Hausdorff mean mm": round(q.hausdorff_mm["mean"], 4),
                     "mean dist mm": round(q.mean_mm["mean"], 5),
                     "boundary loops": q.topology["n_boundary_loops"],
                     "non-manifold edges": q.topology["n_nonmanifold_edges"],
                     "flipped faces": q.n_flipped_faces})
    return rows


def pyramid_report(model, pyramid, quality: dict, warnings, *, size=(360, 420), atlas=None):
    """Build the ``decimate`` QA :class:`~femtools.reporting.Report` (not written).

    Parameters
    ----------
    model : BilinearModel
        Full resolution.
    pyramid : Pyramid
    quality : dict of int -> LevelQuality
    warnings : sequence of str
    size : (width, height) of one panel, pixels
    atlas : dict of int -> dict, optional
        Each level's UV atlas quality (``model_atlas_quality.json``), shown as the uv report's atlas
        section shows full resolution's.
    """
    from ..reporting.figures import render_grid
    from ..reporting.render import rendering_available
    from ..reporting.report import Report

    r = Report("Decimation pyramid (QSlim)")
    r.add_paragraph(f"Quadric-error decimation of the mean face ({model.n_vertices} vertices), one decimation "
                    "shared by every identity and expression; every level keeps a subset of the full-resolution "
                    "vertices at their positions, so the level model synthesises exactly the full model's "
                    "shape at its vertices (paper II-C).")
    ok, why = rendering_available()
    meshes = [(pyramid.V_mean, np.asarray(model.faces))] + [(d.V, d.F) for d in pyramid.levels]
    labels = [f"full: {model.n_vertices} vertices"] + [f"{d.target}: {d.n_vertices} vertices" for d in pyramid.levels]
    if ok:
        r.add_heading("Mean face per level (Fig. 6)")
        png = render_grid([{"V": V, "F": F, "show_edges": True} for V, F in meshes], ncols=len(meshes),
                          size=tuple(size), labels=labels)
        r.add_image("levels", png, "From left to right: full resolution, then each level, wireframe shown.")
    else:
        r.add_paragraph(f"Renders skipped: {why}")
    r.add_heading("Quality against full resolution")
    r.add_table(quality_rows(quality, model.n_vertices),
                caption="Hausdorff and mean surface distance (symmetric, vertices and face centroids both ways) "
                        "over the mean face and the seeded training pairs; topology of the level mesh; faces "
                        "whose normal opposes the full surface under them.")
    for k, q in quality.items():
        r.add_table(q.per_shape, caption=f"Level {k}: per shape")
    if atlas:
        from ..uv.qa_report import level_atlas_section

        level_atlas_section(r, atlas)
    if warnings:
        r.add_heading("Warnings")
        for w in warnings:
            r.add_paragraph(w)
    r.add_json("quality", {str(k): q.to_dict() for k, q in quality.items()})
    return r
