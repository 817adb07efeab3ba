"""Time to a result: one ``femtools fit BUILD FRAME OUT`` command, wall clock, start-up and report
included (issue 19), at two revisions in one run, and whether their outputs are the same.

Usage::

    .venv/bin/python benchmarks/bench_fit_wall.py --build DIR --frame FR/seq_000 [--before TREE]
        [--after TREE] [--repeats 5] [--blas-threads 1] WORK_DIR

``--before`` / ``--after`` are source trees (``git worktree add --detach TREE REV``; ``--after``
defaults to the tree this script sits in; without ``--before`` only ``--after`` runs). Each
command runs as a fresh process with the tree as cwd and on ``PYTHONPATH`` (its ``cli/`` linked as
``femtools_cli`` in ``WORK_DIR``), so it imports that tree's femtools over the editable install;
the first run of each tree prints which ``femtools`` it imported. The revisions alternate run by
run (before-after, after-before, ...), so that the shared machine's load hits both alike.

Both trees' ``femtools`` and ``cli`` are byte-compiled first (``compileall``), as an installed
package is: with ``PYTHONDONTWRITEBYTECODE`` set (as in this sandbox) a checkout would otherwise
compile its 100-odd modules in every run. ``--no-compile`` leaves them as they are.

The split is what the fit stage records in ``fit.json`` ``seconds_stage`` (the steps of
:func:`femtools.fitting.fit_stage.fit_stage`: ``load`` the build, ``read`` the frame, ``detect``
the landmarks (absent: none to detect here), ``fit``, ``mesh``, ``report``; a revision without a
separate ``load`` counts it in ``read``), and ``start-up and exit``: the wall time minus the
steps (interpreter, imports before the stage, the record written after the report, teardown).
Figures are medians over the repeats; ``after / before`` is the ratio of the medians. The
process's CPU time (user + system, its children's included) is given beside the wall time: on a
loaded machine the wall time waits for a core, the CPU time much less.

The floor, for the tree after: ``interpreter alone`` (``python -c pass``) and ``imports alone``, a
process that imports every module the fit's process had loaded when it exited (``sys.modules`` in
load order) except femtools' own, and exits: numpy, scipy.sparse, open3d, Pillow, click and the
standard library, what no change inside femtools can make cheaper short of not using those
libraries.

The last row: ``fit_frame`` alone in one process, after its first fit (the one-frame fit of
BENCHMARKS.md's "fit" section, whose figure must not move), the median over processes and fits.

Same outputs: the last run's ``fit.json`` of each revision compared number by number (timings
left out), ``parameters.npz`` array by array and the mesh files byte by byte (a PNG whose bytes
differ, by its pixels: the zlib level changes the bytes only); the report's figures may differ.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import _blas  # benchmarks/_blas.py, beside this script

HERE = Path(__file__).resolve()
STEPS = ("load", "read", "detect", "fit", "mesh", "report")
#: fit.json fields that are timings (left out of the comparison, with every ``*_ms`` and ``*_s``)
TIMING_KEYS = {"seconds", "seconds_stage", "timings", "timings_s"}
MESH_FILES = ("fit.obj", "fit.mtl", "fit.png", "fit.ply", "shaded.png")
RUN = "import sys; from femtools_cli.main import main; sys.exit(main())"
WHICH = "import femtools, femtools_cli; print(femtools.__file__, femtools_cli.__file__)"
#: the fit, recording the modules its process had loaded at exit (in load order) into argv[1]
RUN_MODULES = """import atexit, json, sys
path = sys.argv.pop(1)
atexit.register(lambda: open(path, "w").write(json.dumps(list(sys.modules))))
from femtools_cli.main import main
sys.exit(main())
"""
#: import those modules but femtools' own, then exit
IMPORTS = """import importlib, json, sys
for name in json.load(open(sys.argv[1])):
    if name.split(".")[0] in ("femtools", "femtools_cli", "__main__") or name in sys.modules:
        continue
    try:
        importlib.import_module(name)
    except Exception:  # a module that cannot be imported on its own (a shim, a platform stub)
        pass
"""
#: the one-frame fit alone, in one process: the first fit, then warm ones (BENCHMARKS.md "fit" section)
WARM = """import json, sys, time
from femtools.fitting.build import load_fit_build
from femtools.fitting.fit import FitOptions, fit_frame
from femtools.rgbd.open import open_frame
b, f = load_fit_build(sys.argv[1]), open_frame(sys.argv[2])
ts = []
for _ in range(int(sys.argv[3])):
    t = time.perf_counter(); fit_frame(b, f, FitOptions()); ts.append(time.perf_counter() - t)
