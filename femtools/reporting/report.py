"""A small self-contained HTML report: headings, paragraphs, tables, figures, JSON attachments.

Every stage builds one :class:`Report` and writes it as a directory::

    directory/index.html        the page (inline CSS, no external assets)
    directory/report.json       the same content, structured (tables as raw values)
    directory/figures/*.png     the images
    directory/<name>.json       the JSON attachments
    directory/viewer/*.js       the interactive 3-D views (:meth:`Report.add_viewer`, :mod:`.viewer3d`)

The whole directory is written with :func:`femtools.atomic.atomic_directory`, so a failure while
writing leaves an earlier report intact and never a half-written one.
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import math
import numbers
import os
import re
import struct
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .. import __version__
from ..atomic import atomic_directory, check_replaceable, json_default, write_bytes, write_json, write_text
from ..errors import InputError
from . import viewer3d

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
#: Attachment names that would clash with the report's own files.
_RESERVED = {"index", "report"}

_CSS = """
body{font-family:-apple-system,"Segoe UI",Roboto,Helvetica,Arial,sans-serif;margin:0;
background:#f6f7f9;color:#1d2330;line-height:1.45}
main{max-width:1100px;margin:0 auto;padding:24px 32px 8px;background:#fff;
box-shadow:0 0 12px rgba(0,0,0,.06);min-height:100vh}
h1{font-size:1.7em;margin:.2em 0 .6em;border-bottom:2px solid #c0392b;padding-bottom:.2em}
h2{font-size:1.3em;margin:1.4em 0 .5em;color:#2c3e50}
h3,h4,h5,h6{font-size:1.05em;margin:1.1em 0 .4em;color:#34495e}
p{margin:.5em 0}
nav.toc{font-size:.9em;background:#f0f3f7;padding:8px 14px;border-radius:6px}
nav.toc a{margin-right:14px;color:#2a5db0;text-decoration:none}
table{border-collapse:collapse;margin:.6em 0 1.2em;font-size:.9em}
caption{caption-side:top;text-align:left;font-weight:600;padding:4px 0;color:#34495e}
th,td{border:1px solid #dde2ea;padding:4px 10px;vertical-align:top}
th{background:#eef1f6;text-align:left}
tbody tr:nth-child(even){background:#fafbfc}
td.num{text-align:right;font-variant-numeric:tabular-nums;font-family:ui-monospace,Menlo,monospace}
figure{margin:1em 0 1.4em;display:inline-block;max-width:100%}
figure img{max-width:100%;height:auto;border:1px solid #e3e6ea;background:#fff}
figcaption{font-size:.88em;color:#4a5565;margin-top:4px;max-width:100%}
ul.attach{font-size:.9em}
code{font-family:ui-monospace,Menlo,monospace;font-size:.9em}
footer{margin-top:2.5em;border-top:1px solid #dde2ea;padding:8px 0 16px;font-size:.8em;color:#6b7480}
"""


def format_value(value: Any) -> str:
    """Human-readable text for one table cell.

    Integers keep all digits (with thin separators for thousands); floats get four significant
    digits, switching to scientific notation outside ``[1e-3, 1e6)``; ``None``/NaN show a dash.

    Parameters
    ----------
    value : Any
        A cell value (number, bool, str, sequence, numpy scalar or small array).

    Returns
    -------
    str
        Plain text (not yet HTML-escaped).
    """
    if value is None:
        return "\u2014"
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, numbers.Integral):
        return f"{int(value):,}".replace(",", "\u2009")
    if isinstance(value, numbers.Real):
        v = float(value)
        if math.isnan(v):
            return "\u2014"
        if math.isinf(v):
            return "\u221e" if v > 0 else "-\u221e"
        if v == 0.0:
            return "0"
        a = abs(v)
        if a >= 1e6 or a < 1e-3:
            return f"{v:.3e}"
        decimals = max(0, 3 - int(math.floor(math.log10(a))))
        return f"{v:.{decimals}f}"
    if isinstance(value, (list, tuple)):
        items = [format_value(x) for x in value[:12]]
        more = f", \u2026 ({len(value)} total)" if len(value) > 12 else ""
        return ", ".join(items) + more
    return str(value)


def _is_numeric(value: Any) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (numbers.Number, np.number))


def _png_size(data: bytes) -> tuple[int, int]:
    # The IHDR chunk always comes first, so width/height sit at fixed offsets.
    width, height = struct.unpack(">II", data[16:24])
    return int(width), int(height)


def _check_name(name: str, what: str) -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise InputError(
            repr(name),
            f"invalid {what} name: use letters, digits, '_', '-', '.' (no path separators)",
        )
    return name


def _json_ready(obj: Any) -> Any:
    """Round-trip through JSON so numpy values become plain Python and bad objects fail early."""
    return json.loads(json.dumps(obj, default=json_default, allow_nan=True))


class Report:
    """An HTML report assembled block by block and written atomically as a directory.

    Parameters
    ----------
    title : str
        Page title (``<h1>`` and ``<title>``).

    Examples
    --------
    >>> r = Report("QA of template")
    >>> r.add_heading("Counts")
    >>> r.add_table([{"vertices": 11510, "faces": 22800}])
    >>> path = r.write("out/qa")  # doctest: +SKIP
    """

    def __init__(self, title: str):
        self.title = str(title)
        self.created = _dt.datetime.now(_dt.timezone.utc)
        self._blocks: list[dict] = []
        self._images: dict[str, bytes] = {}
        self._attachments: dict[str, Any] = {}
        self._viewers: dict[str, viewer3d.Scene] = {}
        self._viewer_scripts: dict[str, Path] = {}

    # ------------------------------------------------------------------ building
    def add_heading(self, text: str, level: int = 2) -> None:
        """Add a section heading; ``level`` 2..6 (1 is the page title)."""
        if not isinstance(level, int) or not 2 <= level <= 6:
            raise InputError("heading", f"level must be an integer in 2..6, got {level!r}")
        anchor = f"s{len(self._blocks)}-" + re.sub(r"[^a-z0-9]+", "-", str(text).lower()).strip("-")
        self._blocks.append({"type": "heading", "text": str(text), "level": level, "id": anchor})

    def add_paragraph(self, text: str) -> None:
        """Add a paragraph of plain text (escaped; blank lines start a new paragraph)."""
        self._blocks.append({"type": "paragraph", "text": str(text)})

    def add_table(self, rows: Sequence[Mapping[str, Any]], caption: str | None = None) -> None:
        """Add a table; columns are the union of the rows' keys in first-seen order.

        Parameters
        ----------
        rows : list of dict
            One dict per row; missing keys show as a dash. Numbers are right-aligned and
            formatted by :func:`format_value`; raw values go to ``report.json``.
        caption : str, optional
            Shown above the table.
        """
        rows = list(rows)
        for i, row in enumerate(rows):
            if not isinstance(row, Mapping):
                raise InputError("table", f"row {i} is a {type(row).__name__}, expected a dict")
        columns: list[str] = []
        for row in rows:
            for k in row:
                if str(k) not in columns:
                    columns.append(str(k))
        clean = [{str(k): v for k, v in row.items()} for row in rows]
        self._blocks.append(
            {"type": "table", "caption": caption, "columns": columns, "rows": clean}
        )

    def add_key_values(self, mapping: Mapping[str, Any], caption: str | None = None) -> None:
        """Add a two-column table (``quantity``, ``value``) from a flat mapping."""
        self.add_table([{"quantity": k, "value": v} for k, v in mapping.items()], caption)

    def add_image(self, name: str, png_bytes: bytes, caption: str | None = None) -> None:
        """Add a PNG figure stored as ``figures/<name>.png``.

        Parameters
        ----------
        name : str
            File stem (letters, digits, ``_-.``); a trailing ``.png`` is accepted. Unique.
        png_bytes : bytes
            A PNG image (checked by its signature).
        caption : str, optional
            Figure caption.
        """
        stem = name[:-4] if isinstance(name, str) and name.lower().endswith(".png") else name
        stem = _check_name(stem, "image")
        if stem in self._images:
            raise InputError(repr(stem), "an image of this name is already in the report")
        data = bytes(png_bytes)
        if not data.startswith(_PNG_SIGNATURE) or len(data) < 24:
            raise InputError(repr(stem), "image data is not a PNG (bad signature)")
        self._images[stem] = data
        width, height = _png_size(data)
        self._blocks.append(
            {"type": "image", "name": stem, "file": f"figures/{stem}.png", "caption": caption,
             "width": width, "height": height}
        )

    def add_link(self, text: str, href: str) -> None:
        """Add a paragraph linking to ``href`` (a relative path such as ``../model/qa/index.html``)."""
        href = str(href)
        if re.match(r"^[a-z][a-z0-9+.-]*:", href, re.I) or href.startswith("//"):
            raise InputError(repr(href), "links must be relative paths (the report is self-contained)")
        self._blocks.append({"type": "link", "text": str(text), "href": href})

    def add_json(self, name: str, obj: Any) -> None:
        """Attach a JSON document written as ``<name>.json`` and linked from the page.

        ``obj`` must be JSON-serialisable (numpy scalars and arrays are converted).
        """
        stem = name[:-5] if isinstance(name, str) and name.lower().endswith(".json") else name
        stem = _check_name(stem, "attachment")
        if stem in _RESERVED or stem in self._attachments:
            raise InputError(repr(stem), "attachment name is reserved or already used")
        try:
            self._attachments[stem] = _json_ready(obj)
        except (TypeError, ValueError) as exc:
            raise InputError(repr(stem), f"attachment is not JSON-serialisable: {exc}") from None
        self._blocks.append({"type": "json", "name": stem, "file": f"{stem}.json"})

    def add_viewer(self, name: str, scene: viewer3d.Scene, caption: str | None = None,
                   scripts: Sequence[str | os.PathLike] = ()) -> None:
        """Add an interactive 3-D view of ``scene`` (three.js, works from ``file://``).

        Parameters
        ----------
        name : str
            Unique viewer name: ``viewer/scene_<name>.js``, ``window.femtoolsViewers[name]``.
        scene : femtools.reporting.viewer3d.Scene
        caption : str, optional
        scripts : sequence of path
            Report-specific classic scripts (e.g. a model explorer) copied into ``viewer/`` and
            loaded after the viewer and the scenes; one file name is loaded once per page.
        """
        name = _check_name(name, "viewer")
        if not isinstance(scene, viewer3d.Scene):
            raise InputError(repr(name), f"a viewer needs a femtools.reporting.viewer3d.Scene, got {type(scene).__name__}")
        if name in self._viewers:
            raise InputError(repr(name), "a viewer of this name is already in the report")
        for p in viewer3d.check_scripts(scripts):
            if self._viewer_scripts.setdefault(p.name, p).resolve() != p.resolve():
                raise InputError(str(p), "another viewer script of this file name is already in the report")
        self._viewers[name] = scene
        self._blocks.append({"type": "viewer", "name": name, "file": f"viewer/scene_{name}.js", "caption": caption,
                             "scripts": [Path(p).name for p in scripts], "scene": scene.summary()})

    # ------------------------------------------------------------------ output
    def to_dict(self) -> dict:
        """The structured content written as ``report.json``."""
        return {
            "title": self.title,
            "created_utc": self.created.isoformat(timespec="seconds"),
            "femtools_version": __version__,
            "blocks": _json_ready(self._blocks),
        }

    def to_html(self) -> str:
        """The page as one self-contained HTML string (all text escaped)."""
        e = html.escape
        parts = [
            "<!DOCTYPE html>",
            '<html lang="en"><head><meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            f"<title>{e(self.title)}</title><style>{_CSS}{viewer3d.VIEWER_CSS if self._viewers else ''}</style>"
            "</head><body><main>",
            f"<h1>{e(self.title)}</h1>",
        ]
        toc = [b for b in self._blocks if b["type"] == "heading" and b["level"] == 2]
        if len(toc) > 2:
            links = "".join(f'<a href="#{e(b["id"])}">{e(b["text"])}</a>' for b in toc)
            parts.append(f'<nav class="toc">{links}</nav>')
        attachments = []
        for b in self._blocks:
            kind = b["type"]
            if kind == "heading":
                lv = b["level"]
                parts.append(f'<h{lv} id="{e(b["id"])}">{e(b["text"])}</h{lv}>')
            elif kind == "paragraph":
                for para in re.split(r"\n\s*\n", b["text"]):
                    parts.append(f"<p>{e(para.strip())}</p>")
            elif kind == "table":
                parts.append(_table_html(b))
            elif kind == "image":
                cap = b["caption"]
                alt = e(cap if cap else b["name"], quote=True)
                parts.append(
                    f'<figure><img src="{e(b["file"])}" alt="{alt}" width="{b["width"]}" '
                    f'height="{b["height"]}" loading="lazy">'
                    + (f"<figcaption>{e(cap)}</figcaption>" if cap else "")
                    + "</figure>"
                )
            elif kind == "link":
                parts.append(f'<p><a href="{e(b["href"], quote=True)}">{e(b["text"])}</a></p>')
            elif kind == "json":
                attachments.append(b)
            elif kind == "viewer":
                parts.append(viewer3d.viewer_html(b["name"], b["caption"]))
        if attachments:
            parts.append("<h2>Attachments</h2><ul class=\"attach\">")
            for b in attachments:
                parts.append(f'<li><a href="{e(b["file"])}"><code>{e(b["file"])}</code></a></li>')
            parts.append("</ul>")
        stamp = self.created.strftime("%Y-%m-%d %H:%M:%S UTC")
        parts.append(
            f"<footer>Generated {e(stamp)} by femtools {e(__version__)}. "
            "Structured content: <a href=\"report.json\"><code>report.json</code></a>.</footer>"
        )
        parts.append("</main>")
        if self._viewers:
            parts.append(viewer3d.scripts_html(list(self._viewers), list(self._viewer_scripts.values())))
        parts.append("</body></html>")
        return "\n".join(parts) + "\n"

    @staticmethod
    def read_figure(directory: str | os.PathLike, name: str) -> bytes | None:
        """The PNG of figure ``name`` in a written report's ``directory``, or None (the build
        report gathers the stages' key figures this way, without knowing the report's layout)."""
        p = Path(directory) / "figures" / f"{name}.png"
        return p.read_bytes() if p.is_file() else None

    def write_contents(self, directory: str | os.PathLike) -> Path:
        """Write the report files into an existing directory (not atomic by itself).

        For stages that assemble a larger directory artifact inside their own
        :func:`~femtools.atomic.atomic_directory`; everyone else calls :meth:`write`.
        """
        directory = Path(directory)
        if self._images:
            (directory / "figures").mkdir(parents=True, exist_ok=True)
        for stem, data in self._images.items():
            write_bytes(directory / "figures" / f"{stem}.png", data)
        for stem, obj in self._attachments.items():
            write_json(directory / f"{stem}.json", obj)
        if self._viewers:
            viewer3d.write_viewer_files(directory, self._viewers, list(self._viewer_scripts.values()))
        write_json(directory / "report.json", self.to_dict())
        write_text(directory / "index.html", self.to_html())
        return directory / "index.html"

    def write(self, directory: str | os.PathLike) -> Path:
        """Write the report directory atomically and return the path of ``index.html``.

        An existing report at ``directory`` is replaced only once the new one is complete. A
        non-empty directory that is not a femtools report (no ``report.json``) is refused
        rather than replaced, since replacing it would delete unrelated files.

        Raises
        ------
        InputError
            If ``directory`` is a file or a non-empty directory that is not a report.
        """
        # report.json holds the record of what was written (femtools.atomic.stamp_output)
        directory = check_replaceable(directory, "report.json", "femtools report", kind="report", record="report.json")
        with atomic_directory(directory, kind="report", what="femtools report", record="report.json") as tmp:
            self.write_contents(tmp)
        return directory / "index.html"


def _table_html(block: dict) -> str:
    e = html.escape
    cols = block["columns"]
    out = ["<table>"]
    if block["caption"]:
        out.append(f"<caption>{e(block['caption'])}</caption>")
    out.append("<thead><tr>" + "".join(f"<th>{e(c)}</th>" for c in cols) + "</tr></thead><tbody>")
    for row in block["rows"]:
        cells = []
        for c in cols:
            v = row.get(c)
            cls = ' class="num"' if _is_numeric(v) else ""
            cells.append(f"<td{cls}>{e(format_value(v))}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)
