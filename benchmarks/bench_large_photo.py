"""A 12 MP photo against a 640-wide one of the same picture: what detection and the fit cost
beyond decoding (issue 19, "Large images").

The photo is scikit-image's astronaut padded to 4:3 (edge pixels repeated) and resized to
640x480 and to 4000x3000 (Pillow, bicubic), written as PNG. For each size it times, apart:

- ``decode``: reading the PNG into a colour-only Frame (float64 RGB, all-NaN depth);
- ``detect``: :func:`femtools.rgbd.detect.detect_missing`, the detection on the way of the fit
  stage (box searched on a copy at most ``search_width`` wide, 68 points placed at full
  resolution, the frame with its landmarks made; the predictor loaded beforehand, its load time
  printed once);
- ``downsample``: :func:`femtools.fitting.frame_pyramid.downsample_frame` to every image scale of
  the fit's schedule as fit_frame does it (the finest from the frame, the coarser ones from the
  finest), and each scale from the frame with the reshape it replaces (the baseline);
- ``fit``: :func:`femtools.fitting.fit.fit_frame` without its own image-pyramid time (which is
  ``downsample`` again), colour only (``use_depth`` off);
- ``stage``: the whole ``femtools fit`` on the photo file (reading, detection on the way, mesh,
  shaded render and report included), when ``--stage``.

and prints each as a ratio 12 MP / 640. Medians of ``--repeat`` runs; the repeats alternate the
sizes, and the median of each repeat's own ratio beyond decoding is printed too (robust to a load
that changes during the run).

Each repeat decodes the photo anew and runs detect, downsample and fit on that frame in turn, as
the stage does: a frame makes each block reduction of its 8-bit pixels once
(:meth:`femtools.rgbd.photos.ColorFrame.block_sums`), so a repeat on the same frame would time
none.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_large_photo.py --build out --repeat 3 --stage
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

SIZES = ((640, 480), (4000, 3000))


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--build", type=Path, default=Path("out"), help="a femtools build (default: out)")
    p.add_argument("--repeat", type=int, default=3, help="runs per measurement (median)")
    p.add_argument("--stage", action="store_true", help="also time the whole femtools fit stage")
    return p.parse_args()


def photos(work: Path) -> dict:
    """The astronaut padded to 4:3 and written at each of :data:`SIZES`: size -> PNG path."""
    import skimage.data
    from PIL import Image

    a = skimage.data.astronaut()
    pad = (a.shape[0] * 4 // 3 - a.shape[1]) // 2
    a = np.pad(a, ((0, 0), (pad, pad), (0, 0)), mode="edge")
    out = {}
    for w, h in SIZES:
        p = work / f"astronaut_{w}x{h}.png"
        Image.fromarray(a).resize((w, h), Image.BICUBIC).save(p)
        out[(w, h)] = p
    return out


def frame_of(path: Path):
    """The photo as ``femtools fit`` reads it (:func:`femtools.rgbd.photos.read_image`)."""
    from femtools.rgbd.photos import read_image

    return read_image(path)


def reshape_downsample(frame, k: int):
    """The baseline: the block reshape of the pyramid before issue 19 (colour and depth)."""
    def blocks(a):
        h, w = (a.shape[0] // k) * k, (a.shape[1] // k) * k
        a = a[:h, :w]
        return a.reshape(h // k, k, w // k, k, *a.shape[2:]).swapaxes(1, 2).reshape(h // k, w // k, k * k,
                                                                                     *a.shape[2:])
    rgb = np.clip(blocks(frame.rgb).mean(axis=2), 0, 1)
    b = blocks(frame.depth)
    valid = np.isfinite(b)
    n = valid.sum(axis=2)
    with np.errstate(invalid="ignore"):
        mean = np.where(valid, b, 0.0).sum(axis=2) / np.maximum(n, 1)
        span = np.where(valid, b, -np.inf).max(axis=2) - np.where(valid, b, np.inf).min(axis=2)
    return rgb, np.where((n * 2 >= k * k) & (span <= 20.0), mean, np.nan)


def median_time(fn, repeat: int) -> tuple[float, object]:
    ts, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), out


def run_once(b, path: Path) -> dict:
    """One repeat on ``path``: decode, detect, downsample and fit in turn (module docstring)."""
    from femtools.fitting.fit import FitOptions, fit_frame
    from femtools.fitting.frame_pyramid import downsample_frame
    from femtools.rgbd.detect import DetectOptions, detect_missing

    o = FitOptions(use_depth=False)
    t = {}

    def timed(key, fn):
        t0 = time.perf_counter()
        out = fn()
        t[key] = t.get(key, 0.0) + time.perf_counter() - t0
        return out

    frame = timed("decode", lambda: frame_of(path))
    d = timed("detect", lambda: detect_missing([frame], DetectOptions()))
    f = d.frames[0]
    scales = sorted({s for _, s in o.schedule(b, f.color_camera.width)})
    finest = max(scales)  # as fit_frame: the finest image from the frame, every coarser one from it
    top = timed("downsample", lambda: downsample_frame(f, finest))
    timed("downsample", lambda: [downsample_frame(top, s / finest) for s in scales if s < finest])
    r = fit_frame(b, f, o)
    t["fit"] = r.seconds - sum(lv.timings.get("pyramid", 0.0) for lv in r.levels)
    t["beyond"] = t["detect"] + t["downsample"] + t["fit"]
    return {"times": t, "frame": f, "scales": scales, "levels": [f"{lv.image_size[0]}x{lv.image_size[1]}" for lv in r.levels],
            "landmark_rms_px": r.landmark_rms_px, "face_px": d.found[f.index].width}


def measure(b, paths: dict, repeat: int, stage: bool, work: Path) -> dict:
    """Medians per size; the repeats alternate the sizes (and which goes first), so that a change
    of the machine's load falls on both."""
    from femtools.fitting.fit import FitOptions
    from femtools.fitting.frame_pyramid import block_factor

    runs = {size: [] for size in paths}
    for i in range(repeat):
        for size, p in sorted(paths.items(), reverse=bool(i % 2)):  # each size first in every other repeat
            runs[size].append(run_once(b, p))
    res = {}
    for size, rs in runs.items():
        last = rs[-1]
        out = {k: float(np.median([r["times"][k] for r in rs])) for k in last["times"]}
        out["downsample_reshape"], _ = median_time(
            lambda: [reshape_downsample(last["frame"], block_factor(s)) for s in last["scales"] if s < 1], repeat)
        out.update({k: last[k] for k in ("levels", "landmark_rms_px", "face_px")})
        res[size] = out
    small, large = (runs[s] for s in SIZES)
    res["paired"] = float(np.median([q["times"]["beyond"] / p["times"]["beyond"] for p, q in zip(small, large)]))
    if stage:
        from femtools.fitting.fit_stage import fit_stage

        ts = {size: [] for size in paths}
        for i in range(repeat):
            for size, p in paths.items():
                t = time.perf_counter()
                s = fit_stage(b, p, work / f"fit_{p.stem}_{i}", FitOptions())  # the photo, detected on the way
                ts[size].append(time.perf_counter() - t)
                res[size]["stage_steps"] = {k: v for k, v in s.seconds.items() if k != "total"}
        for size in paths:
            res[size]["stage"] = float(np.median(ts[size]))
    return res


