"""Benchmark of a report's 3-D view in Chromium (issue 22): load to "ready", and redraws per second.

Usage::

    .venv/bin/python benchmarks/bench_viewer.py FIT/qa [--viewer fit] [--mesh mesh] [--frames 120] [--repeats 5]

FIT/qa is a report folder holding a viewer (a ``femtools fit`` output's ``qa/``). The browser is
Debian's Chromium driven by Playwright, headless, WebGL on the CPU (SwiftShader), as in the tests
(tests/browser_util.py). Each repeat opens a fresh page from ``file://``.

Measured, for the report and for a baseline page (the same vendored three.js drawing an empty
scene on a canvas of the same size, no femtools code, no data), as a ratio report / baseline:

- ``ready``: navigation start to ``data-femtools-viewer="ready"`` (ms, ``performance.now()`` in the
  page when a MutationObserver sees the attribute): parsing the scripts, decoding the arrays and
  the images, building the scene, the first draw;
- ``orbit``: a ``requestAnimationFrame`` loop of N frames, each turning the orbit camera by 1 degree
  and drawing it to the end (a one-pixel ``readPixels``): frames per second (rAF is paced by the
  display's 60 Hz, so this caps at about 60);
- ``draw``: N synchronous draws, each followed by a one-pixel ``readPixels`` that waits for the
  frame to finish: ms per frame and the frames per second that allows (no display pacing);
- ``deform``: N synchronous ``setPositions`` (every vertex moved, normals recomputed) + draw, as a
  slider that changes the shape does (the report only; the baseline has no mesh).

Medians over the repeats. The machine is shared: compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests import browser_util as bu  # noqa: E402

#: records when a viewer becomes ready (ms since navigation start)
READY_PROBE = """
new MutationObserver(function (ms) {
  ms.forEach(function (m) {
    if (m.attributeName === "data-femtools-viewer" && m.target.getAttribute("data-femtools-viewer") === "ready"
        && window.__readyAt === undefined) window.__readyAt = performance.now();
  });
}).observe(document, {attributes: true, subtree: true, attributeFilter: ["data-femtools-viewer"]});
"""

BASELINE_HTML = """<!DOCTYPE html><html><head><meta charset="utf-8"><title>baseline</title></head><body>
<div id="c" data-femtools-scene="baseline" style="width:{w}px"></div>
<script src="three.min.js"></script><script src="OrbitControls.js"></script>
<script>
(function () {{
  var c = document.getElementById("c"), scene = new THREE.Scene();
  var renderer = new THREE.WebGLRenderer({{antialias: true, preserveDrawingBuffer: true}});
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setSize({w}, {h});
  c.appendChild(renderer.domElement);
  var camera = new THREE.PerspectiveCamera(30, {w} / {h}, 1, 1000);
  camera.position.set(0, 0, 500);
  var controls = new THREE.OrbitControls(camera, renderer.domElement);
  window.femtoolsViewers = {{baseline: {{three: {{scene: scene, renderer: renderer, camera: camera, controls: controls}},
    render: function () {{ renderer.render(scene, camera); }}}}}};
  window.femtoolsViewers.baseline.render();
  c.setAttribute("data-triangles", "0");
  c.setAttribute("data-femtools-viewer", "ready");
}})();
</script></body></html>
"""

#: a requestAnimationFrame loop whose every frame is drawn to the end (the one-pixel readPixels waits
#: for it: without it, rAF runs ahead of a software rasteriser and counts frames never drawn)
ORBIT_JS = """([name, n]) => new Promise(function (done) {
  var v = window.femtoolsViewers[name], cam = v.three.camera, target = v.three.controls.target, i = 0, t0;
  var gl = v.three.renderer.getContext(), px = new Uint8Array(4), axis = cam.up.clone().normalize();
  gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);  // nothing queued before the clock starts
  function step(now) {
    if (i === 0) t0 = now;
    cam.position.sub(target).applyAxisAngle(axis, Math.PI / 180).add(target);
    cam.lookAt(target);
    v.render();
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
    if (++i <= n) requestAnimationFrame(step); else done(n / ((now - t0) / 1000));
  }
  requestAnimationFrame(step);
})"""

DRAW_JS = """([name, n, mesh]) => {
  var v = window.femtoolsViewers[name], gl = v.three.renderer.getContext(), px = new Uint8Array(4);
  var base = mesh ? Float32Array.from(v.positions(mesh)) : null, moved = base ? new Float32Array(base.length) : null;
  gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);  // nothing queued before the clock starts
  var t0 = performance.now();
  for (var i = 0; i < n; i++) {
    if (base) {
      var s = 1 + 0.01 * Math.sin(i);
      for (var j = 0; j < base.length; j++) moved[j] = base[j] * s;
      v.setPositions(mesh, moved);
    }
    v.render();
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
  }
  if (base) v.setPositions(mesh, base);
  return (performance.now() - t0) / n;
}"""


def measure(browser, index: Path, name: str, mesh: str | None, frames: int) -> dict:
    page = browser.new_page(viewport={"width": 1000, "height": 900})
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.add_init_script(READY_PROBE)
    page.goto(index.resolve().as_uri())
    bu.wait_ready(page, name)
    out = {"ready_ms": page.evaluate("window.__readyAt"),
           "orbit_fps": page.evaluate(ORBIT_JS, [name, frames]),
           "draw_ms": page.evaluate(DRAW_JS, [name, frames, None])}
    if mesh:
        out["deform_ms"] = page.evaluate(DRAW_JS, [name, frames, mesh])
    size = page.eval_on_selector(f"{bu.container(name)} canvas", "c => [c.clientWidth, c.clientHeight]")
    page.close()
    if errors:
        raise SystemExit(f"bench_viewer: console errors on {index}: {errors}")
    return out | {"canvas": size}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path, help="a report folder (or its index.html) with a viewer")
    ap.add_argument("--viewer", default="fit", help="the viewer's name (data-femtools-scene)")
    ap.add_argument("--mesh", default="mesh", help="the mesh that 'deform' moves")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    index = args.report / "index.html" if args.report.is_dir() else args.report
    reason = bu.browser_missing()
    if reason:
        raise SystemExit(f"bench_viewer: {reason}")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p, tempfile.TemporaryDirectory() as tmp:
        browser = bu.launch(p)
        version = browser.version
        first = measure(browser, index, args.viewer, args.mesh, 5)  # warm-up, and the canvas size
        w, h = first["canvas"]
        base = Path(tmp)
        for f in ("three.min.js", "OrbitControls.js"):
            (base / f).write_bytes((index.parent / "viewer" / f).read_bytes())
        (base / "index.html").write_text(BASELINE_HTML.format(w=w, h=h))
        runs = {"report": [], "baseline": []}
        for _ in range(args.repeats):  # alternating, so the machine's load falls on both alike
            runs["report"].append(measure(browser, index, args.viewer, args.mesh, args.frames))
            runs["baseline"].append(measure(browser, base / "index.html", "baseline", None, args.frames))
        browser.close()
    size_mb = sum(f.stat().st_size for f in index.parent.rglob("*") if f.is_file()) / 1e6
    med = {k: {m: statistics.median(r[m] for r in v) for m in v[0] if m != "canvas"} for k, v in runs.items()}
    print(f"bench_viewer: {index} ({size_mb:.2f} MB report folder), canvas {w}x{h} CSS px, Chromium {version}, "
          f"{platform.machine()}, {args.repeats} repeats x {args.frames} frames, medians")
    print("| | report | baseline (empty three.js scene) | report / baseline |")
    print("|---|---|---|---|")
    r, b = med["report"], med["baseline"]
    print(f"| load to ready (ms) | {r['ready_ms']:.0f} | {b['ready_ms']:.0f} | {r['ready_ms'] / b['ready_ms']:.2f} |")
    print(f"| orbit, rAF loop (frames/s) | {r['orbit_fps']:.1f} | {b['orbit_fps']:.1f} | {r['orbit_fps'] / b['orbit_fps']:.2f} |")
    print(f"| draw + readPixels (ms/frame) | {r['draw_ms']:.2f} | {b['draw_ms']:.2f} | {r['draw_ms'] / b['draw_ms']:.2f} |")
    print(f"| draw: frames/s it allows | {1000 / r['draw_ms']:.0f} | {1000 / b['draw_ms']:.0f} | "
          f"{b['draw_ms'] / r['draw_ms']:.2f} |")
    print(f"| setPositions + draw (ms/frame) | {r['deform_ms']:.2f} | - | - |")
    print(f"| setPositions + draw: frames/s | {1000 / r['deform_ms']:.0f} | - | - |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
