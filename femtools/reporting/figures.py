"""Composite figures built on :mod:`femtools.reporting.render`: several views, grids of faces, error
heat maps (the paper's Fig. 2b), deformed-over-target overlays (Fig. 2a) and boundary loops.

All return PNG bytes; panels are composed with pillow.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import InputError
from .render import (
    MESH_COLOR,
    Polyline,
    View,
    add_mesh_actor,
    add_polylines,
    offscreen_plotter,
    png_bytes,
    render_frames,
    screenshot,
    set_view,
)


def compose(
    images: Sequence[np.ndarray],
    *,
    ncols: int | None = None,
    labels: Sequence[str] | None = None,
    pad: int = 6,
    background=(255, 255, 255),
    title: str | None = None,
) -> np.ndarray:
    """Tile ``(h, w, 3) uint8`` images row by row into one image, optional label under each.

    Parameters
    ----------
    images : sequence of (h, w, 3) uint8
        Panels (cells take the largest panel size; smaller panels are centred).
    ncols : int, optional
        Panels per row (default: all in one row).
    labels : sequence of str, optional
        One caption per panel, drawn beneath it.
    pad : int
        Gap in pixels between panels and around the border.
    title : str, optional
        A heading over the whole figure, wrapped to its width (a title drawn inside one 3D panel
        is cut off when it is longer than the panel).

    Returns
    -------
    (H, W, 3) uint8
    """
    from PIL import Image, ImageDraw, ImageFont

    if not len(images):
        raise InputError("images", "nothing to compose")
    if labels is not None and len(labels) != len(images):
        raise InputError("labels", f"{len(labels)} labels for {len(images)} images")
    ncols = len(images) if ncols is None else max(1, min(int(ncols), len(images)))
    nrows = -(-len(images) // ncols)
    ch = max(im.shape[0] for im in images)
    cw = max(im.shape[1] for im in images)
    font = ImageFont.load_default(size=max(12, cw // 22)) if labels else None
    label_h = (font.size + 8) if font is not None else 0
    W = ncols * cw + (ncols + 1) * pad
    title_lines: list[str] = []
    title_font = None
    if title:
        title_font = ImageFont.load_default(size=max(14, min(22, W // 40)))
        probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
        for word in str(title).split():
            if title_lines and probe.textlength(f"{title_lines[-1]} {word}", font=title_font) <= W - 2 * pad:
                title_lines[-1] = f"{title_lines[-1]} {word}"
            else:
                title_lines.append(word)
    title_h = len(title_lines) * (title_font.size + 6) + pad if title_lines else 0
    H = title_h + nrows * (ch + label_h) + (nrows + 1) * pad
    canvas = Image.new("RGB", (W, H), tuple(background))
    draw = ImageDraw.Draw(canvas)
    for k, line in enumerate(title_lines):
        tw = draw.textlength(line, font=title_font)
        draw.text(((W - tw) / 2, pad + k * (title_font.size + 6)), line, fill=(20, 20, 20), font=title_font)
    for i, im in enumerate(images):
        r, c = divmod(i, ncols)
        x0 = pad + c * (cw + pad)
        y0 = title_h + pad + r * (ch + label_h + pad)
        tile = Image.fromarray(np.asarray(im, dtype=np.uint8)[..., :3])
        canvas.paste(tile, (x0 + (cw - tile.width) // 2, y0 + (ch - tile.height) // 2))
        if labels is not None:
            text = str(labels[i])
            tw = draw.textlength(text, font=font)
            draw.text((x0 + (cw - tw) / 2, y0 + ch + 3), text, fill=(30, 30, 30), font=font)
    return np.asarray(canvas)


def render_views(
    V,
    F,
    *,
    views: Sequence[View] = ("front", "three_quarter", "side"),
    size: tuple[int, int] = (400, 400),
    labels: Sequence[str] | bool = True,
    **kwargs: Any,
) -> bytes:
    """One mesh from several views side by side, as PNG.

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64
    views : sequence of {"front", "three_quarter", "side"}
    size : (width, height) of each panel, pixels
    labels : bool or sequence of str
        ``True`` labels panels with the view names; ``False`` draws none.
    **kwargs
        Colouring and overlay arguments of :func:`~femtools.reporting.render.render_mesh`
        (``scalars``, ``cmap``, ``clim``, ``scalar_bar_title``, ``colors``, ``color``,
        ``polylines``, ``show_edges``, ``zoom``, ``title``).
    """
    frames = render_frames(V, F, list(views), size=size, **kwargs)
    names = [v.replace("_", " ") for v in views] if labels is True else (list(labels) if labels else None)
    return png_bytes(compose(frames, labels=names))


def _item(item: Any, i: int) -> dict:
    if isinstance(item, Mapping):
        if "V" not in item or "F" not in item:
            raise InputError(f"meshes[{i}]", "a mapping item needs keys 'V' and 'F'")
        return dict(item)
    try:
        V, F = item
    except (TypeError, ValueError):
        raise InputError(f"meshes[{i}]", "expected (V, F) or a dict with V, F and colouring keys") from None
    return {"V": V, "F": F}


def render_grid(
    meshes: Sequence[Any],
    *,
    ncols: int = 4,
    size: tuple[int, int] = (300, 300),
    view: View = "front",
    labels: Sequence[str] | None = None,
    **common: Any,
) -> bytes:
    """A grid of meshes (e.g. random identities/expressions/albedos, the paper's Fig. 3b).

    Parameters
    ----------
    meshes : sequence of (V, F) or dict
        Each item is ``(V, F)`` or a dict with ``V``, ``F`` and any per-item colouring keys of
        :func:`~femtools.reporting.render.render_mesh` (``colors``, ``scalars``, ``clim``, ...).
    ncols : int
        Panels per row.
    size : (width, height) of each panel, pixels
    view : {"front", "three_quarter", "side"}
    labels : sequence of str, optional
        Caption under each panel.
    **common
        Colouring keys applied to every item unless the item overrides them.
    """
    items = [_item(m, i) for i, m in enumerate(meshes)]
    if not items:
        raise InputError("meshes", "no meshes to render")
    frames = []
    # One plotter for the whole grid: creating an EGL context costs more than a frame.
    with offscreen_plotter(size) as pl:
        for it in items:
            pl.clear_actors()
            kw = {**common, **{k: v for k, v in it.items() if k not in ("V", "F")}}
            polylines = kw.pop("polylines", ())
            zoom = kw.pop("zoom", 1.0)
            add_mesh_actor(pl, it["V"], it["F"], **kw)
            add_polylines(pl, polylines)
            set_view(pl, view, zoom=zoom)
            frames.append(screenshot(pl))
    return png_bytes(compose(frames, ncols=ncols, labels=labels))


#: Colour of vertices without a counterpart (not on the colour scale).
NO_COUNTERPART_COLOR = (0.62, 0.62, 0.62)
#: Colour of values above the colour cap.
ABOVE_CAP_COLOR = "#2b8cbe"


def robust_clim(values, mask=None, *, percentile: float = 99.0, floor: float = 0.5) -> tuple[float, float]:
    """``(0, cap)``: the ``percentile`` of the finite ``values`` where ``mask`` holds (at least ``floor``)."""
    v = np.asarray(values, dtype=np.float64)
    if mask is not None:
        v = v[np.asarray(mask, dtype=bool)]
    v = v[np.isfinite(v)]
    return 0.0, float(max(floor, np.percentile(v, percentile))) if v.size else float(floor)


def heat_map(
    V,
    F,
    error_mm,
    *,
    clim: tuple[float, float] | None = None,
    mask=None,
    cmap: str = "hot",
    views: Sequence[View] = ("front",),
    size: tuple[int, int] = (600, 600),
    title: str | None = None,
    bar_title: str = "error (mm)",
    cap_label: str | None = None,
) -> bytes:
    """Per-vertex error in mm as colour on the mesh, with a colour bar in mm (paper Fig. 2b).

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64
    error_mm : (n,) float, mm
        Non-negative per-vertex error (e.g. distance to the target surface); NaN: no value.
    clim : (lo, hi) mm, optional
        Colour range; default ``(0, p99)`` of the values inside ``mask`` (:func:`robust_clim`),
        so a few far vertices cannot wash the face out. Pass the same ``clim`` to heat maps that
        should share a scale.
    mask : (n,) bool, optional
        Vertices that have a counterpart (e.g. within the rejection distance). The others, and
        NaN values, are drawn grey and do not set the scale.
    cmap : str
        Matplotlib colormap; ``"hot"`` as in the paper. Values above the cap are drawn in
        :data:`ABOVE_CAP_COLOR`, named in the legend.
    views : sequence of views
        One panel per view, side by side.
    title : str, optional
        Heading over the panels (wrapped to the figure's width).
    bar_title : str
        Colour-bar title; say the unit (``"distance (mm)"``).
    cap_label : str, optional
        Legend text of the above-cap colour (default ``"> {hi} mm"``).
    """
    err = np.array(error_mm, dtype=np.float64)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != err.shape:
            raise InputError("mask", f"expected {err.shape} like the errors, got {m.shape}")
        err[~m] = np.nan
    if clim is None:
        clim = robust_clim(err)
    hi = float(clim[1])
    frames = render_frames(V, F, list(views), size=size, scalars=err, cmap=cmap, clim=clim,
                           scalar_bar_title=bar_title, nan_color=NO_COUNTERPART_COLOR, above_color=ABOVE_CAP_COLOR)
    legend = [(ABOVE_CAP_COLOR, cap_label or f"> {hi:.3g} mm (above the colour cap)")]
    if np.isnan(err).any():
        legend.append(("#9e9e9e", "no counterpart (not on the scale)"))
    return png_bytes(add_legend(compose(frames, title=title), legend))


def add_legend(image: np.ndarray, entries: Sequence[tuple[Any, str]], *, pad: int = 6) -> np.ndarray:
    """Append a row of colour swatches with their labels under ``image``: an in-image legend."""
    from PIL import Image, ImageColor, ImageDraw, ImageFont

    if not entries:
        return image
    im = Image.fromarray(np.asarray(image, dtype=np.uint8))
    font = ImageFont.load_default(size=max(12, min(16, im.width // 50)))
    sw = font.size
    row_h = sw + 2 * pad
    probe = ImageDraw.Draw(im)
    rows: list[list[tuple]] = [[]]
    x = pad
    for color, text in entries:
        w = sw + 4 + probe.textlength(str(text), font=font) + 3 * pad
        if rows[-1] and x + w > im.width:
            rows.append([])
            x = pad
        rows[-1].append((color, str(text), x))
        x += w
    out = Image.new("RGB", (im.width, im.height + len(rows) * row_h), (255, 255, 255))
    out.paste(im, (0, 0))
    draw = ImageDraw.Draw(out)
    for r, row in enumerate(rows):
        y = im.height + r * row_h + pad
        for color, text, x0 in row:
            rgb = ImageColor.getrgb(color) if isinstance(color, str) else tuple(int(round(255 * c)) if max(color) <= 1
                                                                               else int(c) for c in color)
            draw.rectangle([x0, y, x0 + sw, y + sw], fill=rgb, outline=(60, 60, 60))
            draw.text((x0 + sw + 4, y), text, fill=(30, 30, 30), font=font)
    return np.asarray(out)


def overlay(
    V_a,
    F_a,
    V_b,
    F_b,
    *,
    color_a="#d62728",
    color_b=(0.97, 0.97, 0.97),
    opacity_a: float = 1.0,
    views: Sequence[View] = ("front",),
    size: tuple[int, int] = (600, 600),
    title: str | None = None,
    background=(0.55, 0.58, 0.62),
) -> bytes:
    """Mesh ``a`` (e.g. the deformed model, red) over mesh ``b`` (the target, white), Fig. 2a.

    Where the surfaces interleave, the colour shows which one is in front, so a good fit
    appears as a fine red/white mottling. A grey background keeps the white target visible.

    Parameters
    ----------
    V_a, V_b : (n_a, 3), (n_b, 3) float64, mm
    F_a, F_b : (m_a, 3), (m_b, 3) int64
    opacity_a : float
        Opacity of mesh ``a`` (< 1 lets the target show through).
    """
    frames = []
    with offscreen_plotter(size, background=background) as pl:
        add_mesh_actor(pl, V_b, F_b, color=color_b, name="target")
        add_mesh_actor(pl, V_a, F_a, color=color_a, opacity=opacity_a, name="deformed")
        for view in views:
            set_view(pl, view)
            frames.append(screenshot(pl))
    return png_bytes(compose(frames, title=title))


#: Colours cycled over boundary loops, longest loop first (matplotlib's tab10 without grey).
LOOP_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#17becf", "#e377c2", "#8c564b", "#bcbd22")


def boundary_polylines(V, loops: Sequence[Sequence[int]], *, width: float = 5.0) -> list[Polyline]:
    """:class:`Polyline` objects for boundary loops (vertex index lists), coloured in turn."""
    Va = np.asarray(V, dtype=np.float64)
    return [
        Polyline(Va[np.asarray(loop, dtype=np.int64)], color=LOOP_COLORS[i % len(LOOP_COLORS)], width=width)
        for i, loop in enumerate(loops)
        if len(loop) >= 2
    ]


def render_boundary(
    V,
    F,
    loops: Sequence[Sequence[int]],
    *,
    views: Sequence[View] = ("front", "three_quarter"),
    size: tuple[int, int] = (500, 500),
    color=MESH_COLOR,
) -> bytes:
    """The mesh with its boundary loops drawn as coloured tubes, several views side by side."""
    return render_views(V, F, views=views, size=size, color=color,
                        polylines=boundary_polylines(V, loops))
