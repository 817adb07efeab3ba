"""Figures of ``femtools fit`` (PNG bytes), drawn in the colour image with Pillow
(:mod:`femtools.reporting.draw`): the overlay of the fit on the RGB, the landmark residuals
(contour points included), the depth residual heat map, the albedo and lighting, and the energy
of every stage and level.

Everything here reads the images the ray-cast renderer made for the fit
(:class:`~femtools.geometry.raycast.Renderer`), so the figures show exactly what the fitter saw.
Each image is cut to the face's box and scaled to its panel. Pillow rather than matplotlib: these
figures are on the path of one ``femtools fit`` (issue 19), and matplotlib's import alone took
longer than drawing all five with Pillow.
"""

from __future__ import annotations

import numpy as np

__all__ = ["overlay_figure", "landmark_figure", "depth_residual_figure", "appearance_figure", "energy_figure",
           "crop_to"]

INNER_COLOR, CONTOUR_COLOR, MODEL_COLOR = (0x2c, 0xa0, 0x2c), (0xff, 0x7f, 0x0e), (0x1f, 0x77, 0xb4)
#: panel widths, px
PANEL_PX, WIDE_PX = 300, 450


def crop_to(mask: np.ndarray, margin: float = 0.25) -> tuple[int, int, int, int]:
    """``(x0, x1, y0, y1)`` around ``mask`` grown by ``margin`` (the whole image if empty)."""
    from ..reporting.plots import crop_box

    return crop_box(mask, margin)


def overlay_figure(rgb: np.ndarray, shaded: np.ndarray, mask: np.ndarray, *, title: str = "") -> bytes:
    """Three panels: the frame, the shaded fit (albedo x SH lighting), and the fit blended over
    the frame (half opacity inside the model's silhouette), the silhouette outlined in white."""
    from ..reporting.draw import compose_panels, panel, png

    box = crop_to(mask)
    blend = rgb.copy()
    blend[mask] = 0.5 * rgb[mask] + 0.5 * shaded[mask]
    panels = [panel(np.clip(img, 0, 1), box, PANEL_PX, title=name, outline=mask)
              for img, name in zip((rgb, np.where(mask[..., None], shaded, 0.0), blend),
                                   ("frame", "fit: albedo x lighting", "fit over the frame (50 %)"))]
    return png(compose_panels(panels, title=title))


def landmark_figure(rgb: np.ndarray, observed: np.ndarray, fitted: np.ndarray, mask: np.ndarray, *,
                    n_inner: int = 49, title: str = "") -> bytes:
    """Observed landmarks (green inner, orange contour) and the fitted model's (blue crosses),
    joined by their residual (white); the contour model points are the silhouette vertices the
    fit used.

    Parameters
    ----------
    observed, fitted : (k, 2) float, px
        NaN rows are skipped (missing landmark, or a contour line without a silhouette vertex).
    """
    from PIL import ImageDraw

    from ..reporting.draw import compose_panels, legend, marker, panel, png

    box = crop_to(mask | _points_mask(observed, mask.shape))
    ok = np.isfinite(observed).all(axis=1) & np.isfinite(fitted).all(axis=1)
    inner, contour = np.arange(len(observed)) < n_inner, np.arange(len(observed)) >= n_inner
    r = np.linalg.norm(observed - fitted, axis=1)
    rms_in = float(np.sqrt(np.nanmean(r[inner & ok] ** 2))) if (inner & ok).any() else float("nan")
    rms_c = float(np.sqrt(np.nanmean(r[contour & ok] ** 2))) if (contour & ok).any() else float("nan")
    p = panel(rgb, box, WIDE_PX, title=f"landmark residuals: inner RMS {rms_in:.2f} px, contour RMS {rms_c:.2f} px")
    d = ImageDraw.Draw(p.image)
    O, M = p.to_px(np.where(np.isfinite(observed), observed, 0.0)), p.to_px(np.where(np.isfinite(fitted), fitted, 0.0))
    for i in np.flatnonzero(ok):
        d.line([tuple(O[i]), tuple(M[i])], fill=(255, 255, 255), width=1)
    rad = float(np.clip(0.5 * np.sqrt(3000.0 / max(box[1] - box[0], 1)), 1.5, 3.0))
    seen = np.isfinite(observed).all(axis=1)
    marker(d, O[inner & seen], INNER_COLOR, "o", rad)
    marker(d, O[contour & seen], CONTOUR_COLOR, "o", rad)
    marker(d, M[ok], MODEL_COLOR, "x", rad + 0.5)
    entries = [(INNER_COLOR, "o", "observed, inner"), (CONTOUR_COLOR, "o", "observed, contour"),
               (MODEL_COLOR, "x", "fitted model")]
    legend(d, (p.image.width - 118, p.image.height - 48), entries)
    return png(compose_panels([p], title=title))


