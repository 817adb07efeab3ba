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
    H = nrows * (ch + label_h) + (nrows + 1) * pad
    canvas = Image.new("RGB", (W, H), tuple(background))
    draw = ImageDraw.Draw(canvas)
    for i, im in enumerate(images):
        r, c = divmod(i, ncols)
        x0 = pad + c * (cw + pad)
        y0 = pad + r * (ch + label_h + pad)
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


def heat_map(
    V,
    F,
    error_mm,
    *,
    clim: tuple[float, float] | None = None,
    cmap: str = "hot",
    views: Sequence[View] = ("front",),
    size: tuple[int, int] = (600, 600),
    title: str | None = None,
    bar_title: str = "error (mm)",
) -> bytes:
    """Per-vertex error in mm as colour on the mesh, with a colour bar in mm (paper Fig. 2b).

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64
    error_mm : (n,) float, mm
        Non-negative per-vertex error (e.g. distance to the target surface).
    clim : (lo, hi) mm, optional
        Colour range; default ``(0, max error)`` so heat maps of successive steps can share
        a range when the caller passes the same ``clim``.
    cmap : str
        Matplotlib colormap; ``"hot"`` as in the paper.
    views : sequence of views
        One panel per view, side by side.
    """
    err = np.asarray(error_mm, dtype=np.float64)
    if clim is None:
        hi = float(np.nanmax(err)) if err.size else 1.0
        clim = (0.0, hi if hi > 0 else 1.0)
    frames = render_frames(V, F, list(views), size=size, title=title, scalars=err, cmap=cmap,
                           clim=clim, scalar_bar_title=bar_title)
    return png_bytes(frames[0] if len(frames) == 1 else compose(frames))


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
        if title:
            pl.add_text(str(title), position="upper_edge", font_size=12, color="black")
        for view in views:
            set_view(pl, view)
            frames.append(screenshot(pl))
    return png_bytes(frames[0] if len(frames) == 1 else compose(frames, background=(140, 148, 158)))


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
