"""Small Pillow drawings for reports that must be quick to make: image panels in a row with
titles, points and lines in an image's pixel coordinates, a colour bar, a legend and a line plot
on a log axis. PNG bytes out, no matplotlib.

Why not matplotlib: importing it (Figure, the Agg backend) costs about half a second, more than
the figures of one ``femtools fit`` take to draw with Pillow, and that report is on the path of a
one-frame fit (issue 19). Plots with many axes or tick layouts stay in :mod:`.plots`.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["Panel", "panel", "compose_panels", "png", "font", "colorize", "colorbar", "legend", "marker", "log_plot",
           "RDBU_R"]

TEXT = (20, 20, 20)

#: ColorBrewer's RdBu (11 classes) reversed, blue (low) to red (high): the anchors matplotlib's
#: ``RdBu_r`` interpolates linearly, as (11, 3) in [0, 1].
RDBU_R = np.array([[0x05, 0x30, 0x61], [0x21, 0x66, 0xac], [0x43, 0x93, 0xc3], [0x92, 0xc5, 0xde],
                   [0xd1, 0xe5, 0xf0], [0xf7, 0xf7, 0xf7], [0xfd, 0xdb, 0xc7], [0xf4, 0xa5, 0x82],
                   [0xd6, 0x60, 0x4d], [0xb2, 0x18, 0x2b], [0x67, 0x00, 0x1f]], dtype=np.float64) / 255.0


def font(size: int):
    """Pillow's default font at ``size`` px (its bitmap font where FreeType is missing)."""
    from PIL import ImageFont

    return ImageFont.load_default(size=size)


