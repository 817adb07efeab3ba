"""Benchmark of the build report's model explorer in Chromium (issue 22: ready < 2 s, >= 30 fps).

Usage: ``.venv/bin/python benchmarks/bench_viewer_explorer.py [BUILD] [--runs N] [--seconds S]``;
BUILD is a finished ``femtools build`` folder (default ``out``; the default-size build, e.g.
``femtools build /tmp/explorer_build``). Needs Chromium and Playwright (tests/browser_util.py).

It prints, on the level the report chose:

- ``load``: from ``page.goto`` of ``BUILD/report/index.html`` (from ``file://``) to the explorer's
  ``data-femtools-explorer="ready"`` (Python's clock), and the page's own ``performance.now()``
  at the viewer's ready event (from navigation start), median of N fresh pages; baseline: the same level's mesh with
  its colour layers but no explorer (a plain viewer page, no sliders, no fields), written to a
  temporary folder; the ratio explorer / baseline;
- ``redraw``: ``requestAnimationFrame`` frames per second over S seconds while a slider moves
  every frame through its input event (the explorer then synthesises the shape, moves the
  landmarks and contours and redraws: one synthesis per frame); baseline: the same loop on the
  same page with the synthesis skipped (only the redraw); the ratio; and the redraw loop of a
  2-triangle scene on a canvas of the same size (what drawing alone costs on this machine);
- ``synthesis``: one JavaScript synthesis alone (ms, median of 50), and the report's size.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_MOVE = """([name, seconds, synth]) => new Promise(ok => {
  const ex = window.femtoolsExplorers[name], v = window.femtoolsViewers[name];
  const s = document.querySelector('[data-explorer="identity-0"]');
  let frames = 0, t0 = null;
  function step(t) {
    if (t0 === null) t0 = t;
    if (t - t0 >= seconds * 1000) { ok(frames / ((t - t0) / 1000)); return; }
    frames++;
    s.value = String(2.5 * Math.sin(frames / 10));
    if (synth) s.dispatchEvent(new Event("input", {bubbles: true})); else ex.redraw(true);
    requestAnimationFrame(step);
  }
  requestAnimationFrame(step);
})"""

_SYNTH = """(name) => {
  const ex = window.femtoolsExplorers[name], a = new Array(ex.K).fill(1), b = new Array(ex.L).fill(1), t = [];
  for (let i = 0; i < 50; i++) { const t0 = performance.now(); ex.synthesize(a, b); t.push(performance.now() - t0); }
  t.sort((x, y) => x - y);
  return t[25];
}"""


def _baseline_report(build: Path, target: int, out: Path) -> Path:
    """A page with the same level's mesh and colour layers in a plain viewer (no explorer)."""
    from femtools.pipeline import explorer as ex
    from femtools.pyramid.artifacts import read_pyramid
    from femtools.reporting.report import Report
    from femtools.reporting.viewer3d import Scene

    data = ex.explorer_data(read_pyramid(build / "pyramid"), target, build / "register")
    scene = Scene(height_px=560)
    scene.add_mesh("face", data.fields[0, 0], data.faces, colors=data.albedo_mean, layers=ex.explorer_layers(data))
    r = Report("baseline: the level in a plain viewer")
    r.add_viewer(ex.VIEWER_NAME, scene)
    return r.write(out / "baseline")


#: the page's clock (ms from navigation start) when the viewer fires its ready event
_READY_CLOCK = ("document.addEventListener('femtools-viewer-ready', function () {"
                " window.__femtoolsReadyMs = performance.now(); }, true);")


_RENDER = """([name, seconds]) => new Promise(ok => {
  const v = window.femtoolsViewers[name];
  let frames = 0, t0 = null;
  function step(t) {
    if (t0 === null) t0 = t;
    if (t - t0 >= seconds * 1000) { ok(frames / ((t - t0) / 1000)); return; }
    frames++;
    v.render();
    requestAnimationFrame(step);
  }
  requestAnimationFrame(step);
})"""


def _floor_fps(browser, out: Path, seconds: float) -> float:
    """The redraw loop on a 2-triangle scene of the same canvas size: what drawing alone costs here."""
    import numpy as np

    from femtools.reporting.report import Report
    from femtools.reporting.viewer3d import Scene
    from tests import browser_util as bu

    scene = Scene(height_px=560)
    scene.add_mesh("quad", np.array([[-80.0, -100, 0], [80, -100, 0], [80, 100, 0], [-80, 100, 0]]), [[0, 1, 2], [0, 2, 3]])
    r = Report("floor: two triangles")
    r.add_viewer("floor", scene)
    page, _ = bu.open_page(browser, r.write(out / "floor"))
    try:
        bu.wait_ready(page, "floor")
        return page.evaluate(_RENDER, ["floor", seconds])
    finally:
        page.close()


