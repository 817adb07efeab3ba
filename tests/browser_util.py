"""Browser checks of the reports' 3-D viewers: Playwright's sync API on Debian's Chromium.

Playwright's own browser download is not available here, so the browser is ``/usr/bin/chromium``
(``scripts/setup.sh`` installs it as root; ``FEMTOOLS_CHROMIUM`` overrides the path). Headless, with
WebGL on the CPU (ANGLE over SwiftShader: no GPU on the test machines). Reports are opened from
``file://`` exactly as a user opens them.

Use the session fixture ``browser`` (tests/conftest.py; it skips with the reason when Chromium or
Playwright is missing), then::

    page, log = open_page(browser, report / "index.html")
    wait_ready(page, "fit")                  # data-femtools-viewer="ready", returns data-triangles
    rgba = canvas_pixels(page, "fit")        # (h, w, 4) uint8 of the viewer's canvas
    V = viewer_positions(page, "fit", "mesh")   # (n, 3) float64 mm, read back from the page
    assert log.errors == []
"""

from __future__ import annotations

import base64
import io
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CHROMIUM = Path(os.environ.get("FEMTOOLS_CHROMIUM", "/usr/bin/chromium"))
#: WebGL without a GPU (SwiftShader through ANGLE); no sandbox because the tests run as root.
CHROMIUM_ARGS = ["--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
                 "--no-sandbox", "--disable-dev-shm-usage"]
READY_TIMEOUT_MS = 60_000  # a generous bound for a loaded machine, not a performance figure


def browser_missing() -> str | None:
    """Why the browser tests cannot run here, or None."""
    if not (CHROMIUM.is_file() and os.access(CHROMIUM, os.X_OK)) and not shutil.which(str(CHROMIUM)):
        return f"no Chromium at {CHROMIUM} (scripts/setup.sh installs Debian's chromium as root)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install -e '.[dev]')"
    return None


def launch(playwright):
    """Chromium, headless, WebGL on the CPU."""
    return playwright.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)


@dataclass
class PageLog:
    """Console errors and uncaught page errors of one page."""

    errors: list[str] = field(default_factory=list)
    messages: list[str] = field(default_factory=list)


def open_page(browser, index_html: Path, *, width: int = 1000, height: int = 900):
    """Open ``index_html`` from ``file://`` in a new page; returns ``(page, PageLog)``."""
    page = browser.new_page(viewport={"width": width, "height": height})
    log = PageLog()

    def on_console(msg):
        log.messages.append(f"{msg.type}: {msg.text}")
        if msg.type == "error":
            log.errors.append(msg.text)

    page.on("console", on_console)
    page.on("pageerror", lambda exc: log.errors.append(f"page error: {exc}"))
    page.goto(Path(index_html).resolve().as_uri())
    return page, log


def container(name: str) -> str:
    """The CSS selector of viewer ``name``'s container."""
    return f'[data-femtools-scene="{name}"]'


def wait_ready(page, name: str, timeout_ms: int = READY_TIMEOUT_MS) -> int:
    """Wait for viewer ``name``'s ready contract; returns its ``data-triangles``."""
    page.wait_for_selector(f'{container(name)}[data-femtools-viewer="ready"]', timeout=timeout_ms, state="attached")
    return int(page.get_attribute(container(name), "data-triangles"))


def canvas_pixels(page, name: str) -> np.ndarray:
    """The viewer's canvas as ``(h, w, 4) uint8`` (drawn with preserveDrawingBuffer, read by toDataURL)."""
    from PIL import Image

    url = page.eval_on_selector(f"{container(name)} canvas", "c => c.toDataURL('image/png')")
    png = base64.b64decode(url.split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGBA"))


def viewer_positions(page, name: str, mesh: str, *, world: bool = False) -> np.ndarray:
    """Mesh ``mesh``'s current vertex positions in viewer ``name``, ``(n, 3) float64`` mm."""
    fn = "worldPositions" if world else "positions"
    flat = page.evaluate(f"([v, m]) => window.femtoolsViewers[v].{fn}(m)", [name, mesh])
    return np.asarray(flat, dtype=np.float64).reshape(-1, 3)


def not_blank(rgba: np.ndarray) -> bool:
    """True when the image shows something: more than one colour over a fair share of its pixels."""
    rgb = rgba[..., :3].reshape(-1, 3).astype(np.int64)
    background = np.median(rgb, axis=0)
    return bool(np.mean(np.abs(rgb - background).sum(axis=1) > 30) > 0.005)
