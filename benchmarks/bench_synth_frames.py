"""Benchmark of ``femtools synth-frames`` (issue 8, section 4): frames per second at 640x480.

Usage: ``.venv/bin/python benchmarks/bench_synth_frames.py [BUILD] [--frames N]``; BUILD is a
finished ``femtools build`` folder (default ``out``; make one with ``femtools build /tmp/sfbuild``).

Prints, for the full model (and the 8K level) at 640x480 and the full model at 320x240:

- ``synth``: :meth:`FrameSynthesizer.render` in memory per frame (colour render, depth cast in the
  depth camera, sensor model, visibility, silhouette rule, Frame), median ms and frames/s;
- ``(best)``: the fastest frame, a guide on a shared machine;
- ``write``: the 8-bit colour PNG and the 16-bit depth PNG of one frame (what the folder format
  adds per frame);

then the whole stage (one smooth sequence of N frames, default options, no QA figures):
frames per second of its ``render`` step (synthesis and writing, truth included), and the
total wall time.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def _synth_ms(build: Path, n: int, *, scale: float, level: int) -> tuple[float, float, dict]:
    from femtools.rgbd.synth_frames import FrameSynthesizer, preset_options, read_build, sequence_parameters
    from femtools.rgbd.synth_frames_sample import streams

    o = preset_options("default", n_sequences=1, n_frames=n + 1, scale=scale, level=level)
    inp = read_build(build, level)
    s = FrameSynthesizer(inp, o)
    rngs = streams(0, 1)[0]
    P = sequence_parameters(inp.model, inp.albedo.n_components, o, rngs, s.color_camera, s.centre_model)
    V = inp.model.synthesize(np.stack([p["alpha"] for p in P]), np.stack([p["beta"] for p in P]))
    out = s.render(V[0], P[0], rngs, index=0, timestamp=0.0)  # warm-up (first BVH, caches)
    times = []
    for i in range(1, n + 1):
        t0 = time.perf_counter()
        out = s.render(V[i], P[i], rngs, index=i, timestamp=0.0)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3), float(np.min(times) * 1e3), {"frame": out["frame"], "n": inp.n_render}


def _write_ms(frame, repeats: int = 5) -> tuple[float, float]:
    from femtools.rgbd.images import write_color, write_depth_png

    with tempfile.TemporaryDirectory() as d:
        tc, td = [], []
        for i in range(repeats):
            t0 = time.perf_counter()
            write_color(Path(d) / f"{i}.png", frame.rgb)
            tc.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            write_depth_png(Path(d) / f"d{i}.png", frame.depth)
            td.append(time.perf_counter() - t0)
    return float(np.median(tc) * 1e3), float(np.median(td) * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("build", nargs="?", default="out")
    ap.add_argument("--frames", type=int, default=20)
    args = ap.parse_args()
    build = Path(args.build)
    print(f"synth-frames benchmark on {build} ({os.cpu_count()} cores), {args.frames} frames each")
    from femtools.rgbd.synth_frames import read_build

    levels = read_build(build).pyramid_levels
    cases = [("full", 0, 1.0)] + ([("8K", 8000, 1.0)] if 8000 in levels else []) + [("full", 0, 0.5)]
    frame = None
    for name, level, scale in cases:
        med, best, info = _synth_ms(build, args.frames, scale=scale, level=level)
        w, h = int(round(640 * scale)), int(round(480 * scale))
        print(f"  synth {name:>4} ({info['n']} vertices) @ {w}x{h}: {med:6.1f} ms/frame = {1e3 / med:5.1f} frames/s "
              f"(best {best:.1f} ms)")
        if frame is None:
            frame = info["frame"]
    wc, wd = _write_ms(frame)
    print(f"  write 640x480: colour PNG {wc:.1f} ms, depth PNG {wd:.1f} ms")
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        r = synth_frames_stage(build, Path(d) / "f", preset_options("default", n_sequences=1, n_frames=args.frames,
                                                                    qa=False))
        total = time.perf_counter() - t0
    print(f"  stage 640x480, 1 sequence of {args.frames} frames: {r.frames_per_second:.2f} frames/s in its render "
          f"step (synthesis + files + truth), {total:.1f} s in all")


if __name__ == "__main__":
    main()
