"""Matplotlib (Agg) plots returning PNG bytes: line/bar charts and 2-D grid heat maps.

Used for spectra (singular values per mode), error-vs-dimension curves and the
reconstruction-error grid over (identity dims, expression dims). Each call builds its own
figure and closes it, so nothing leaks into pyplot's global state.
"""

from __future__ import annotations

import io
from typing import Mapping, Sequence

import numpy as np

from ..errors import InputError

_DPI = 100


def _figure(size: tuple[float, float]):
    # The object-oriented API with an Agg canvas needs no pyplot and no display.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI, facecolor="white")
    return buf.getvalue()


def _xy(name: str, xy) -> tuple[np.ndarray, np.ndarray]:
    try:
        x, y = xy
    except (TypeError, ValueError):
        raise InputError(f"series {name!r}", "expected an (x, y) pair of arrays") from None
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    if x.shape != y.shape or x.size == 0:
        raise InputError(f"series {name!r}", f"x and y must be non-empty and equal length, got {x.size} and {y.size}")
    return x, y


def plot_lines(
    series: Mapping[str, tuple],
    *,
    xlabel: str = "",
    ylabel: str = "",
    title: str | None = None,
    logy: bool = False,
    kind: str = "line",
    markers: bool = True,
    hlines: Mapping[str, float] | None = None,
    size: tuple[float, float] = (6.4, 4.0),
) -> bytes:
    """Line (or grouped bar) chart of named ``(x, y)`` series, as PNG.

    Parameters
    ----------
    series : dict of str -> (x, y)
        One entry per curve; ``x`` and ``y`` are 1-D of equal length.
    xlabel, ylabel : str
        Axis labels (include units, e.g. ``"error (mm)"``).
    title : str, optional
    logy : bool
        Logarithmic y axis (spectra); non-positive values are dropped by matplotlib.
    kind : {"line", "bar"}
        ``"bar"`` draws grouped bars at the (shared) x positions.
    markers : bool
        Mark data points on line charts.
    hlines : dict of str -> float, optional
        Labelled horizontal reference lines (e.g. a 3 mm threshold).
    size : (width, height) inches at 100 dpi

    Returns
    -------
    bytes
        PNG image.
    """
    if not series:
        raise InputError("series", "no series to plot")
    if kind not in ("line", "bar"):
        raise InputError("kind", f"expected 'line' or 'bar', got {kind!r}")
    data = {str(k): _xy(str(k), v) for k, v in series.items()}
    fig = _figure(size)
    ax = fig.add_subplot()
    if kind == "line":
        for label, (x, y) in data.items():
            ax.plot(x, y, marker="o" if markers and len(x) <= 60 else None, ms=3.5, lw=1.6, label=label)
    else:
        k = len(data)
        xs = np.unique(np.concatenate([x for x, _ in data.values()]))
        step = np.min(np.diff(xs)) if len(xs) > 1 else 1.0
        w = 0.8 * step / k
        for i, (label, (x, y)) in enumerate(data.items()):
            ax.bar(x + (i - (k - 1) / 2) * w, y, width=w, label=label)
    for label, value in (hlines or {}).items():
        ax.axhline(float(value), color="0.35", ls="--", lw=1.0, label=str(label))
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, which="major", alpha=0.3)
    if len(data) > 1 or hlines:
        ax.legend(frameon=False)
    return _png(fig)


def plot_panels(
    panels: Mapping[str, tuple],
    *,
    xlabel: str = "",
    ylabels: Mapping[str, str] | None = None,
    title: str | None = None,
    logy: bool = False,
    size_per_panel: tuple[float, float] = (3.4, 3.0),
) -> bytes:
    """One small line chart per named ``(x, y)`` series, side by side, each on its own y axis.

    For quantities that must not share an axis (the three registration steps minimise different
    objectives, so their energies are not comparable).

    Parameters
    ----------
    panels : dict of str -> (x, y)
        Panel title -> its series.
    ylabels : dict of str -> str, optional
        Y-axis label per panel (with units); default none.
    """
    if not panels:
        raise InputError("panels", "no panels to plot")
    data = {str(k): _xy(str(k), v) for k, v in panels.items()}
    n = len(data)
    fig = _figure((size_per_panel[0] * n, size_per_panel[1]))
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, (label, (x, y)) in zip(axes, data.items()):
        ax.plot(x, y, marker="o" if len(x) <= 60 else None, ms=3.0, lw=1.5)
        if logy and (y > 0).all():
            ax.set_yscale("log")
        ax.set_title(label, fontsize=10)
        ax.set_xlabel(xlabel, fontsize=9)
        if ylabels and label in ylabels:
            ax.set_ylabel(ylabels[label], fontsize=9)
        ax.grid(True, which="major", alpha=0.3)
    if title:
        fig.suptitle(title)
    return _png(fig)