def _load(browser, index: Path, selector: str) -> tuple[float, float]:
    """(Python seconds from goto to ``selector``, the page's clock at the viewer's ready event, s)."""
    from tests import browser_util as bu

    page = browser.new_page(viewport={"width": 1000, "height": 900})
    page.add_init_script(_READY_CLOCK)
    try:
        t0 = time.perf_counter()
        page.goto(index.resolve().as_uri())
        page.wait_for_selector(selector, state="attached", timeout=bu.READY_TIMEOUT_MS)
        wall = time.perf_counter() - t0
        return wall, page.evaluate("window.__femtoolsReadyMs") / 1000
    finally:
        page.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("build", nargs="?", default="out", type=Path)
    ap.add_argument("--runs", type=int, default=5, help="fresh pages per load measurement")
    ap.add_argument("--seconds", type=float, default=4.0, help="duration of each redraw measurement")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    from femtools.pipeline import explorer as ex
    from tests import browser_util as bu

    reason = bu.browser_missing()
    if reason:
        sys.exit(f"bench_viewer_explorer: {reason}")
    index = args.build / "report" / "index.html"
    if not index.is_file():
        sys.exit(f"bench_viewer_explorer: {index}: no build report (run `femtools build {args.build}`)")
    report_bytes = sum(p.stat().st_size for p in index.parent.rglob("*") if p.is_file())
    name = ex.VIEWER_NAME
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        browser = bu.launch(p)
        page, log = bu.open_page(browser, index)
        page.wait_for_selector(f'{bu.container(name)}[data-femtools-explorer="ready"]', state="attached",
                               timeout=bu.READY_TIMEOUT_MS)
        ex_dims = page.evaluate(f"[window.femtoolsExplorers.{name}.K, window.femtoolsExplorers.{name}.L, "
                                f"window.femtoolsExplorers.{name}.M, window.femtoolsExplorers.{name}.n3 / 3]")
        triangles = int(page.get_attribute(bu.container(name), "data-triangles"))
        level = int(re.search(r"Pyramid level (\d+)", index.read_text()).group(1))
        page.locator(bu.container(name)).scroll_into_view_if_needed()
        synth_ms = page.evaluate(_SYNTH, name)
        fps = {}
        for label, synth in (("baseline", False), ("explorer", True), ("baseline", False), ("explorer", True)):
            fps.setdefault(label, []).append(page.evaluate(_MOVE, [name, args.seconds, synth]))
        errors = list(log.errors)
        page.close()
        fps["two triangles (floor)"] = [_floor_fps(browser, Path(tmp), args.seconds)]
        base = _baseline_report(args.build, level, Path(tmp))
        loads = {"explorer": [_load(browser, index, f'{bu.container(name)}[data-femtools-explorer="ready"]')
                              for _ in range(args.runs)],
                 "baseline": [_load(browser, base, f'{bu.container(name)}[data-femtools-viewer="ready"]')
                              for _ in range(args.runs)]}
        browser.close()

    def med(xs):
        xs = sorted(xs)
        return xs[len(xs) // 2]

    print(f"build {args.build}: report {report_bytes / 1e6:.2f} MB, level {level} ({ex_dims[3]} vertices, "
          f"{triangles} triangles), sliders {ex_dims[0]} identity / {ex_dims[1]} expression / {ex_dims[2]} albedo")
    for k in ("explorer", "baseline"):
        w, s = med([x[0] for x in loads[k]]), med([x[1] for x in loads[k]])
        print(f"load to ready, {k:8s}: {w:.2f} s (page clock {s:.2f} s), median of {args.runs}; "
              f"all {', '.join(f'{x[0]:.2f}' for x in loads[k])}")
    print(f"load ratio explorer / baseline: {med([x[0] for x in loads['explorer']]) / med([x[0] for x in loads['baseline']]):.2f}")
    for k in fps:
        print(f"redraw while a slider moves, {k:8s}: {', '.join(f'{x:.1f}' for x in fps[k])} fps")
    print(f"redraw ratio explorer / baseline: {sum(fps['explorer']) / sum(fps['baseline']):.2f}")
    print(f"one JavaScript synthesis: {synth_ms:.2f} ms (median of 50)")
    if errors:
        print(f"console errors: {errors}")


if __name__ == "__main__":
    main()
