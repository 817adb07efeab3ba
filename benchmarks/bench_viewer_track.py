"""Benchmark of the track report's 3-D view (issue 22): its size, load to "ready" and redraw rate
in Chromium, against the same mesh without the animation (the baseline, as ratios in one run).

Usage::

    .venv/bin/python benchmarks/bench_viewer_track.py [--levels 2000,4000] [--targets 25] [--frames 300]
                                                      [--repeat 3] [--track OUT ...]

Scenes: what :func:`femtools.tracking.report.track_scene` writes, at each ``--levels`` vertex count
(a grid mesh of that size, ``--targets`` float32 expression targets of face size, ``--frames`` frames
with a pose each) beside the same mesh alone (no animation: the baseline); with ``--track``, also the
report of a real ``femtools track`` output as written (its ``qa/index.html``).

Figures, each the median over ``--repeat`` fresh pages (the machine is shared):

- size: ``viewer/scene_*.js`` and the whole report folder, MB;
- load to ready: from the navigation's start to ``data-femtools-viewer="ready"`` (a
  MutationObserver set before the page loads), ms;
- redraw fps: ``setTime`` to a new frame (the basis sum in JavaScript, the pose, the normals) and
  a finished WebGL draw (``gl.finish``), back to back over 120 frames; the baseline redraws its
  static mesh (``render`` and ``gl.finish``);
- played fps: draws per second while the view's own Play runs (one ``setTime`` and draw per
  requestAnimationFrame, headless Chromium's clock) over 2 s, the view scrolled on screen: what
  the page shows, the compositor's raster of the canvas included (on SwiftShader that, not the
  view's own work, is the limit); the baseline redraws its static mesh on every frame the same way.

WebGL runs on the CPU here (SwiftShader): a GPU draws far faster; the ratios are what compare.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

READY_JS = """
window.__readyAt = null;
new MutationObserver(function (_, obs) {
  if (document.querySelector('[data-femtools-viewer="ready"]')) { window.__readyAt = performance.now(); obs.disconnect(); }
}).observe(document, {attributes: true, subtree: true, attributeFilter: ["data-femtools-viewer"]});
"""

REDRAW_JS = """([name, n, animated]) => {
  const v = window.femtoolsViewers[name], gl = v.three.renderer.getContext();
  const T = animated ? v.spec.animation.times : null;
  const t0 = performance.now();
  for (let i = 0; i < n; i++) {
    if (animated) v.setTime(T[(i + 1) % T.length]); else v.render();
    gl.finish();
  }
  return n * 1000 / (performance.now() - t0);
}"""

PLAYED_JS = """([name, ms, animated]) => new Promise(ok => {
  const v = window.femtoolsViewers[name];
  let draws = 0, run = true;
  const orig = v.render.bind(v);
  v.render = function () { draws++; orig(); };
  if (animated) v.play();
  else (function step() { if (run) { v.render(); requestAnimationFrame(step); } })();
  setTimeout(() => { run = false; if (animated) v.pause(); v.render = orig; ok(draws * 1000 / ms); }, ms);
})"""


def grid_mesh(n: int):
    """A curved grid of about ``n`` vertices, face-sized (mm), and its triangles."""
    k = int(round(np.sqrt(n)))
    u, v = np.meshgrid(np.linspace(-80, 80, k), np.linspace(-100, 100, k))
    V = np.stack([u.ravel(), -v.ravel(), 600.0 - 0.004 * (u.ravel() ** 2 + v.ravel() ** 2)], axis=1)
    i = np.arange(k * k).reshape(k, k)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    return V, np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])


def write_reports(folder: Path, n: int, k: int, T: int, seed: int = 0):
    """The animated scene (track.js loaded, as in the track report) and the static baseline."""
    from femtools.reporting.report import Report
    from femtools.reporting.viewer3d import Scene
    from femtools.tracking.report import TRACK_JS

    rng = np.random.default_rng(seed)
    V, F = grid_mesh(n)
    V0 = V - [0, 0, 600.0]
    targets = rng.normal(scale=150.0, size=(k, V.shape[0], 3))  # face-sized, as T_j = C x2 alpha x3 e_j
    weights = 0.01 * np.sin(np.linspace(0, 6, T)[:, None] + rng.uniform(0, 6, k)[None])
    ang = 0.2 * np.sin(np.linspace(0, 4, T))
    R = np.stack([[[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]] for a in ang])
    t = np.tile([0.0, 0.0, 600.0], (T, 1))
    colors = np.full((V.shape[0], 3), 0.7)
    out = {}
    for kind in ("track", "static"):
        scene = Scene(up=(0, -1, 0), front=(0, 0, -1))
        scene.add_mesh("face", V0 if kind == "track" else V, F, colors=colors)
        if kind == "track":
            scene.set_animation("face", np.arange(T) / 30.0, targets, weights, R=R, t=t, precision="float32")
        rep = Report(f"bench {kind} {n}")
        rep.add_viewer(kind, scene, scripts=[TRACK_JS] if kind == "track" else ())
        out[kind] = rep.write(folder / f"{kind}_{n}")
    return out


def measure(browser, index: Path, name: str, animated: bool, repeat: int) -> dict:
    from tests import browser_util as bu

    ready, redraw, played = [], [], []
    for _ in range(repeat):
        page = browser.new_page(viewport={"width": 1000, "height": 900})
        page.add_init_script(READY_JS)
        page.goto(index.resolve().as_uri())
        bu.wait_ready(page, name)
        page.wait_for_function("window.__readyAt !== null")
        ready.append(page.evaluate("window.__readyAt"))
        # on screen: Chromium does not composite a canvas below the fold, which would flatter played fps
        page.eval_on_selector(bu.container(name), "c => c.scrollIntoView()")
        # played first: the back-to-back redraws leave the compositor behind for a few seconds
        played.append(page.evaluate(PLAYED_JS, [name, 2000, animated]))
        redraw.append(page.evaluate(REDRAW_JS, [name, 120, animated]))
        page.close()
    size = lambda ps: sum(p.stat().st_size for p in ps) / 1e6  # noqa: E731
    folder = index.parent
    return {"scene_mb": size(folder.glob("viewer/scene_*.js")), "report_mb": size(p for p in folder.rglob("*") if p.is_file()),
            "ready_ms": statistics.median(ready), "redraw_fps": statistics.median(redraw),
            "played_fps": statistics.median(played)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--levels", default="2000,4000")
    ap.add_argument("--targets", type=int, default=25)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--track", nargs="*", default=[], help="femtools track outputs whose report to measure")
    a = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    from tests import browser_util as bu

    why = bu.browser_missing()
    if why:
        print(f"bench_viewer_track: {why}")
        return 1
    print(f"machine: {platform.processor() or platform.machine()}, {platform.system()} {platform.release()}, "
          f"Chromium {bu.CHROMIUM} (WebGL on SwiftShader)")
    print(f"{'scene':<34}{'scene MB':>9}{'report MB':>10}{'ready ms':>10}{'redraw fps':>11}{'played fps':>11}"
          f"{'ready x':>9}{'redraw x':>9}{'played x':>9}")
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        browser = bu.launch(p)
        for n in (int(x) for x in a.levels.split(",")):
            reps = write_reports(Path(tmp), n, a.targets, a.frames)
            base = measure(browser, reps["static"], "static", False, a.repeat)
            m = measure(browser, reps["track"], "track", True, a.repeat)
            for label, r, ratio in ((f"static mesh {n} v (baseline)", base, False),
                                    (f"track {n} v, {a.targets} targets, {a.frames} fr", m, True)):
                print(f"{label:<34}{r['scene_mb']:>9.2f}{r['report_mb']:>10.2f}{r['ready_ms']:>10.0f}"
                      f"{r['redraw_fps']:>11.1f}{r['played_fps']:>11.1f}"
                      + (f"{r['ready_ms'] / base['ready_ms']:>9.2f}{r['redraw_fps'] / base['redraw_fps']:>9.2f}"
                         f"{r['played_fps'] / base['played_fps']:>9.2f}" if ratio else ""))
        for out in a.track:
            r = measure(browser, Path(out) / "qa" / "index.html", "track", True, a.repeat)
            print(f"{'report of ' + Path(out).name:<34}{r['scene_mb']:>9.2f}{r['report_mb']:>10.2f}"
                  f"{r['ready_ms']:>10.0f}{r['redraw_fps']:>11.1f}{r['played_fps']:>11.1f}")
        browser.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
