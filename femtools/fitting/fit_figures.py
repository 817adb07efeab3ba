"""Figures of ``femtools fit`` (PNG bytes), drawn in the colour image with matplotlib: the
overlay of the fit on the RGB, the landmark residuals (contour points included), the depth
residual heat map, the albedo and lighting, and the energy of every stage and level.

Everything here reads the images the ray-cast renderer made for the fit
(:class:`~femtools.geometry.raycast.Renderer`), so the figures show exactly what the fitter saw.

They are drawn for the time of one ``femtools fit`` (issue 19): each image is cut to the face's box
before matplotlib sees it, the panels are placed by fixed margins (matplotlib's constrained
layout measured every tick label several times: most of a figure's cost) and the energy axes
label their ticks as plain numbers (mathtext ``10^k`` labels were parsed one by one).
"""

from __future__ import annotations

import io

import numpy as np

__all__ = ["overlay_figure", "landmark_figure", "depth_residual_figure", "appearance_figure", "energy_figure",
           "crop_to"]

INNER_COLOR, CONTOUR_COLOR, MODEL_COLOR = "#2ca02c", "#ff7f0e", "#1f77b4"


def _fig(n: int, aspect: float, panel_in: float = 3.0, *, title_in: float = 0.45, right_in: float = 0.0):
    """A figure of ``n`` image panels side by side, ``title_in`` inches above them for their titles
    and ``right_in`` to their right (a colour bar), placed by fixed margins."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    pad = 0.06
    w, h = n * panel_in + (n + 1) * pad + right_in, panel_in * aspect + title_in + 2 * pad
    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=pad / w, right=1 - (pad + right_in) / w, bottom=pad / h, top=1 - title_in / h,
                        wspace=pad / panel_in)
    return fig, np.atleast_1d(fig.subplots(1, n))


def _show(ax, img: np.ndarray, box, **kwargs):
    """``img`` cut to ``box`` and drawn at its place in the full image's pixel coordinates."""
    x0, x1, y0, y1 = box
    return ax.imshow(img[y0:y1, x0:x1], extent=(x0 - 0.5, x1 - 0.5, y1 - 0.5, y0 - 0.5), interpolation="nearest",
                     **kwargs)


def _outline(ax, mask: np.ndarray, box):
    x0, x1, y0, y1 = box
    ax.contour(np.arange(x0, x1), np.arange(y0, y1), mask[y0:y1, x0:x1].astype(float), levels=[0.5], colors="white",
               linewidths=0.5)


def _png(fig) -> bytes:
    buf = io.BytesIO()
    # zlib level 1: a report's figures, written once per fit; level 6 (the default) spent most of the
    # encoding time for files about a third smaller
    fig.savefig(buf, format="png", dpi=100, facecolor="white", pil_kwargs={"compress_level": 1})
    return buf.getvalue()


def crop_to(mask: np.ndarray, margin: float = 0.25) -> tuple[int, int, int, int]:
    """``(x0, x1, y0, y1)`` around ``mask`` grown by ``margin`` (the whole image if empty)."""
    from ..reporting.plots import crop_box

    return crop_box(mask, margin)


def _limits(ax, box):
    x0, x1, y0, y1 = box
    ax.set_xlim(x0 - 0.5, x1 - 0.5)
    ax.set_ylim(y1 - 0.5, y0 - 0.5)
    ax.set_axis_off()  # an image panel: no ticks to lay out or draw


def overlay_figure(rgb: np.ndarray, shaded: np.ndarray, mask: np.ndarray, *, title: str = "") -> bytes:
    """Three panels: the frame, the shaded fit (albedo x SH lighting), and the fit blended over
    the frame (half opacity inside the model's silhouette)."""
    box = crop_to(mask)
    h, w = mask.shape
    fig, ax = _fig(3, (box[3] - box[2]) / max(box[1] - box[0], 1))
    blend = rgb.copy()
    blend[mask] = 0.5 * rgb[mask] + 0.5 * shaded[mask]
    for a, img, name in zip(ax, (rgb, np.where(mask[..., None], shaded, 0.0), blend),
                            ("frame", "fit: albedo x lighting", "fit over the frame (50 %)")):
        _show(a, np.clip(img, 0, 1), box)
        _outline(a, mask, box)
        a.set_title(name, fontsize=9)
        _limits(a, box)
    if title:
        fig.suptitle(title, fontsize=10)
    return _png(fig)