print(json.dumps(ts))
"""


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("work", type=Path, help="working folder (outputs, links)")
    p.add_argument("--build", type=Path, required=True, help="a finished full-size femtools build")
    p.add_argument("--frame", type=Path, required=True, help="a 640x480 frame source (a synth-frames sequence folder)")
    p.add_argument("--before", type=Path, default=None, help="source tree of the revision before")
    p.add_argument("--after", type=Path, default=HERE.parents[1], help="source tree after (default: this one)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--no-compile", action="store_true", help="do not byte-compile the trees first")
    p.add_argument("--fit-arg", dest="fit_args", action="append", default=[],
                   help="an extra femtools fit argument for every run, repeatable "
                        "(--fit-arg=--set --fit-arg=texture_enabled=false)")
    p.add_argument("--warm-fits", type=int, default=4, help="fits per process of the in-process fit timing (0: none)")
    _blas.add_option(p)
    return p.parse_args()


def _env(tree: Path, work: Path, name: str) -> dict:
    links = work / f"links_{name}"
    links.mkdir(parents=True, exist_ok=True)
    link = links / "femtools_cli"
    if not link.is_symlink():
        link.symlink_to(tree / "cli")
    env = dict(os.environ, PYTHONPATH=f"{tree}{os.pathsep}{links}")
    env.pop("PYTHONSTARTUP", None)
    return env


def _run_once(tree: Path, env: dict, args, out: Path) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-c", RUN, "fit", str(args.build.resolve()), str(args.frame.resolve()), str(out),
           *args.fit_args]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode not in (0, 5):
        raise SystemExit(f"{tree}: femtools fit exited {p.returncode}:\n{p.stderr}")
    st = json.loads((out / "fit.json").read_text())["seconds_stage"]
    row = {k: float(st.get(k, 0.0)) for k in STEPS}
    steps = sum(row.values())
    row["start-up and exit"] = wall - steps
    row["total"] = wall
    row["total CPU (user + sys)"] = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return row


def _median(xs):
    xs = sorted(xs)
    n = len(xs)
    return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])


def _strip(x):
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in TIMING_KEYS and not k.endswith(("_ms", "_s"))}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def _diff(a, b, where="") -> list[str]:
    """Where two JSON values differ (numbers by their difference)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{where}.{k}: only in one" for k in set(a) ^ set(b)]
        for k in sorted(set(a) & set(b)):
            out += _diff(a[k], b[k], f"{where}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: lengths {len(a)} and {len(b)}"]
        return [d for i, (u, v) in enumerate(zip(a, b)) for d in _diff(u, v, f"{where}[{i}]")]
    if a != b:
        if isinstance(a, (int, float)) and isinstance(b, (int, float)):
            return [f"{where}: {a!r} vs {b!r} (diff {b - a:.3g})"]
        if where.endswith("build_dir") or where.endswith("source"):
            return []
        return [f"{where}: {a!r} vs {b!r}"]
    return []


def _compare(a: Path, b: Path) -> list[str]:
    import numpy as np

    lines = []
    d = _diff(_strip(json.loads((a / "fit.json").read_text())), _strip(json.loads((b / "fit.json").read_text())))
    lines.append("fit.json (timings left out): " + ("identical" if not d else f"{len(d)} differences, e.g. {d[:3]}"))
    pa, pb = np.load(a / "parameters.npz"), np.load(b / "parameters.npz")
    same = set(pa.files) == set(pb.files) and all(np.array_equal(pa[k], pb[k]) for k in pa.files)
    lines.append("parameters.npz: " + ("bit-identical" if same else "differs: " + ", ".join(
        f"{k} max |diff| {np.abs(pa[k] - pb[k]).max():.3g}" for k in pa.files if k in pb.files)))
    for name in MESH_FILES:
        if (a / name).exists() or (b / name).exists():
            ok = (a / name).exists() and (b / name).exists() and (a / name).read_bytes() == (b / name).read_bytes()
            if not ok and name.endswith(".png") and (a / name).exists() and (b / name).exists():
                lines.append(f"{name}: bytes differ, pixels {'identical' if _same_pixels(a / name, b / name) else 'differ'}")
                continue
            lines.append(f"{name}: {'byte-identical' if ok else 'differs'}")
    return lines


def _same_pixels(a: Path, b: Path) -> bool:
    """Whether two PNGs decode to the same pixels (their zlib levels may differ)."""
    import numpy as np
    from PIL import Image

    with Image.open(a) as ia, Image.open(b) as ib:
        pa, pb = np.asarray(ia), np.asarray(ib)
    return pa.shape == pb.shape and np.array_equal(pa, pb)


