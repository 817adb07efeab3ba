"""QA report of the transfer stage: the transferred mean albedo (paper Fig. 3a), binary and
weighted segmentations (Fig. 5), and where the correspondence is far from the donor surface."""

from __future__ import annotations

import numpy as np

from ..reporting.report import Report

#: segment colours (tab10 order) for binary labels and weight blends; grey for "none"
SEGMENT_COLORS = np.array([[0.12, 0.47, 0.71], [0.84, 0.15, 0.16], [0.17, 0.63, 0.17], [1.0, 0.5, 0.05],
                           [0.58, 0.4, 0.74], [0.09, 0.75, 0.81], [0.89, 0.47, 0.76], [0.55, 0.34, 0.29],
                           [0.74, 0.74, 0.13]])
NONE_COLOR = np.array([0.6, 0.6, 0.6])


def segment_colors(n_segments: int) -> np.ndarray:
    """``(S, 3)`` RGB in [0, 1], one colour per segment (cycled)."""
    return SEGMENT_COLORS[np.arange(n_segments) % len(SEGMENT_COLORS)]


def segment_legend(names) -> list:
    """In-image legend entries ``(colour, name)`` of the segment colours, "none" in grey."""
    return [*zip(segment_colors(len(names)), names), (NONE_COLOR, "no segment")]


def label_colors(labels: np.ndarray, n_segments: int) -> np.ndarray:
    """Per-vertex RGB of binary labels (``-1`` grey)."""
    pal = np.vstack([segment_colors(n_segments), NONE_COLOR])
    lab = np.asarray(labels, dtype=np.int64)
    return pal[np.where(lab >= 0, lab, n_segments)]


def weight_colors(weights: np.ndarray) -> np.ndarray:
    """Per-vertex RGB blending the segment colours by the weights (rows summing to 1)."""
    W = np.asarray(weights, dtype=np.float64)
    total = W.sum(axis=1, keepdims=True)
    return np.clip(W @ segment_colors(W.shape[1]) + (1.0 - np.clip(total, 0.0, 1.0)) * NONE_COLOR, 0.0, 1.0)


def _histogram(d: np.ndarray, threshold: float) -> bytes:
    from ..reporting.plots import plot_lines

    hi = max(float(np.percentile(d, 99.5)) if d.size else 1.0, threshold * 1.05, 1e-3)
    counts, edges = np.histogram(np.clip(d, 0.0, hi), bins=40, range=(0.0, hi))
    centres = 0.5 * (edges[:-1] + edges[1:])
    return plot_lines({"vertices": (centres, counts)}, kind="bar", xlabel="distance to the donor surface (mm)",
                      ylabel="model vertices", title="Correspondence distance")


def transfer_report(model, V, donor, cmap, albedo, seg, summary: dict, *, size=(400, 400)) -> Report:
    """Build the transfer QA :class:`~femtools.reporting.Report` (figures rendered off-screen).

    Parameters
    ----------
    model : BilinearModel
    V : (n, 3) float64, mm
        Registered model mesh.
    donor : DonorModel
    cmap : CorrespondenceMap
    albedo : AlbedoModel
    seg : SegmentTransfer or None
    summary : dict
        The ``transfer.json`` content (distance stats, Gram deviation, warnings).
    size : (width, height) pixels per panel
    """
    from ..geometry.stats import distance_stats
    from ..reporting.figures import add_legend, compose, heat_map, render_views
    from ..reporting.render import png_bytes, render_frames, rendering_backend

    rendering_backend()  # a clear error naming what to install, before any rendering work
    size = tuple(int(s) for s in size)
    F = np.asarray(model.faces)
    rep = Report("Albedo and segment transfer")
    rep.add_paragraph(f"{summary['n_vertices']} model vertices matched to {summary['n_donor_vertices']} donor "
                      f"vertices ({summary['mode']} correspondence); {summary['n_components']} albedo components "
                      "transferred with their standard deviations (not re-orthonormalised, so samples match the "
                      "donor's at corresponding points).")
    for w in summary["warnings"]:
        rep.add_paragraph(f"Warning: {w}")
    rows = [{"distance": k, **distance_stats(d)} for k, d in
            (("to surface (mm)", cmap.surface_distance), ("to nearest vertex (mm)", cmap.vertex_distance))]
    rep.add_table(rows, caption="Correspondence distance, mm")
    rep.add_key_values({k: v for k, v in summary["gram"].items()},
                       caption="Transferred albedo basis vs. orthonormal (cosines between columns; norms relative "
                               "to sqrt(n / n_donor))")

    rep.add_heading("Mean albedo (Fig. 3a)")
    views = ["front", "three_quarter"]
    donor_frames = render_frames(donor.shape_mean, donor.F, views, size=size, colors=donor.tex_mean)
    model_frames = render_frames(V, F, views, size=size, colors=albedo.synthesize())
    rep.add_image("albedo_compare", png_bytes(compose(donor_frames + model_frames, ncols=2, labels=[
        "donor, front", "donor, 3/4", "model (registered), front", "model (registered), 3/4"])),
        caption="Top: the donor with its mean albedo. Bottom: the registered model with the transferred mean "
                "albedo; the two should look alike.")
    mean_face = model.synthesize(model.mu_alpha, model.mu_beta)
    rep.add_image("albedo_mean_face", render_views(mean_face, F, views=views, size=size, colors=albedo.synthesize()),
                  caption="The bilinear model's mean face (prior means of identity and expression) with the "
                          "transferred mean albedo, like the paper's Fig. 3a.")

    if seg is not None:
        rep.add_heading("Segments (Fig. 5)")
        S = len(seg.names)
        frames = render_frames(mean_face, F, ["front"], size=size, colors=label_colors(seg.labels, S))
        frames += render_frames(mean_face, F, ["front"], size=size, colors=weight_colors(seg.weights))
        fig = add_legend(compose(frames, labels=["binary", "weighted"]), segment_legend(seg.names))
        rep.add_image("segments", png_bytes(fig),
                      caption="Binary labels and smooth weights (colours blended by weight) on the mean face; the "
                              "legend under the figure names each colour, so a swapped segment shows at once.")
        counts = np.bincount(seg.labels.astype(np.int64) + 1, minlength=S + 1)
        rep.add_table([{"segment": nm, "vertices (binary)": int(c), "total weight": float(seg.weights[:, i].sum())}
                       for i, (nm, c) in enumerate(zip(seg.names, counts[1:]))]
                      + [{"segment": "none", "vertices (binary)": int(counts[0]), "total weight": float("nan")}],
                      caption="Segment sizes on the model")

    rep.add_heading("Correspondence distance")
    thr = float(summary["max_distance_mm"])
    d = cmap.surface_distance
    rep.add_image("distance_heat", heat_map(V, F, d, clim=(0.0, max(thr, float(d.max()) if d.size else thr)),
                                            views=("front", "three_quarter"), size=size,
                                            bar_title="distance (mm)"),
                  caption="Distance of each registered model vertex to the donor surface, mm.")
    rep.add_image("distance_hist", _histogram(d, thr),
                  caption=f"Histogram of the distance to the donor surface (values clipped at the 99.5th percentile; "
                          f"warning threshold {thr} mm).")
    rep.add_json("transfer_summary", summary)
    return rep