def landmark_figure(rgb: np.ndarray, observed: np.ndarray, fitted: np.ndarray, mask: np.ndarray, *,
                    n_inner: int = 49, title: str = "") -> bytes:
    """Observed landmarks (green inner, orange contour) and the fitted model's (blue), joined by
    their residual; the contour model points are the silhouette vertices the fit used.

    Parameters
    ----------
    observed, fitted : (k, 2) float, px
        NaN rows are skipped (missing landmark, or a contour line without a silhouette vertex).
    """
    box = crop_to(mask | _points_mask(observed, mask.shape))
    fig, ax = _fig(1, (box[3] - box[2]) / max(box[1] - box[0], 1), panel_in=4.5)
    a = ax[0]
    _show(a, rgb, box)
    ok = np.isfinite(observed).all(axis=1) & np.isfinite(fitted).all(axis=1)
    for i in np.flatnonzero(ok):
        a.plot([observed[i, 0], fitted[i, 0]], [observed[i, 1], fitted[i, 1]], "-", color="white", lw=0.8)
    s = float(np.clip(3000.0 / max(box[1] - box[0], 1), 4.0, 20.0))
    inner, contour = np.arange(len(observed)) < n_inner, np.arange(len(observed)) >= n_inner
    a.scatter(*observed[inner].T, s=s, c=INNER_COLOR, label="observed, inner", linewidths=0)
    a.scatter(*observed[contour].T, s=s, c=CONTOUR_COLOR, label="observed, contour", linewidths=0)
    a.scatter(*fitted[ok].T, s=s * 0.6, c=MODEL_COLOR, marker="x", label="fitted model", linewidths=1)
    r = np.linalg.norm(observed - fitted, axis=1)
    rms_in = float(np.sqrt(np.nanmean(r[inner & ok] ** 2))) if (inner & ok).any() else float("nan")
    rms_c = float(np.sqrt(np.nanmean(r[contour & ok] ** 2))) if (contour & ok).any() else float("nan")
    a.set_title(f"landmark residuals: inner RMS {rms_in:.2f} px, contour RMS {rms_c:.2f} px", fontsize=9)
    a.legend(loc="lower right", fontsize=7, framealpha=0.7)
    _limits(a, box)
    if title:
        fig.suptitle(title, fontsize=10)
    return _png(fig)


def _points_mask(P: np.ndarray, shape) -> np.ndarray:
    m = np.zeros(shape, bool)
    P = P[np.isfinite(P).all(axis=1)]
    if P.size:
        c = np.clip(np.round(P).astype(int), 0, [shape[1] - 1, shape[0] - 1])
        m[c[:, 1], c[:, 0]] = True
    return m


def depth_residual_figure(residual_mm: np.ndarray, mask: np.ndarray, *, cap_mm: float = 5.0, title: str = "") -> bytes:
    """Heat map of the signed depth residual (model minus measurement along the ray, mm) in the
    depth camera, over the fitted face; grey where there is no measurement or no model."""
    import matplotlib as mpl

    box = crop_to(mask)
    fig, ax = _fig(1, (box[3] - box[2]) / max(box[1] - box[0], 1), panel_in=4.0, title_in=0.55, right_in=0.9)
    a = ax[0]
    cmap = mpl.colormaps["RdBu_r"].with_extremes(bad="#9e9e9e", over="#ff00ff", under="#00ffff")
    R = np.where(mask, residual_mm, np.nan)
    im = _show(a, np.ma.masked_invalid(R), box, cmap=cmap, vmin=-cap_mm, vmax=cap_mm)
    pos = a.get_position()
    cax = fig.add_axes((pos.x1 + 0.1 / fig.get_figwidth(), pos.y0, 0.12 / fig.get_figwidth(), pos.height))
    cb = fig.colorbar(im, cax=cax, extend="both", ticks=np.linspace(-cap_mm, cap_mm, 5))
    cb.set_label("model - measured depth (mm)", fontsize=8)
    cb.ax.tick_params(labelsize=7)
    cb.ax.minorticks_off()
    v = np.abs(R[np.isfinite(R)])
    stats = f"median |r| {np.median(v):.2f} mm, p95 {np.percentile(v, 95):.2f} mm, {v.size} px" if v.size else "no pixels"
    a.set_title(f"depth residual, grey: none\n{stats}", fontsize=9)
    _limits(a, box)
    if title:
        fig.suptitle(title, fontsize=10)
    return _png(fig)


