"""What the safety checks of issue 17 cost, each as a ratio to the work it sits beside.

1. ``femtools datasets check`` on Biwi walks every frame's depth runs
   (:func:`femtools.rgbd.manifest_checks.scan_depth_bin`) and reads its colour size
   (:func:`femtools.rgbd.images.image_size`), against the full decode
   (:func:`femtools.rgbd.biwi.read_depth_bin`), per 640x480 frame. Frames: ``synth-frames --biwi``
   of ``--build`` (the head alone has depth: a few hundred runs), and the same depths on a wall at
   1.3-1.7 m with 1 % single-pixel dropouts (a whole scene: thousands of runs).
2. The donor winding check on load (:func:`femtools.geometry.orientation.orient_outward`, as
   :func:`femtools.datasets.bfm2009.read_bfm2009` calls it) against the rest of the read, on the
   synthetic default donor (``femtools synth``'s default preset), written once to ``--work``.
3. The unreliable-fit checks of ``fit_frame`` (:func:`femtools.fitting.checks.depth_scale` before
   the fit, :func:`~femtools.fitting.checks.fit_warnings` after) against the whole
   :func:`femtools.fitting.fit.fit_frame` (default options) on ``synth-frames`` frames of
   ``--build`` at 160x120 (the small preset's) and 640x480.

Checks 2 and 3 are timed inside the real call: the check functions are wrapped by a timer where
the caller looks them up, so they run on the caller's own arguments. Figures: the median over
``--repeats`` runs (per frame: over frames x repeats); ratio = median check / median baseline.

    .venv/bin/python benchmarks/bench_checks.py --build out --blas-threads 1
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import _blas  # benchmarks/_blas.py, beside this script


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--build", type=Path, default=Path("out"), help="a finished femtools build (default: out)")
    p.add_argument("--work", type=Path, default=Path("/tmp/femtools_bench_checks"), help="frames and donor")
    p.add_argument("--frames", type=int, default=8, help="frames per case")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    _blas.add_option(p)
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
_blas.limit(ARGS)

import numpy as np  # noqa: E402

ROWS: list[tuple[str, str, float, str, float]] = []


def row(case: str, check: str, t_check: list, base: str, t_base: list) -> None:
    c, b = float(np.median(t_check)), float(np.median(t_base))
    ROWS.append((case, check, c, base, b))
    print(f"{case}: {check} {c * 1e3:.3f} ms, {base} {b * 1e3:.3f} ms, ratio {c / b:.4f}", flush=True)


class Timed:
    """Replace ``module.name`` by a wrapper adding each call's wall time to ``self.t``."""

    def __init__(self, module, *names):
        self.module, self.t, self.orig = module, 0.0, {n: getattr(module, n) for n in names}
        for n, f in self.orig.items():
            setattr(module, n, self._wrap(f))

    def _wrap(self, f):
        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                self.t += time.perf_counter() - t0
        return timed

    def take(self) -> float:
        t, self.t = self.t, 0.0
        return t

    def restore(self) -> None:
        for n, f in self.orig.items():
            setattr(self.module, n, f)


def synth_frames(a, scale: float):
    """One ``synth-frames --biwi`` sequence of independent frames (made once in ``--work``)."""
    from femtools.options import replace_flat
    from femtools.rgbd.synth_frames import SynthFramesOptions, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    out = a.work / f"frames_{a.frames}_{a.seed}_{scale}"
    if not (out / "synth_frames.json").is_file():
        o = SynthFramesOptions()
        for k, v in {"n_sequences": 1, "n_frames": a.frames, "motion": "independent", "seed": a.seed, "qa": False,
                     "scale": scale, "biwi": True}.items():
            o = replace_flat(o, k, v, where=k)
        synth_frames_stage(a.build, out, o)
    return out, read_synth_frames(out).sequences[0]


def n_runs(depth) -> int:
    full = np.isfinite(depth).ravel()
    return int(full[0]) + int((np.diff(full.astype(np.int8)) == 1).sum())