def main():
    a = _args()
    from femtools.fitting.build import load_fit_build
    from femtools.rgbd.detect import _shared

    b = load_fit_build(a.build)
    t = time.perf_counter()
    _shared()
    print(f"detector load (once per process): {time.perf_counter() - t:.2f} s")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        res = measure(b, photos(work), a.repeat, a.stage, work)
    small, large = (res[s] for s in SIZES)
    keys = ["decode", "detect", "downsample", "downsample_reshape", "fit"] + (["stage"] if a.stage else [])
    print(f"{'s':<20}{'640x480':>10}{'4000x3000':>11}{'ratio':>8}")
    for k in keys:
        print(f"{k:<20}{small[k]:>10.3f}{large[k]:>11.3f}{large[k] / small[k]:>8.2f}")
    s0, s1 = small["beyond"], large["beyond"]
    print(f"{'beyond decoding':<20}{s0:>10.3f}{s1:>11.3f}{s1 / s0:>8.2f}   (detect + downsample + fit; "
          f"median of the repeats' own ratios {res['paired']:.2f})")
    for size in SIZES:
        r = res[size]
        print(f"{size[0]}x{size[1]}: levels {', '.join(r['levels'])}, landmark RMS {r['landmark_rms_px']:.2f} px "
              f"(own image), face box {r['face_px']:.0f} px" + (f", stage steps {r['stage_steps']}" if a.stage else ""))


if __name__ == "__main__":
    main()
