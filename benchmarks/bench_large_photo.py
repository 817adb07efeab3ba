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

Each repeat decodes the photo anew and runs detect, downsample and fit on that frame in turn, as
the stage does: a frame makes each block reduction of its 8-bit pixels once
(:meth:`femtools.rgbd.photos.ColorFrame.block_sums`), so a repeat on the same frame would time
none.
- ``stage``: the whole ``femtools fit`` on the photo file (reading, detection on the way, mesh,
  shaded render and report included), when ``--stage``.

and prints each as a ratio 12 MP / 640. Medians of ``--repeat`` runs.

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


def measure(b, path: Path, repeat: int, stage: bool, work: Path) -> dict:
    from femtools.fitting.fit import FitOptions, fit_frame
    from femtools.fitting.frame_pyramid import block_factor, downsample_frame
    from femtools.rgbd.detect import DetectOptions, detect_missing

    o = FitOptions(use_depth=False)
    ts = {k: [] for k in ("decode", "detect", "downsample", "fit")}

    def timed(key, fn):
        t = time.perf_counter()
        out = fn()
        ts[key].append(time.perf_counter() - t)
        return out

    for _ in range(repeat):
        frame = timed("decode", lambda: frame_of(path))
        d = timed("detect", lambda: detect_missing([frame], DetectOptions()))
        f = d.frames[0]
        scales = sorted({s for _, s in o.schedule(b, f.color_camera.width)})
        finest = max(scales)  # as fit_frame: the finest image from the frame, every coarser one from it
        top = timed("downsample", lambda: downsample_frame(f, finest))
        timed("downsample", lambda: [downsample_frame(top, s / finest) for s in scales if s < finest])
        r = fit_frame(b, f, o)
        ts["fit"].append(r.seconds - sum(lv.timings.get("pyramid", 0.0) for lv in r.levels))
    down = np.array(ts.pop("downsample")).reshape(repeat, 2).sum(axis=1)
    t_base, _ = median_time(lambda: [reshape_downsample(f, block_factor(s)) for s in scales if s < 1], repeat)
    found = d.found[f.index]
    out = {k: float(np.median(v)) for k, v in ts.items()}
    out.update(downsample=float(np.median(down)), downsample_reshape=t_base,
               levels=[f"{lv.image_size[0]}x{lv.image_size[1]}" for lv in r.levels],
               landmark_rms_px=r.landmark_rms_px, face_px=found.width)
    if stage:
        from femtools.fitting.fit_stage import fit_stage

        ts = []
        for i in range(repeat):
            t = time.perf_counter()
            s = fit_stage(b, path, work / f"fit_{path.stem}_{i}", FitOptions())  # the photo, detected on the way
            ts.append(time.perf_counter() - t)
        out["stage"] = float(np.median(ts))
        out["stage_steps"] = {k: v for k, v in s.seconds.items() if k != "total"}
    return out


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
        paths = photos(work)
        res = {size: measure(b, p, a.repeat, a.stage, work) for size, p in paths.items()}
    small, large = (res[s] for s in SIZES)
    keys = ["decode", "detect", "downsample", "downsample_reshape", "fit"] + (["stage"] if a.stage else [])
    print(f"{'s':<20}{'640x480':>10}{'4000x3000':>11}{'ratio':>8}")
    for k in keys:
        print(f"{k:<20}{small[k]:>10.3f}{large[k]:>11.3f}{large[k] / small[k]:>8.2f}")
    beyond = [k for k in ("detect", "downsample", "fit")]
    s0, s1 = sum(small[k] for k in beyond), sum(large[k] for k in beyond)
    print(f"{'beyond decoding':<20}{s0:>10.3f}{s1:>11.3f}{s1 / s0:>8.2f}   (detect + downsample + fit)")
    for size in SIZES:
        r = res[size]
        print(f"{size[0]}x{size[1]}: levels {', '.join(r['levels'])}, landmark RMS {r['landmark_rms_px']:.2f} px "
              f"(own image), face box {r['face_px']:.0f} px" + (f", stage steps {r['stage_steps']}" if a.stage else ""))


if __name__ == "__main__":
    main()
