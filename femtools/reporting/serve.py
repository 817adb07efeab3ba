"""Serving a femtools report on 127.0.0.1 (``femtools view``): which page a path names, and a static
file server that answers the byte ranges a report's video seeks by.

Reports open from ``file://`` as well; serving them is for browsers or set-ups that restrict
``file://`` pages. The report folder's parent is served, so the links a report makes to its output
(``../overlay.mp4``, a batch's ``../jobs/...``) work too.
"""

from __future__ import annotations

import functools
import os
import re
from http import HTTPStatus
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from ..errors import InputError

#: where an output folder keeps its report, in the order looked for
REPORT_SUBDIRS = ("qa", "report")


def find_report(path: Path) -> Path:
    """The ``index.html`` of the report PATH names (module docstring); InputError naming PATH."""
    p = Path(path).expanduser()
    if not p.exists():
        raise InputError(p, "does not exist (give a report folder, its index.html, or an output folder)")
    if p.is_file():
        if p.suffix.lower() not in (".html", ".htm"):
            raise InputError(p, "is not a report page (an .html file) nor a folder")
        page = p
    else:
        page = next((c for c in [p / "index.html", *(p / s / "index.html" for s in REPORT_SUBDIRS)] if c.is_file()),
                    None)
        if page is None:
            raise InputError(p, "is not a femtools report: no index.html, qa/index.html or report/index.html in it")
    if not (page.parent / "report.json").is_file():
        raise InputError(page, "is not a femtools report page: no report.json beside it")
    return page.resolve()


class _Handler(SimpleHTTPRequestHandler):
    """Static files with single byte ranges: the report's video seeks by range requests, which
    ``SimpleHTTPRequestHandler`` does not answer (it always sends the whole file)."""

    def log_message(self, format, *args):  # noqa: A002 - the base class's name; one line per request is noise here
        pass

    def send_head(self):
        if self.path == "/favicon.ico" and not os.path.isfile(self.translate_path(self.path)):
            # browsers ask for it; a 404 would be a console error on every report page
            self.send_response(HTTPStatus.NO_CONTENT)
            self.end_headers()
            return None
        m = re.fullmatch(r"bytes=(\d*)-(\d*)", self.headers.get("Range", "").strip())
        path = self.translate_path(self.path)
        if m is None or not os.path.isfile(path) or m.group(1) == m.group(2) == "":
            return super().send_head()
        size = os.path.getsize(path)
        first, last = m.group(1), m.group(2)
        start, end = (int(first), min(int(last) if last else size - 1, size - 1)) if first else \
            (max(size - int(last), 0), size - 1)
        if start > end or start >= size:
            self.send_error(HTTPStatus.REQUESTED_RANGE_NOT_SATISFIABLE)
            return None
        f = open(path, "rb")
        f.seek(start)
        self.send_response(HTTPStatus.PARTIAL_CONTENT)
        self.send_header("Content-Type", self.guess_type(path))
        self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
        self.send_header("Content-Length", str(end - start + 1))
        self.end_headers()
        self._left = end - start + 1
        return f

    def copyfile(self, source, outputfile):
        left = getattr(self, "_left", None)
        if left is None:
            return super().copyfile(source, outputfile)
        while left > 0:
            chunk = source.read(min(left, 1 << 16))
            if not chunk:
                break
            outputfile.write(chunk)
            left -= len(chunk)
        self._left = None

    def end_headers(self):
        if self.command in ("GET", "HEAD") and not getattr(self, "_left", None):
            self.send_header("Accept-Ranges", "bytes")
        super().end_headers()


def report_server(page: Path, port: int = 0) -> tuple[ThreadingHTTPServer, str]:
    """A server on 127.0.0.1 for the report ``page`` (:func:`find_report`), not yet started.

    Parameters
    ----------
    page : Path
        The report's ``index.html``; its folder's parent is served.
    port : int
        TCP port; 0 picks a free one.

    Returns
    -------
    server : ThreadingHTTPServer
        Call ``serve_forever()``; ``server_close()`` when done.
    url : str
        The page's address on it.
    """
    root = page.parent.parent
    try:
        server = ThreadingHTTPServer(("127.0.0.1", port), functools.partial(_Handler, directory=str(root)))
    except OSError as exc:
        raise InputError(f"127.0.0.1:{port}", f"cannot listen there ({exc.strerror or exc})") from None
    return server, f"http://127.0.0.1:{server.server_address[1]}/{page.relative_to(root).as_posix()}"
