"""Figures and the QA report of ``femtools synth-frames``: colour, depth, mask and landmarks."""

from __future__ import annotations

import io

import numpy as np

from ..reporting.plots import crop_box

__all__ = ["frame_figure", "synth_frames_report"]

#: marker colours of the two landmark groups (inner 49, contour 17)
INNER_COLOR = "#39ff14"
CONTOUR_COLOR = "#ff2bd6"


def frame_figure(frame, mask: np.ndarray, title: str = "", *, panel_in: float = 3.2, crop: bool = True) -> bytes:
    """One synthetic frame as four panels (PNG bytes): colour, depth, face mask, landmarks.

    Parameters
    ----------
    frame : Frame
        With ``inner49_contour17`` landmarks (the first 49 inner, the last 17 contour).
    mask : (h, w) bool
        Face pixels of the colour image.
    title : str
    panel_in : float
        Panel width in inches (100 dpi).
    crop : bool
        Show depth, mask and landmarks around the face (:func:`crop_box`, drawn on the colour
        panel); the depth crop is the same pixel window of the depth image.
    """
    import matplotlib as mpl
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    h, w = frame.rgb.shape[:2]
    x0, x1, y0, y1 = crop_box(mask) if crop else (0, w, 0, h)
    fig = Figure(figsize=(4 * panel_in, panel_in * h / w + 0.6), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 4)
    axes[0].imshow(frame.rgb, interpolation="nearest")
    axes[0].set_title(f"colour {w}x{h} (8-bit, noise)", fontsize=9)
    if crop:
        axes[0].add_patch(Rectangle((x0 - 0.5, y0 - 0.5), x1 - x0, y1 - y0, fill=False, ec="white", lw=0.8, ls="--"))
    cmap = mpl.colormaps["turbo"].with_extremes(bad="black")
    D = frame.depth[y0:y1, x0:x1]
    valid = D[np.isfinite(D)]
    lo, hi = (np.percentile(valid, [1, 99]) if valid.size else (0.0, 1.0))
    im = axes[1].imshow(np.ma.masked_invalid(D), cmap=cmap, vmin=lo, vmax=max(hi, lo + 1.0), interpolation="nearest",
                        extent=(x0 - 0.5, x1 - 0.5, y1 - 0.5, y0 - 0.5))
    axes[1].set_title("depth, mm (depth camera; black: none)", fontsize=9)
    fig.colorbar(im, ax=axes[1], fraction=0.046, pad=0.02).ax.tick_params(labelsize=7)
    axes[2].imshow(mask, cmap="gray", interpolation="nearest")
    axes[2].set_title("face mask (colour camera)", fontsize=9)
    axes[3].imshow(frame.rgb, interpolation="nearest")
    L = frame.landmarks
    if L is not None:
        size = float(np.clip(2000.0 / max(x1 - x0, 1), 3.0, 14.0))
        axes[3].plot(L[49:, 0], L[49:, 1], "-", color=CONTOUR_COLOR, lw=0.8)
        axes[3].scatter(L[:49, 0], L[:49, 1], s=size, c=INNER_COLOR, linewidths=0, label="inner 49")
        axes[3].scatter(L[49:, 0], L[49:, 1], s=size, c=CONTOUR_COLOR, linewidths=0, label="contour 17")
        n_missing = int(np.isnan(L[:, 0]).sum())
        axes[3].legend(loc="lower right", fontsize=7, markerscale=1.5, framealpha=0.7)
        axes[3].set_title(f"landmarks ({n_missing} of {len(L)} missing)", fontsize=9)
    for k, ax in enumerate(axes):
        if k == 0:
            ax.set_xlim(-0.5, w - 0.5)
            ax.set_ylim(h - 0.5, -0.5)
        else:
            ax.set_xlim(x0 - 0.5, x1 - 0.5)
            ax.set_ylim(y1 - 0.5, y0 - 0.5)
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=10)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, facecolor="white")
    return buf.getvalue()


def synth_frames_report(summary: dict, sequences: list[dict], snapshots: list[dict]):
    """The QA report: headline figures, one row per sequence, the frame figures.

    Parameters
    ----------
    summary : dict
        The stage's headline figures.
    sequences : list of dict
        Per sequence: name, frames, mean depth kept, most landmarks missing, mean yaw range.
    snapshots : list of dict
        ``name``, ``frame``, ``mask``, ``caption``.
    """
    from ..reporting.report import Report

    r = Report("synth-frames: synthetic Kinect frames with truth")
    r.add_paragraph("Frames rendered from a femtools build with the ray-cast renderer and a Kinect v1 sensor model "
                    "(disparity noise and quantisation, holes at grazing angles, silhouettes and random dropout, "
                    "colour noise and 8-bit quantisation). Landmarks: 49 inner (green) and 17 contour points by "
                    "the silhouette rule (magenta). The truth folder holds every parameter and the posed vertices.")
    r.add_key_values(summary, caption="summary")
    r.add_table(sequences, caption="sequences")
    r.add_heading("Frames")
    for s in snapshots:
        r.add_image(s["name"], frame_figure(s["frame"], s["mask"], s["caption"]), caption=s["caption"])
    return r