def _points_mask(P: np.ndarray, shape) -> np.ndarray:
    m = np.zeros(shape, bool)
    P = P[np.isfinite(P).all(axis=1)]
    if P.size:
        c = np.clip(np.round(P).astype(int), 0, [shape[1] - 1, shape[0] - 1])
        m[c[:, 1], c[:, 0]] = True
    return m


def depth_residual_figure(residual_mm: np.ndarray, mask: np.ndarray, *, cap_mm: float = 5.0, title: str = "") -> bytes:
    """Heat map of the signed depth residual (model minus measurement along the ray, mm) in the
    depth camera, over the fitted face (blue: model in front, red: behind; magenta and cyan
    beyond the cap); grey where there is no measurement or no model."""
    from ..reporting.draw import colorbar, colorize, compose_panels, panel, png

    box = crop_to(mask)
    R = np.where(mask, residual_mm, np.nan)
    v = np.abs(R[np.isfinite(R)])
    stats = f"median |r| {np.median(v):.2f} mm, p95 {np.percentile(v, 95):.2f} mm, {v.size} px" if v.size else "no pixels"
    p = panel(colorize(R, -cap_mm, cap_mm), box, 400, title=f"depth residual, grey: none\n{stats}")
    bar = colorbar(-cap_mm, cap_mm, p.image.height, "model - measured depth (mm)")
    return png(compose_panels([p], title=title, right=bar))


def appearance_figure(albedo_image: np.ndarray | None, sh: np.ndarray, mask: np.ndarray | None = None, *,
                      title: str = "") -> bytes:
    """The fitted albedo (as the model sees it from the camera, or the baked texture) beside the
    fitted lighting: the SH irradiance on a sphere in camera axes (viewed from the camera)."""
    from ..geometry import sh as shm
    from ..reporting.draw import compose_panels, panel, png

    panels = []
    if albedo_image is not None:
        box = crop_to(mask) if mask is not None else (0, albedo_image.shape[1], 0, albedo_image.shape[0])
        panels.append(panel(np.clip(albedo_image, 0, 1), box, PANEL_PX, title="fitted albedo"))
    s = 160
    y, x = np.mgrid[-1:1:s * 1j, -1:1:s * 1j]
    inside = x ** 2 + y ** 2 <= 1
    # a sphere seen from the camera: normals point back towards it (-z, OpenCV axes)
    N = np.stack([x, y, -np.sqrt(np.clip(1 - x ** 2 - y ** 2, 0, None))], axis=-1)[inside]
    img = np.ones((s, s, 3))
    E = shm.irradiance(N, sh)
    img[inside] = np.clip(E / max(float(np.percentile(E, 99)), 1e-9), 0, 1)
    order = shm.order_of(len(sh))
    panels.append(panel(img, (0, s, 0, s), PANEL_PX, smooth=True,
                        title=f"fitted lighting: SH order {order} irradiance on a sphere\n(l=0 band RGB "
                              f"{', '.join(f'{v:.2f}' for v in sh[0])})"))
    return png(compose_panels(panels, title=title, title_size=11))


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
    from ..reporting.draw import log_plot, png

    colors = {"stage1": MODEL_COLOR, "lighting/albedo": CONTOUR_COLOR, "photometric": INNER_COLOR}
    positive = all((np.asarray(y) > 0).all() for segments in panels.values() for _, y in segments)
    groups, start = [], 0
    for label, segments in panels.items():
        first = float(segments[0][1][0]) if segments and len(segments[0][1]) else 1.0
        scale = first if positive and first > 0 else 1.0
        segs = [(start + np.asarray(x), np.asarray(y, np.float64) / scale) for x, y in segments]
        groups.append((label.replace(": ", "\n") + f"\nfirst {first:.3g}", colors.get(label.split(": ")[-1],
                                                                                       MODEL_COLOR), segs))
        start = max([start, *(start + int(np.max(x, initial=0)) for x, _ in segments)]) + 3
    im = log_plot(groups, log=positive and bool(panels), title="energy of each stage and level",
                  ylabel="energy / the stage's first" if positive and panels else "energy",
                  xlabel="steps of each stage, left to right in the order they ran (a line per round)")
    return png(im)