def appearance_figure(albedo_image: np.ndarray | None, sh: np.ndarray, mask: np.ndarray | None = None, *,
                      title: str = "") -> bytes:
    """The fitted albedo (as the model sees it from the camera, or the baked texture) beside the
    fitted lighting: the SH irradiance on a sphere in camera axes (viewed from the camera)."""
    from ..geometry import sh as shm

    n = 2 if albedo_image is not None else 1
    fig, ax = _fig(n, 1.0, title_in=0.55)
    k = 0
    if albedo_image is not None:
        box = crop_to(mask) if mask is not None else (0, albedo_image.shape[1], 0, albedo_image.shape[0])
        _show(ax[0], np.clip(albedo_image, 0, 1), box)
        ax[0].set_title("fitted albedo", fontsize=9)
        _limits(ax[0], box)
        k = 1
    s = 160
    y, x = np.mgrid[-1:1:s * 1j, -1:1:s * 1j]
    inside = x ** 2 + y ** 2 <= 1
    # a sphere seen from the camera: normals point back towards it (-z, OpenCV axes)
    N = np.stack([x, y, -np.sqrt(np.clip(1 - x ** 2 - y ** 2, 0, None))], axis=-1)[inside]
    img = np.ones((s, s, 3))
    E = shm.irradiance(N, sh)
    img[inside] = np.clip(E / max(float(np.percentile(E, 99)), 1e-9), 0, 1)
    ax[k].imshow(img, interpolation="bilinear")
    order = shm.order_of(len(sh))
    ax[k].set_title(f"fitted lighting: SH order {order} irradiance on a sphere\n(l=0 band RGB "
                    f"{', '.join(f'{v:.2f}' for v in sh[0])})", fontsize=8)
    ax[k].set_axis_off()
    if title:
        fig.suptitle(title, fontsize=10)
    return _png(fig)


def energy_figure(panels: dict) -> bytes:
    """Energy of every stage and level along its steps, the stages side by side on one log axis,
    each in its own stretch of the step axis and its own colour, relative to the stage's first
    energy (the stages minimise different energies; each stretch's label gives that first value).

    Parameters
    ----------
    panels : dict of str -> list of (steps (k,) int, energy (k,) float)
        Stage title -> its segments (:func:`~.fit_report.energy_segments`): the runs of energies
        that compare, one per round (one association of depth pairs, contour picks or colour
        samples; one robust scale). Each is drawn as its own line, not joined to the next,
        whose first point is the energy at the new round's start; a segment of one point is
        drawn as a lone marker.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import LogLocator, NullLocator, StrMethodFormatter

    colors = {"stage1": MODEL_COLOR, "lighting/albedo": CONTOUR_COLOR, "photometric": INNER_COLOR}
    w, h = 7.0, 3.0
    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.75 / w, right=1 - 0.15 / w, bottom=0.45 / h, top=1 - 0.85 / h)
    ax = fig.subplots()
    start = 0
    positive = all((np.asarray(y) > 0).all() for segments in panels.values() for _, y in segments)
    for label, segments in panels.items():
        color = colors.get(label.split(": ")[-1], MODEL_COLOR)
        first = float(segments[0][1][0]) if segments and len(segments[0][1]) else 1.0
        scale = first if positive and first > 0 else 1.0
        end = start
        for x, y in segments:
            ax.plot(start + np.asarray(x), np.asarray(y) / scale, "-o" if len(x) > 1 else "o", color=color, ms=2.5,
                    lw=1.2)
            end = max(end, start + int(np.max(x, initial=0)))
        ax.axvline(start - 1, color="#999999", lw=0.6, ls=":")
        ax.text(0.5 * (start + end), 1.01, label.replace(": ", "\n") + f"\nfirst {first:.3g}",
                transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=7, color=color)
        start = end + 3
    if positive and panels:
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(LogLocator(numticks=6))
        ax.set_ylabel("energy / the stage's first", fontsize=8)
    # few ticks, plain labels: every tick is an artist matplotlib lays out and draws
    ax.yaxis.set_minor_locator(NullLocator())
    ax.yaxis.set_major_formatter(StrMethodFormatter("{x:.3g}"))
    ax.set_xticks([])
    ax.tick_params(labelsize=7)
    ax.set_xlabel("steps of each stage, left to right in the order they ran (a line per round)", fontsize=8)
    ax.grid(True, axis="y", which="major", alpha=0.3)
    fig.suptitle("energy of each stage and level", fontsize=10, y=0.99)
    return _png(fig)