def _floor(tree: Path, env: dict, args, work: Path) -> None:
    """Print the rows ``interpreter alone`` and ``imports alone`` (the module docstring) for ``tree``."""
    mods, out = work / "modules.json", work / "out_modules"
    shutil.rmtree(out, ignore_errors=True)
    subprocess.run([sys.executable, "-c", RUN_MODULES, str(mods), "fit", str(args.build.resolve()),
                    str(args.frame.resolve()), str(out), *args.fit_args], cwd=tree, env=env, capture_output=True, check=False)
    names = json.loads(mods.read_text())
    own = sum(n.split(".")[0] in ("femtools", "femtools_cli") for n in names)
    rows = {}
    for label, cmd in (("interpreter alone (python -c pass)", ["-c", "pass"]),
                       (f"imports alone ({len(names) - own} modules a fit ends with, femtools' {own} left out)",
                        ["-c", IMPORTS, str(mods)])):
        ts, cpu = [], []
        for _ in range(args.repeats):
            r0, t = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
            subprocess.run([sys.executable, *cmd], cwd=tree, env=env, check=True)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            ts.append(time.perf_counter() - t)
            cpu.append((r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime))
        rows[label] = (_median(ts), _median(cpu))
    for label, (t, c) in rows.items():
        print(f"| {label}, after: wall / CPU | {t:.3f} / {c:.3f} |")


def main():
    args = _args()
    _blas.limit(args)
    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    trees = {"after": args.after.resolve()}
    if args.before is not None:
        trees = {"before": args.before.resolve(), **trees}
    envs = {name: _env(tree, work, name) for name, tree in trees.items()}
    if not args.no_compile:
        for tree in trees.values():
            subprocess.run([sys.executable, "-m", "compileall", "-q", str(tree / "femtools"), str(tree / "cli")],
                           check=True, stdout=subprocess.DEVNULL)
    for name, tree in trees.items():
        which = subprocess.run([sys.executable, "-c", WHICH], cwd=tree, env=envs[name], capture_output=True,
                               text=True).stdout.strip()
        print(f"{name}: {tree} imports {which}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"load average at start {os.getloadavg()[0]:.2f}; BLAS threads {os.environ.get('OPENBLAS_NUM_THREADS')}; "
          f"{'source only' if args.no_compile else 'byte-compiled'}")
    rows = {name: [] for name in trees}
    names = list(trees)
    for k in range(args.repeats):
        for name in (names if k % 2 == 0 else names[::-1]):
            rows[name].append(_run_once(trees[name], envs[name], args, work / f"out_{name}"))
    cols = [*STEPS, "start-up and exit", "total", "total CPU (user + sys)"]
    med = {name: {c: _median([r[c] for r in rs]) for c in cols} for name, rs in rows.items()}
    head = "| s (median of %d) | " % args.repeats + " | ".join(names) + (" | after / before |" if len(names) > 1 else " |")
    print()
    print(head)
    print("|---" * (len(names) + 1 + (len(names) > 1)) + "|")
    for c in cols:
        cells = [f"{med[n][c]:.3f}" for n in names]
        if len(names) > 1:
            b, a = med["before"][c], med["after"][c]
            cells.append(f"{a / b:.2f}" if b > 0.0005 else "-")
        print(f"| {c} | " + " | ".join(cells) + " |")
    if args.warm_fits > 1:
        warm = {n: [] for n in names}
        for k in range(args.repeats):
            for name in (names if k % 2 == 0 else names[::-1]):
                out = subprocess.run([sys.executable, "-c", WARM, str(args.build.resolve()), str(args.frame.resolve()),
                                      str(args.warm_fits)], cwd=trees[name], env=envs[name], capture_output=True,
                                     text=True, check=True).stdout
                warm[name] += json.loads(out)[1:]
        cells = [f"{_median(warm[n]):.3f}" for n in names]
        if len(names) > 1:
            cells.append(f"{_median(warm['after']) / _median(warm['before']):.2f}")
        print(f"| fit_frame in a warm process ({args.warm_fits - 1} per process) | " + " | ".join(cells) + " |")
    _floor(trees["after"], envs["after"], args, work)
    print("\ntotals per run: " + "; ".join(f"{n}: " + ", ".join(f"{r['total']:.2f}" for r in rows[n]) for n in names))
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    if len(names) > 1:
        print("\nsame outputs (last run of each):")
        for line in _compare(work / "out_before", work / "out_after"):
            print("  " + line)


if __name__ == "__main__":
    main()
