"""QA figures of the semantics stage: the model mean shape with the upper face coloured, the 49
landmarks (spheres coloured by group) and the 17 contour lines, plus the segments."""

from __future__ import annotations

import numpy as np

from ..reporting.report import Report
from .schema import CONTOUR_NAMES, INNER49_GROUPS, INNER49_NAMES, Semantics

__all__ = ["semantics_figure", "segments_figure", "semantics_report", "GROUP_COLORS"]

UPPER_COLOR = (0.55, 0.74, 0.93)
BASE_COLOR = (0.86, 0.83, 0.80)
CONTOUR_COLOR = "#d62728"
GROUP_COLORS = {"brows": "#8c564b", "nose": "#ff7f0e", "eyes": "#2ca02c", "mouth": "#9467bd"}


def _normals(V, F) -> np.ndarray:
    from ..geometry.surface import vertex_normals

    return np.asarray(vertex_normals(V, F), dtype=np.float64)


def semantics_figure(V, F, sem: Semantics, *, views=("front", "three_quarter", "side"),
                     size=(400, 400), zoom: float = 1.0) -> bytes:
    """PNG: the mesh from ``views``, upper face coloured, landmarks and contours drawn.

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64
    sem : Semantics
        ``sem.n_vertices == len(V)``.
    """
    from ..reporting.figures import compose
    from ..reporting.render import (
        Polyline,
        add_mesh_actor,
        add_polylines,
        offscreen_plotter,
        png_bytes,
        screenshot,
        set_view,
    )

    V = np.asarray(V, dtype=np.float64)
    colors = np.tile(BASE_COLOR, (len(V), 1))
    colors[sem.upper_face] = UPPER_COLOR
    # lift overlays off the surface along the normal so the depth test does not hide them
    lift = V + 0.6 * _normals(V, F)
    lines = [Polyline(lift[c], color=CONTOUR_COLOR, closed=False, width=3.0) for c in sem.contours]
    frames = []
    for view in views:
        with offscreen_plotter(tuple(size)) as pl:
            add_mesh_actor(pl, V, F, colors=colors)
            add_polylines(pl, lines)
            for group, col in GROUP_COLORS.items():
                idx = sem.landmarks[[g == group for g in INNER49_GROUPS]]
                pl.add_points(lift[idx], color=col, point_size=max(4.0, size[0] / 60), render_points_as_spheres=True)
            set_view(pl, view, zoom=zoom)
            frames.append(screenshot(pl))
    return png_bytes(compose(frames, labels=[v.replace("_", " ") for v in views]))


def segments_figure(V, F, sem: Semantics, *, size=(400, 400)) -> bytes | None:
    """PNG of the binary (and weighted, when present) segments, or None without segments."""
    from ..reporting.figures import add_legend, compose
    from ..reporting.render import render_frames
    from ..transfer.qa_report import label_colors, segment_legend, weight_colors

    if not sem.has_segments or sem.segment_labels is None:
        return None
    S = len(sem.segment_names)
    frames = render_frames(V, F, ["front", "three_quarter"], size=size, colors=label_colors(sem.segment_labels, S))
    labels = ["labels: front", "labels: three quarter"]
    if sem.segment_weights is not None:
        frames += render_frames(V, F, ["front"], size=size, colors=weight_colors(sem.segment_weights))
        labels.append("weights: front")
    from ..reporting.render import png_bytes

    return png_bytes(add_legend(compose(frames, labels=labels), segment_legend(sem.segment_names)))


def semantics_report(V, F, sem: Semantics, summary: dict, *, size=(400, 400)) -> Report:
    """The stage's HTML report: summary table, the semantics figure (and a close-up), segments."""
    rep = Report("femtools semantics")
    rep.add_paragraph("Upper-face region (blue: used for rigid head-pose tracking), 49 inner landmarks "
                      "(brows brown, nose orange, eyes green, mouth purple) and 17 face-contour lines (red, "
                      "from the face front towards the back) on the model's mean shape; paper Sec. II-C.")
    rep.add_key_values({k: v for k, v in summary.items() if not isinstance(v, (dict, list))}, caption="Summary")
    rep.add_image("semantics.png", semantics_figure(V, F, sem, size=size), caption="Semantics on the mean shape")
    rep.add_image("semantics_closeup.png", semantics_figure(V, F, sem, views=("front",), size=(2 * size[0], 2 * size[1]),
                                                            zoom=1.8), caption="Close-up of the inner landmarks")
    rep.add_table([{"contour": nm, "vertices": len(c)} for nm, c in zip(CONTOUR_NAMES, sem.contours)],
                  caption="Contour lengths (vertices)")
    rep.add_table([{"landmark": nm, "group": g, "vertex": int(v)}
                   for nm, g, v in zip(INNER49_NAMES, INNER49_GROUPS, sem.landmarks)], caption="Inner landmarks")
    seg = segments_figure(V, F, sem, size=size)
    if seg is not None:
        rep.add_image("segments.png", seg, caption=f"Segments: {', '.join(sem.segment_names)}")
    return rep