def _rgb8(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype != np.uint8:
        a = np.round(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8)
    return a[..., :3] if a.ndim == 3 else np.repeat(a[..., None], 3, axis=2)


@dataclass
class Panel:
    """An image cut to ``box`` and scaled to the panel; ``to_px`` maps the full image's pixel
    coordinates (pixel centres at integers) onto it."""

    image: object  # PIL.Image.Image, RGB
    box: tuple[int, int, int, int]
    scale: float
    title: str = ""

    def to_px(self, P: np.ndarray) -> np.ndarray:
        """``(k, 2)`` image px -> ``(k, 2)`` panel px."""
        x0, _, y0, _ = self.box
        return (np.asarray(P, dtype=np.float64) - [x0 - 0.5, y0 - 0.5]) * self.scale


def panel(img: np.ndarray, box, width: int, *, title: str = "", outline: np.ndarray | None = None,
          smooth: bool = False) -> Panel:
    """``img`` (``(h, w, 3)`` float in [0, 1] or uint8) cut to ``box = (x0, x1, y0, y1)`` and scaled
    to ``width`` px (pixels drawn as squares unless ``smooth``); ``outline``: an ``(h, w)`` bool
    mask whose border is drawn in white."""
    from PIL import Image

    x0, x1, y0, y1 = (int(v) for v in box)
    s = width / max(x1 - x0, 1)
    size = (width, max(1, int(round((y1 - y0) * s))))
    cut = _rgb8(img[y0:y1, x0:x1])
    im = Image.fromarray(np.ascontiguousarray(cut)).resize(size, Image.BILINEAR if smooth else Image.NEAREST)
    if outline is not None:
        m = np.asarray(Image.fromarray(outline[y0:y1, x0:x1].astype(np.uint8) * 255).resize(size, Image.NEAREST)) > 0
        inner = m.copy()
        inner[1:] &= m[:-1]
        inner[:-1] &= m[1:]
        inner[:, 1:] &= m[:, :-1]
        inner[:, :-1] &= m[:, 1:]
        a = np.array(im)
        a[m & ~inner] = 255
        im = Image.fromarray(a)
    return Panel(im, (x0, x1, y0, y1), s, title)


def _wrap_height(lines: Sequence[str], f) -> int:
    return len(lines) * (f.size + 3)


def compose_panels(panels: Sequence[Panel], *, title: str = "", right: object | None = None, pad: int = 6,
                   title_size: int = 12) -> object:
    """The panels side by side on white, each with its title (lines split at ``\\n``) above it, the
    figure's ``title`` over all, ``right`` (an image, e.g. a colour bar) after the last panel."""
    from PIL import Image, ImageDraw

    f, ft = font(title_size), font(title_size + 2)
    head = max((_wrap_height(p.title.split("\n"), f) for p in panels if p.title), default=0)
    top = pad + (_wrap_height([title], ft) + pad if title else 0)
    W = sum(p.image.width for p in panels) + pad * (len(panels) + 1) + (right.width + pad if right is not None else 0)
    H = top + head + max(p.image.height for p in panels) + 2 * pad
    if right is not None:
        H = max(H, top + head + right.height + 2 * pad)
    canvas = Image.new("RGB", (W, H), (255, 255, 255))
    d = ImageDraw.Draw(canvas)
    if title:
        d.text(((W - d.textlength(title, font=ft)) / 2, pad), title, fill=TEXT, font=ft)
    x = pad
    for p in panels:
        for k, line in enumerate(p.title.split("\n") if p.title else ()):
            d.text((x + (p.image.width - d.textlength(line, font=f)) / 2, top + k * (f.size + 3)), line, fill=TEXT,
                   font=f)
        canvas.paste(p.image, (x, top + head + pad))
        x += p.image.width + pad
    if right is not None:
        canvas.paste(right, (x, top + head + pad))
    return canvas


def png(im) -> bytes:
    """PNG bytes of a Pillow image; zlib level 1: a report's figures are written once per run, and
    level 6 (the default) spends most of the encoding time for files about a third smaller."""
    buf = io.BytesIO()
    im.save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def colorize(values: np.ndarray, lo: float, hi: float, anchors: np.ndarray = RDBU_R, *, bad=(0.62, 0.62, 0.62),
             over=(1.0, 0.0, 1.0), under=(0.0, 1.0, 1.0)) -> np.ndarray:
    """``(h, w)`` values -> ``(h, w, 3)`` in [0, 1], ``anchors`` spread evenly over ``[lo, hi]`` and
    interpolated linearly; NaN ``bad``, above ``hi`` ``over``, below ``lo`` ``under``."""
    v = np.asarray(values, dtype=np.float64)
    t = (np.clip(v, lo, hi) - lo) / max(hi - lo, 1e-12) * (len(anchors) - 1)
    t = np.where(np.isfinite(t), t, 0.0)
    out = np.stack([np.interp(t, np.arange(len(anchors)), anchors[:, c]) for c in range(3)], axis=-1)
    out[v > hi], out[v < lo], out[~np.isfinite(v)] = over, under, bad
    return out


def colorbar(lo: float, hi: float, height: int, label: str, *, ticks: int = 5, anchors: np.ndarray = RDBU_R,
             size: int = 10) -> object:
    """A vertical colour bar ``height`` px tall, ``ticks`` labelled values from ``lo`` to ``hi``,
    ``label`` written beside it."""
    from PIL import Image, ImageDraw

    f = font(size)
    bw, W = 14, 90
    im = Image.new("RGB", (W, height), (255, 255, 255))
    col = colorize(np.linspace(hi, lo, height)[:, None].repeat(bw, axis=1), lo, hi, anchors)
    im.paste(Image.fromarray(_rgb8(col)), (0, 0))
    d = ImageDraw.Draw(im)
    d.rectangle([0, 0, bw - 1, height - 1], outline=(60, 60, 60))
    for v in np.linspace(lo, hi, ticks):
        y = (hi - v) / max(hi - lo, 1e-12) * (height - 1)
        d.line([bw, y, bw + 3, y], fill=(60, 60, 60))
        d.text((bw + 5, min(max(y - size / 2, 0), height - size - 2)), f"{v:.3g}", fill=TEXT, font=f)
    txt = Image.new("RGB", (height, size + 4), (255, 255, 255))
    ImageDraw.Draw(txt).text(((height - d.textlength(label, font=f)) / 2, 0), label, fill=TEXT, font=f)
    im.paste(txt.rotate(90, expand=True), (W - size - 6, 0))
    return im


def legend(draw, xy: tuple[float, float], entries: Sequence[tuple[tuple, str, str]], *, size: int = 10) -> None:
    """A boxed legend with its top-left corner at ``xy``: ``(rgb 0-255, marker "o" or "x", text)``."""
    f = font(size)
    w = max(draw.textlength(t, font=f) for _, _, t in entries) + size + 14
    x, y = xy
    draw.rectangle([x, y, x + w, y + len(entries) * (size + 4) + 4], fill=(255, 255, 255), outline=(160, 160, 160))
    for k, (rgb, mark, text) in enumerate(entries):
        cy = y + 4 + k * (size + 4) + size / 2
        marker(draw, np.array([[x + 4 + size / 2, cy]]), rgb, mark, size / 2)
        draw.text((x + size + 9, cy - size / 2 - 1), text, fill=TEXT, font=f)


def marker(draw, P: np.ndarray, rgb, mark: str, r: float) -> None:
    """Dots (``"o"``) or crosses (``"x"``) of radius ``r`` px at the ``(k, 2)`` points ``P``."""
    for px, py in np.asarray(P, dtype=np.float64):
        if mark == "x":
            draw.line([px - r, py - r, px + r, py + r], fill=rgb, width=1)
            draw.line([px - r, py + r, px + r, py - r], fill=rgb, width=1)
        else:
            draw.ellipse([px - r, py - r, px + r, py + r], fill=rgb)


def _decades(lo: float, hi: float, most: int = 6) -> np.ndarray:
    """Log-axis ticks: decades, or 1-2-5 steps when fewer than two decades fall in ``[lo, hi]``, or
    four ticks spread evenly on the log axis when even those do not."""
    a, b = int(np.floor(np.log10(lo))), int(np.ceil(np.log10(hi)))
    step = max(1, -(-(b - a) // most))
    t = 10.0 ** np.arange(a, b + 1, step)
    if np.count_nonzero((t >= lo) & (t <= hi)) < 2:
        t = np.array([m * 10.0 ** k for k in range(a, b + 1) for m in (1, 2, 5)])
    if np.count_nonzero((t >= lo) & (t <= hi)) < 2:  # less than a factor 2.5: four ticks, 2 figures
        t = np.array([float(f"{v:.2g}") for v in np.geomspace(lo, hi, 6)[1:-1]])
    return t


def log_plot(groups: Sequence[tuple[str, tuple, list]], *, size=(700, 300), ylabel: str = "", xlabel: str = "",
             title: str = "", log: bool = True) -> object:
    """Lines side by side on one (log) y axis: ``groups`` of ``(label, rgb 0-255, segments)``, each
    segment ``(x (k,), y (k,))`` drawn as a line with dots (a lone dot when ``k = 1``); x is shared,
    each group's label is written above its stretch, a dotted line before each group."""
    from PIL import Image, ImageDraw

    W, H = size
    left, right, top, bottom = 62, 12, 74, 34
    im = Image.new("RGB", (W, H), (255, 255, 255))
    d = ImageDraw.Draw(im)
    f, fs, ft = font(10), font(9), font(13)
    xs = [np.asarray(x, np.float64) for _, _, segs in groups for x, _ in segs]
    ys = [np.asarray(y, np.float64) for _, _, segs in groups for _, y in segs]
    allx = np.concatenate(xs) if xs else np.zeros(1)
    ally = np.concatenate(ys) if ys else np.ones(1)
    ally = ally[np.isfinite(ally) & ((ally > 0) if log else True)]
    ally = ally if ally.size else np.ones(1)
    tr = np.log10 if log else (lambda v: np.asarray(v, np.float64))
    y0, y1 = float(tr(ally.min())), float(tr(ally.max()))
    span = max(y1 - y0, 1e-9)
    y0, y1 = y0 - 0.05 * span, y1 + 0.05 * span
    x0, x1 = float(allx.min()) - 1.0, float(allx.max()) + 1.0

    def at(x, y):
        u = left + (np.asarray(x, np.float64) - x0) / max(x1 - x0, 1e-9) * (W - left - right)
        v = top + (y1 - tr(np.asarray(y, np.float64))) / (y1 - y0) * (H - top - bottom)
        return np.stack([u, v], axis=-1)

    ticks = _decades(10 ** y0, 10 ** y1) if log else np.linspace(y0, y1, 5)
    for t in ticks:
        if y0 <= tr(t) <= y1:
            v = float(at(x0, t)[1])
            d.line([left, v, W - right, v], fill=(225, 225, 225))
            lab = f"{t:.3g}"
            d.text((left - 6 - d.textlength(lab, font=f), v - 6), lab, fill=TEXT, font=f)
    d.rectangle([left, top, W - right, H - bottom], outline=(60, 60, 60))
    for label, rgb, segs in groups:
        if not segs:
            continue
        gx = np.concatenate([np.asarray(x, np.float64) for x, _ in segs])
        sep = float(at(gx.min() - 1.0, 1.0)[0])
        for yy in range(top, H - bottom, 4):
            d.point((sep, yy), fill=(150, 150, 150))
        for x, y in segs:
            ok = np.isfinite(np.asarray(y, np.float64)) & ((np.asarray(y) > 0) if log else True)
            P = at(np.asarray(x)[ok], np.asarray(y)[ok])
            if len(P) > 1:
                d.line([tuple(p) for p in P], fill=rgb, width=2)
            marker(d, P, rgb, "o", 2.5)
        cx = float(at(0.5 * (gx.min() + gx.max()), 1.0)[0])
        lines = label.split("\n")
        for k, line in enumerate(lines):
            d.text((cx - d.textlength(line, font=fs) / 2, top - 4 - (len(lines) - k) * 11), line, fill=rgb, font=fs)
    if title:
        d.text(((W - d.textlength(title, font=ft)) / 2, 4), title, fill=TEXT, font=ft)
    if xlabel:
        d.text(((W - d.textlength(xlabel, font=f)) / 2, H - bottom + 10), xlabel, fill=TEXT, font=f)
    if ylabel:
        txt = Image.new("RGB", (H - top - bottom, 14), (255, 255, 255))
        ImageDraw.Draw(txt).text(((H - top - bottom - d.textlength(ylabel, font=f)) / 2, 0), ylabel, fill=TEXT, font=f)
        im.paste(txt.rotate(90, expand=True), (4, top))
    return im
