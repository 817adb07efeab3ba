"""Benchmark of the build-model stage at full FaceWarehouse size (150 x 47 x 11510 x 3).

Measures wall time and peak resident memory (``ru_maxrss`` of a fresh subprocess, so nothing
else inflates it) as a ratio to the float32 tensor; targets: <= 10 s and <= 2.5 x.

Input: a synthetic dataset directory (``--dataset``, e.g. written by ``femtools synth``), read
with the real reader; otherwise a seeded low-rank-plus-noise tensor of full size, generated
once into ``--cache`` (.npy) and loaded fully into memory by the worker before the clock
starts (the worker's RSS then includes the tensor once, as with the reader).

Baselines (each in its own subprocess): ``--baseline numpy`` runs a plain HOSVD with
``np.linalg.svd`` of the two unfoldings and the core by ``np.tensordot`` (float64);
``--baseline tensorly`` runs ``tensorly.decomposition.partial_tucker`` (slow; opt-in).

Run::

    .venv/bin/python benchmarks/bench_build_model.py                     # femtools only
    .venv/bin/python benchmarks/bench_build_model.py --baseline numpy    # plus the numpy baseline
    .venv/bin/python benchmarks/bench_build_model.py --dataset out/synth/FaceWarehouse
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FULL = (150, 47, 11510)


def make_tensor(path: Path, shape=FULL, seed: int = 0, rank=(30, 20), noise_mm: float = 0.1) -> Path:
    """Write a seeded ``(I, E, n, 3) float32`` low-rank-plus-noise tensor (mm) to ``path``."""
    I, E, n = shape
    rng = np.random.default_rng(seed)
    r1, r2 = rank
    base = (rng.normal(size=(n, 3)) * 50).astype(np.float32).ravel()
    core = rng.normal(size=(r1, r2, 3 * n)).astype(np.float32) * 2
    A = rng.normal(size=(I, r1)).astype(np.float32)
    B = rng.normal(size=(E, r2)).astype(np.float32)
    T = np.lib.format.open_memmap(path.with_suffix(".tmp.npy"), mode="w+", dtype=np.float32, shape=(I, E, n, 3))
    T3 = T.reshape(I, E, 3 * n)
    Y = (A @ core.reshape(r1, -1)).reshape(I, r2, 3 * n)
    for i in range(I):
        T3[i] = B @ Y[i] + base + rng.standard_normal((E, 3 * n), dtype=np.float32) * noise_mm
    T.flush()
    del T, T3
    os.replace(path.with_suffix(".tmp.npy"), path)
    return path


def _strip_faces(n: int) -> np.ndarray:
    i = np.arange(n - 2)
    return np.stack([i, i + 1, i + 2], axis=1).astype(np.int64)


def worker_femtools(args) -> dict:
    from femtools.model.stage import BuildModelOptions, build_from_tensor, build_model_stage, write_stage_output

    opts = BuildModelOptions(qa_vertices=args.qa_vertices, qa=not args.no_qa)
    out = Path(args.out)
    if args.dataset:
        t0 = time.perf_counter()
        r = build_model_stage(args.dataset, out, opts)
        wall = time.perf_counter() - t0
        return {"wall_s": wall, "seconds": r.seconds, "tensor_bytes": r.tensor_bytes,
                "recon_mean_mm": r.recon_mean_mm, **_load_times(out)}
    T = np.load(args.tensor)  # fully in memory: counted once in RSS, like the reader's tensor
    rss_loaded = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t0 = time.perf_counter()
    model, qa, seconds = build_from_tensor(T, opts, faces=_strip_faces(T.shape[2]))
    write_stage_output(out, model, qa, opts, None, seconds, t0=t0)
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "seconds": seconds, "tensor_bytes": T.nbytes, "rss_after_load": rss_loaded,
            "recon_mean_mm": None if qa is None else qa.chosen.mean_mm, **_load_times(out)}


def _load_times(out: Path) -> dict:
    """Wall time of load_bundle on the bundle just written (page cache warm)."""
    from femtools.model.bundle import load_bundle

    times = {}
    for label, kw in (("load_s", {}), ("load_mmap_s", {"mmap": True}), ("load_verify_s", {"verify": True})):
        t = time.perf_counter()
        m = load_bundle(out, **kw)
        m.synthesize(m.mu_alpha, m.mu_beta)  # touch the core
        times[label] = time.perf_counter() - t
    return times


def worker_numpy(args) -> dict:
    """Plain HOSVD: SVD of the mode-2 and mode-3 unfoldings, core by tensordot (float64)."""
    T = np.load(args.tensor)
    I, E, n, _ = T.shape
    t0 = time.perf_counter()
    T64 = T.astype(np.float64).reshape(I, E, 3 * n)
    U_id = np.linalg.svd(T64.reshape(I, -1), full_matrices=False)[0][:, :50]
    U_exp = np.linalg.svd(T64.transpose(1, 0, 2).reshape(E, -1), full_matrices=False)[0][:, :25]
    core = np.tensordot(np.tensordot(U_id.T, T64, axes=(1, 0)), U_exp, axes=(1, 0))  # (50, 3n, 25)
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "tensor_bytes": T.nbytes, "core_shape": list(core.shape)}


def worker_tensorly(args) -> dict:
    import tensorly as tl
    from tensorly.decomposition import partial_tucker

    T = np.load(args.tensor)
    I, E, n, _ = T.shape
    t0 = time.perf_counter()
    X = T.reshape(I, E, 3 * n)
    res = partial_tucker(tl.tensor(X), rank=[50, 25], modes=[0, 1], n_iter_max=1, init="svd")
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "tensor_bytes": T.nbytes, "result": type(res).__name__}


def run_worker(kind: str, args) -> dict:
    cmd = [sys.executable, __file__, "--worker", kind, "--tensor", str(args.tensor or ""), "--out", args.out,
           "--qa-vertices", str(args.qa_vertices)] + (["--no-qa"] if args.no_qa else [])
    if args.dataset:
        cmd += ["--dataset", args.dataset]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{kind} worker failed:\n{p.stderr}")
    res = json.loads(p.stdout.strip().splitlines()[-1])
    res["process_wall_s"] = time.perf_counter() - t0
    res["peak_rss_ratio"] = res["peak_rss_bytes"] / res["tensor_bytes"]
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", help="FaceWarehouse-layout dataset directory (else a generated tensor)")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "femtools_bench_tensor_seed0.npy"),
                    help="where the generated tensor is kept between runs")
    ap.add_argument("--baseline", action="append", choices=["numpy", "tensorly"], default=[],
                    help="also run a baseline (repeatable)")
    ap.add_argument("--qa-vertices", type=int, default=200, help="QA grid vertex sample (0: all)")
    ap.add_argument("--no-qa", action="store_true", help="build and write the bundle only (no QA report)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--tensor", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(Path(tempfile.gettempdir()) / "femtools_bench_model"))
    args = ap.parse_args()
    if args.worker:
        res = {"femtools": worker_femtools, "numpy": worker_numpy, "tensorly": worker_tensorly}[args.worker](args)
        res["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        print(json.dumps(res, default=float))
        return
    if not args.dataset:
        cache = Path(args.cache)
        if not cache.is_file():
            print(f"generating the full-size tensor {FULL} into {cache} ...", flush=True)
            make_tensor(cache)
        args.tensor = str(cache)
    elif args.baseline:
        raise SystemExit("baselines need the generated tensor (omit --dataset)")
    import numpy
    print(f"machine: {os.cpu_count()} cores, numpy {numpy.__version__}, python {sys.version.split()[0]}")
    rows = [("femtools", run_worker("femtools", args))]
    for b in args.baseline:
        rows.append((b, run_worker(b, args)))
    for name, r in rows:
        print(f"{name:9s} wall {r['wall_s']:7.2f} s   peak RSS {r['peak_rss_bytes'] / 2**30:6.2f} GiB "
              f"= {r['peak_rss_ratio']:.2f} x tensor ({r['tensor_bytes'] / 2**30:.2f} GiB)")
        if "seconds" in r:
            print("          steps: " + ", ".join(f"{k} {v:.2f}" for k, v in r["seconds"].items()))
        if "load_s" in r:
            print(f"          load_bundle: {r['load_s']:.3f} s, mmap {r['load_mmap_s']:.3f} s, "
                  f"verify {r['load_verify_s']:.3f} s (incl. one synthesis)")
        if r.get("recon_mean_mm") is not None:
            print(f"          training reconstruction at 50/25: mean {r['recon_mean_mm']:.4f} mm")
    ok = rows[0][1]["wall_s"] <= 10 and rows[0][1]["peak_rss_ratio"] <= 2.5
    print(f"targets (<= 10 s, <= 2.5 x): {'met' if ok else 'NOT met'}")
    for name, r in rows[1:]:
        print(f"{name} / femtools: time x {r['wall_s'] / rows[0][1]['wall_s']:.1f}, "
              f"memory x {r['peak_rss_ratio'] / rows[0][1]['peak_rss_ratio']:.1f}")


if __name__ == "__main__":
    main()