def bench_biwi(a) -> None:
    from femtools.rgbd.biwi import read_depth_bin, read_depth_bin_header, write_depth_bin
    from femtools.rgbd.images import image_size
    from femtools.rgbd.manifest_checks import scan_depth_bin

    seq, _ = synth_frames(a, 1.0)
    heads = sorted((seq / "biwi" / "01").glob("frame_*_depth.bin"))
    scene_dir = a.work / f"biwi_scene_{a.frames}_{a.seed}"
    scene_dir.mkdir(exist_ok=True)
    rng = np.random.default_rng(a.seed)
    scenes = []
    for p in heads:
        d = read_depth_bin(p)
        wall = np.broadcast_to(1500.0 + 200.0 * np.linspace(-1, 1, d.shape[1]), d.shape)
        d = np.where(np.isfinite(d), d, wall)
        d[rng.random(d.shape) < 0.01] = np.nan
        scenes.append(write_depth_bin(scene_dir / p.name, d))
    rgbs = [p.with_name(p.name.replace("depth.bin", "rgb.png")) for p in heads]
    for case, files in (("head only", heads), ("wall + 1 % dropouts", scenes)):
        size = read_depth_bin_header(files[0])
        runs = np.median([n_runs(read_depth_bin(p)) for p in files])
        ts, ti, tr = [], [], []
        for _ in range(a.repeats):
            for p, q in zip(files, rgbs):
                t0 = time.perf_counter()
                assert scan_depth_bin(p, size) is None
                t1 = time.perf_counter()
                image_size(q)
                t2 = time.perf_counter()
                read_depth_bin(p)
                t3 = time.perf_counter()
                ts.append(t1 - t0), ti.append(t2 - t1), tr.append(t3 - t2)
        name = f"1. Biwi frame {size[0]}x{size[1]}, {case} (~{runs:.0f} runs)"
        row(name, "scan_depth_bin", ts, "read_depth_bin", tr)
        row(name, "scan_depth_bin + image_size (the per-frame check)", np.add(ts, ti), "read_depth_bin", tr)


def bench_donor(a) -> None:
    import femtools.datasets.bfm2009 as bfm
    import femtools.geometry.orientation as orientation
    from femtools.synth.stage import build_donor, preset_options

    path = a.work / "donor_default" / "01_MorphableModel.mat"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        bfm.write_bfm2009(path, build_donor(preset_options("default"))[2])
    timer, measure = Timed(bfm, "orient_outward"), Timed(orientation, "face_orientation")
    bfm.read_bfm2009(path)  # warm-up (page cache, imports)
    timer.take(), measure.take()
    tc, tm, tb = [], [], []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        d = bfm.read_bfm2009(path)
        total = time.perf_counter() - t0
        tc.append(timer.take()), tm.append(measure.take())
        tb.append(total - tc[-1])
    name = f"2. donor read ({len(d.shape_mean)} vertices, {len(d.F)} faces, default synth donor)"
    row(name, "orient_outward", tc, "rest of read_bfm2009", tb)
    row(name, "of which face_orientation", tm, "rest of read_bfm2009", tb)


def bench_fit(a) -> None:
    import femtools.fitting.checks as checks
    from femtools.fitting.build import load_fit_build
    from femtools.fitting.fit import fit_frame

    b = load_fit_build(a.build)
    for scale in (0.25, 1.0):
        frames = list(synth_frames(a, scale)[1].frames())
        pre, post = Timed(checks, "depth_scale"), Timed(checks, "fit_warnings")
        fit_frame(b, frames[0])  # warm-up (imports, first ray-cast scene)
        pre.take(), post.take()
        tp, tw, tf, status = [], [], [], []
        for _ in range(a.repeats):
            for f in frames:
                t0 = time.perf_counter()
                r = fit_frame(b, f)
                tf.append(time.perf_counter() - t0)
                tp.append(pre.take()), tw.append(post.take())
                status.append(r.status)
        pre.restore(), post.restore()
        cam = frames[0].color_camera
        name = f"3. fit_frame {cam.width}x{cam.height} ({status.count('converged')}/{len(status)} converged)"
        row(name, "depth_scale", tp, "whole fit_frame", tf)
        row(name, "fit_warnings", tw, "whole fit_frame", tf)
        row(name, "both", np.add(tp, tw), "whole fit_frame", tf)


def main():
    a = ARGS
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    a.work.mkdir(parents=True, exist_ok=True)
    bench_biwi(a)
    bench_donor(a)
    bench_fit(a)
    print("\n| case | check | ms | baseline | ms | ratio |\n|---|---|---|---|---|---|")
    for case, check, c, base, b in ROWS:
        print(f"| {case} | {check} | {c * 1e3:.3g} | {base} | {b * 1e3:.4g} | {c / b:.3f} |")


if __name__ == "__main__":
    main()