def plot_grid(
    values,
    *,
    xticks: Sequence | None = None,
    yticks: Sequence | None = None,
    xlabel: str = "",
    ylabel: str = "",
    title: str | None = None,
    cbar_label: str = "",
    cmap: str = "viridis",
    annotate: bool = True,
    fmt: str = "{:.2f}",
    size: tuple[float, float] = (6.4, 5.0),
) -> bytes:
    """Heat map of a 2-D array with labelled ticks and a colour bar, as PNG.

    Parameters
    ----------
    values : (a, b) float
        Row ``i`` is drawn at ``yticks[i]``, column ``j`` at ``xticks[j]`` (e.g. the mean
        reconstruction error in mm for identity dims x expression dims). NaN cells are blank.
    xticks : sequence of length b, optional
        Column labels (default ``0..b-1``).
    yticks : sequence of length a, optional
        Row labels (default ``0..a-1``).
    cbar_label : str
        Colour bar label, with units.
    annotate : bool
        Write each cell's value (only when the grid has at most 400 cells).
    fmt : str
        ``str.format`` pattern for annotations.

    Returns
    -------
    bytes
        PNG image.
    """
    A = np.asarray(values, dtype=np.float64)
    if A.ndim != 2 or A.size == 0:
        raise InputError("values", f"expected a non-empty 2-D array, got shape {A.shape}")
    a, b = A.shape
    xt = list(range(b)) if xticks is None else list(xticks)
    yt = list(range(a)) if yticks is None else list(yticks)
    if len(xt) != b or len(yt) != a:
        raise InputError("ticks", f"{len(yt)} y ticks and {len(xt)} x ticks for a {a} x {b} grid")
    fig = _figure(size)
    ax = fig.add_subplot()
    im = ax.imshow(np.ma.masked_invalid(A), cmap=cmap, origin="lower", aspect="auto")
    # At most ~20 labelled ticks per axis: a 150-row grid with every row labelled is
    # unreadable and its text layout costs seconds.
    xs, ys = max(1, -(-b // 20)), max(1, -(-a // 20))
    ax.set_xticks(range(0, b, xs), [str(t) for t in xt[::xs]])
    ax.set_yticks(range(0, a, ys), [str(t) for t in yt[::ys]])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    cb = fig.colorbar(im, ax=ax)
    cb.set_label(cbar_label)
    if annotate and A.size <= 400 and np.isfinite(A).any():
        lo, hi = np.nanmin(A), np.nanmax(A)
        mid = (lo + hi) / 2
        for i in range(a):
            for j in range(b):
                if np.isfinite(A[i, j]):
                    # Dark text on the bright end of the colormap, light text on the dark end.
                    color = "black" if A[i, j] > mid else "white"
                    # kept out of the constrained layout: the labels sit inside the axes
                    ax.text(j, i, fmt.format(A[i, j]), ha="center", va="center", fontsize=8, color=color,
                            in_layout=False)
    return _png(fig)


def crop_box(mask: np.ndarray, margin: float = 0.3) -> tuple[int, int, int, int]:
    """``(x0, x1, y0, y1)`` (half-open pixel ranges) of the mask's bounding box grown by ``margin``,
    at least 8 px and inside the image; the whole image when the mask is empty."""
    h, w = mask.shape
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return 0, w, 0, h
    size = max(rows[-1] - rows[0], cols[-1] - cols[0], 8) * (1 + 2 * margin)
    cy, cx = 0.5 * (rows[0] + rows[-1]), 0.5 * (cols[0] + cols[-1])
    x0, y0 = int(max(0, np.floor(cx - size / 2))), int(max(0, np.floor(cy - size / 2)))
    return x0, int(min(w, np.ceil(cx + size / 2))), y0, int(min(h, np.ceil(cy + size / 2)))
