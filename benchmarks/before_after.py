"""Every fit, track and batch benchmark of BENCHMARKS.md at two revisions, in one run (issue 18).

Usage::

    .venv/bin/python benchmarks/before_after.py [--before 6ade278] [--after REV] [--only NAME,...]
        [--quick] [--repeats 1] [--build DIR] [--keep] OUT_DIR

``--after`` defaults to the working tree this script sits in (HEAD plus its uncommitted and
untracked files). Each revision is checked out into a detached git worktree under
``OUT_DIR/trees`` (removed at the end unless ``--keep``); the user's tree is only read. Every
process runs with the revision's worktree as cwd and ``PYTHONPATH`` (its ``cli/`` as
``femtools_cli`` through a small folder of links), so it imports that revision's femtools over
the editable install: each run records which ``femtools`` every Python process of it imported
(a ``sitecustomize`` beside the links) and the script stops when one is not the revision's own.

The data are made once, by the before revision, in ``OUT_DIR/data``: the default build (the
small preset with ``--quick``), the small build of ``bench_checks``, the ICT build and every frame
set a benchmark accepts or caches, at one path for both revisions (the ICT build resumes there:
its stage keys hold paths). The report lists the data files each benchmark's runs wrote, so a
revision that rebuilds or re-renders them shows. Frames a benchmark renders in a temporary folder
of its own (stage 1, landmarks, appearance, track, batch) cannot be shared: the fingerprint job
renders synth-frames at each revision and compares them, array by array.

Each benchmark runs once per revision and repeat, both revisions back to back, the order
alternating (before-after, after-before, ...), so that the shared machine's load hits both alike.
Its printed figures are parsed (tables and ``name value unit`` text) and compared: values equal
as printed or their difference; times (ms, s, fps, ratios of times) as after/before.

The fingerprint job runs at each revision the public API on frames of ``OUT_DIR/data``:
``load_fit_build``, ``fit_frame`` (default options and ``use_depth=False``), ``track`` (identity
``first`` and ``keyframes``), one ``femtools batch`` (process pool, 2 workers; every ``.npz`` it
writes) and ``synth_frames_stage``; every result array goes to an ``.npz`` and is reported as
bit-identical or by its largest absolute and relative difference.

Output: ``OUT_DIR/before_after.md`` (one table per benchmark and the fingerprint's),
``OUT_DIR/figures/NAME.md`` (every figure), ``OUT_DIR/fingerprint.md`` (every array),
``OUT_DIR/runs/NAME/*`` (each run's command, output and imports). BLAS runs single-threaded
(``--blas-threads``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve()
sys.path.insert(0, str(HERE.parent))
import before_after_compare as cmp  # noqa: E402  (beside this script)

BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
BEFORE = "6ade278"  # main before issue 18 started
SITECUSTOMIZE = '''"""before_after.py: record which femtools this process imports (written by the script)."""
import atexit, importlib.util, os, sys


def _write(tag, names):
    log = os.environ.get("BEFORE_AFTER_IMPORTS")
    rows = []
    for name in names:
        mod = sys.modules.get(name)
        path = getattr(mod, "__file__", None) if mod else None
        if path is None and tag == "start":
            spec = importlib.util.find_spec(name)
            path = spec.origin if spec else None
        if path:
            rows.append(f"{tag}\\t{os.getpid()}\\t{name}\\t{os.path.realpath(path)}\\n")
    if log and rows:
        with open(log, "a") as f:
            f.write("".join(rows))


_write("start", ("femtools", "femtools_cli"))
atexit.register(_write, "exit", ("femtools", "femtools_cli"))
'''


# ------------------------------------------------------------------------------------------ benchmarks
@dataclass(frozen=True)
class Bench:
    """One benchmark of BENCHMARKS.md: its script, arguments (templates over ``full`` / ``quick``
    and the paths ``build``, ``small``, ``work``), the cache folder ``work`` (a data subfolder made
    by ``prep``, run by the before revision), what it needs and how to read its output."""

    name: str
    script: str
    args: tuple
    full: dict = field(default_factory=dict)
    quick: dict = field(default_factory=dict)
    work: str = ""
    prep: str = ""
    needs: str = ""
    keep: str = ""  # regex: only the output lines that match are compared
    time_columns: tuple = ()  # columns that are times without a unit in their name
    time_context: str = ""  # regex on a text figure's context that makes it a time


BENCHES = (
    Bench("appearance", "bench_fit_appearance.py", ("{build}", "--repeats", "{repeats}", "{sweep}"),
          dict(repeats=7, sweep="--sweep"), dict(repeats=1, sweep=""),
          time_columns=("samples", "light", "albedo", "alternation", "alternation (2)")),
    Bench("stage1", "bench_fit_stage1.py", ("--build", "{build}", "--frames", "{frames}", "--repeat", "{repeat}",
                                            "--scales", "{scales}"),
          dict(frames=4, repeat=3, scales="0.25,1.0"), dict(frames=1, repeat=1, scales="0.25")),
    Bench("landmarks", "bench_fit_landmarks.py", ("--build", "{build}", "--frames", "{frames}", "--repeat",
                                                  "{repeat}", "--tables", "{tables}"),
          dict(frames=4, repeat=30, tables="1,2,3,4"), dict(frames=1, repeat=2, tables="1,3")),
    Bench("eos", "bench_fit_eos.py", ("--build", "{build}", "--frames", "{work}/frames", "--n-frames", "{n}",
                                      "--repeat", "{repeat}"),
          dict(n=8, repeat=3), dict(n=2, repeat=1), work="eos", needs="eos",
          prep="from femtools.rgbd.synth_frames import preset_options, synth_frames_stage\n"
               "synth_frames_stage(P({build!r}), P({work!r}) / 'frames', preset_options('default', n_sequences=1, "
               "n_frames={n}, seed=2, motion='independent', qa=False))"),
    Bench("photometric", "bench_fit_photometric.py", ("--build", "{build}", "--frames", "{work}/frames", "--n", "{n}",
                                                      "{sweep}"),
          dict(n=4, sweep="--sweep"), dict(n=1, sweep=""), work="photometric",
          prep="cli synth-frames {build} {work}/frames --n-sequences 1 --n-frames {n} --motion independent --seed 3 "
               "--no-qa"),
    Bench("ict", "bench_fit_ict.py", ("--work", "{work}", "--frames", "{frames}", "--variants", "{variants}"),
          dict(frames=6, variants="default,no_photometric,no_depth,no_depth_no_photometric"),
          dict(frames=1, variants="default,no_depth"), work="ict", needs="ict",
          prep="import bench_fit_ict as m, ict_fit_case as c\nfrom femtools.fitting.build import load_fit_build\n"
               "from femtools.datasets.ict import load_ict\nb = load_fit_build(c.ict_build(P({work!r})))\n"
               "m.make_frames(b, load_ict(c.ICT_NPZ), P({work!r}) / 'frames_s0_n{frames}', {frames}, 0)"),
    Bench("fit", "bench_fit.py", ("--build", "{build}", "--work", "{work}", "--frames", "{frames}", "--schedules",
                                  "{schedules}", "{occlusion}"),
          dict(frames=8, occlusion="--occlusion", schedules="hierarchical,hierarchical-no-photometric,"
               "hierarchical-order-1,hierarchical-alternation-only,to-full,flat,to-8000"),
          dict(frames=1, occlusion="", schedules="hierarchical,hierarchical-no-photometric"), work="fit",
          prep="import bench_fit as m\nm.frames(P({build!r}), P({work!r}), {frames}, 5)\n"
               "if {occlusion!r}: m.frames(P({build!r}), P({work!r}), 1, 6, occluder=True)",
          time_context=r"'(stage1|appearance|photometric|lighting)': §"),
    Bench("track", "bench_track.py", ("--build", "{build}", "--frames", "{frames}", "--repeat", "{repeat}",
                                      "--levels", "{levels}", "--keyframes", "{keyframes}", "--smooth", "{smooth}"),
          dict(frames=60, repeat=5, levels="2000,4000,8000,full", keyframes=5, smooth=30),
          dict(frames=8, repeat=1, levels="2000", keyframes=2, smooth=30),
          time_context=r"(associate|rigid|solve|lighting|color|total) §"),
    Bench("biwi", "bench_track_biwi_ict.py", ("--work", "{work}", "--frames", "{frames}", "--levels", "{levels}",
                                              "--repeat", "{repeat}", "--keyframes", "{keyframes}",
                                              "--floor-every", "{floor}", "--synth-build", "{build}"),
          dict(frames=60, levels="2000,full", repeat=3, keyframes=5, floor=10),
          dict(frames=8, levels="2000", repeat=1, keyframes=2, floor=0), work="ict", needs="ict",
          prep="import bench_track_biwi_ict as m, ict_fit_case as c\nfrom femtools.fitting.build import "
               "load_fit_build\nfrom femtools.datasets.ict import load_ict\n"
               "b = load_fit_build(c.ict_build(P({work!r})))\n"
               "m.make_sequence(b, load_ict(c.ICT_NPZ), P({work!r}) / 'track_biwi_s0_n{frames}', {frames}, 0, 40.0, "
               "12.0, 8.0)\nm.make_synth_sequence(P({build!r}), P({work!r}) / 'track_synth_s0_n{frames}', {frames}, "
               "0, 40.0, 12.0, 8.0)"),
    Bench("batch", "bench_batch.py", ("{build}", "--jobs", "{jobs}", "--engines", "{engines}", "--workers",
                                      "{workers}"),
          dict(jobs=8, engines="serial,dask,process", workers="1,2"),
          dict(jobs=2, engines="serial,process", workers="2")),
    Bench("checks", "bench_checks.py", ("--build", "{small}", "--work", "{work}", "--frames", "{frames}",
                                        "--repeats", "{repeats}", "--blas-threads", "1"),
          dict(frames=8, repeats=5), dict(frames=2, repeats=1), work="checks", keep=r"^\| 3\. ",
          prep="import bench_checks as m\nfrom types import SimpleNamespace\n"
               "a = SimpleNamespace(build=P({small!r}), work=P({work!r}), frames={frames}, seed=0)\n"
               "a.work.mkdir(parents=True, exist_ok=True)\nm.synth_frames(a, 0.25)\nm.synth_frames(a, 1.0)"),
)
NAMES = tuple(b.name for b in BENCHES) + ("fingerprint",)




# ------------------------------------------------------------------------------------------ revisions
@dataclass(frozen=True)
class Tree:
    """A revision checked out for the run: ``label`` before / after, its worktree ``path`` and the
    folder ``shim`` (``femtools_cli`` -> ``path/cli``, the import recorder) on ``PYTHONPATH``."""

    label: str
    commit: str
    note: str
    path: Path
    shim: Path


def git(cwd, *args, data: bytes | None = None) -> str:
    r = subprocess.run(["git", "-C", str(cwd), *map(str, args)], input=data, capture_output=True)
    if r.returncode:
        raise SystemExit(f"before_after: git {' '.join(map(str, args))}: {r.stderr.decode().strip()}")
    return r.stdout.decode()


def add_tree(repo: Path, root: Path, label: str, rev: str | None) -> Tree:
    """Check ``rev`` out (None: the working tree, HEAD plus its uncommitted and untracked files)
    into ``root/label`` as a detached worktree."""
    path = root / label
    commit = git(repo, "rev-parse", "--verify", f"{rev or 'HEAD'}^{{commit}}").strip()
    git(repo, "worktree", "add", "--detach", "--quiet", path, commit)
    note = f"`{rev}` = {commit[:10]}" if rev else f"the working tree: HEAD {commit[:10]}"
    if rev is None:
        diff = subprocess.run(["git", "-C", str(repo), "diff", "--binary", "HEAD"], capture_output=True,
                              check=True).stdout
        if diff:
            git(path, "apply", "--binary", "--whitespace=nowarn", "-", data=diff)
        changed = [f for f in git(repo, "diff", "--name-only", "HEAD").splitlines() if f]
        out = root.parent.resolve()
        new = [f for f in git(repo, "ls-files", "--others", "--exclude-standard", "-z").split("\0")
               if f and out not in (repo / f).resolve().parents]
        for f in new:
            (path / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(repo / f, path / f)
        note += f" + {len(changed)} uncommitted and {len(new)} untracked files" if changed or new else " (clean)"
    shim = root / f"{label}.path"
    shim.mkdir()
    (shim / "femtools_cli").symlink_to(path / "cli")
    (shim / "sitecustomize.py").write_text(SITECUSTOMIZE)
    return Tree(label, commit, note, path, shim)


def remove_trees(repo: Path, root: Path) -> None:
    for label in ("before", "after"):
        if (root / label).exists():
            subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(root / label)],
                           capture_output=True)
        shutil.rmtree(root / label, ignore_errors=True)
        shutil.rmtree(root / f"{label}.path", ignore_errors=True)
    shutil.rmtree(root / "job", ignore_errors=True)
    subprocess.run(["git", "-C", str(repo), "worktree", "prune"], capture_output=True)


def tree_env(tree: Tree, log: Path, threads: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONHOME", "PYTHONSTARTUP", "PYTHONPATH")}
    env.update(dict.fromkeys(BLAS_VARS, threads))
    env.update(PYTHONPATH=os.pathsep.join((str(tree.path), str(tree.shim))), PYTHONHASHSEED="0", MPLBACKEND="Agg",
               BEFORE_AFTER_IMPORTS=str(log))
    return env


def foreign_imports(tree: Tree, log: Path) -> list:
    """Imports recorded in ``log`` that are not the tree's own femtools / femtools_cli."""
    own = {"femtools": tree.path.resolve() / "femtools", "femtools_cli": tree.path.resolve() / "cli"}
    bad = []
    for line in log.read_text().splitlines() if log.is_file() else ():
        _, pid, name, path = line.split("\t")
        if own[name] not in Path(path).parents:
            bad.append(f"process {pid} imported {name} from {path}")
    return bad


def run(tree: Tree, cmd: list, rundir: Path, threads: str) -> tuple:
    """Run ``cmd`` in the tree's environment (cwd = its worktree), output into ``rundir``;
    (return code, seconds, stdout). Stops everything when a process imported another femtools."""
    rundir.mkdir(parents=True, exist_ok=True)
    log = rundir / "imports.tsv"
    log.unlink(missing_ok=True)
    (rundir / "command.txt").write_text(shlex.join(map(str, cmd)) + "\n")
    with open(rundir / "stdout.txt", "w") as out, open(rundir / "stderr.txt", "w") as err:
        t0 = time.perf_counter()
        rc = subprocess.run(list(map(str, cmd)), cwd=tree.path, env=tree_env(tree, log, threads), stdout=out,
                            stderr=err, stdin=subprocess.DEVNULL).returncode
        seconds = time.perf_counter() - t0
    bad = foreign_imports(tree, log)
    if bad or not log.is_file():
        raise SystemExit(f"before_after: refusing to go on: {rundir}: " + ("; ".join(bad) if bad else
                         "no process recorded its imports (is the sitecustomize on PYTHONPATH read?)"))
    return rc, seconds, (rundir / "stdout.txt").read_text().replace(str(tree.path), "TREE")


def check_tree(tree: Tree, python: str, rundir: Path) -> str:
    """Refuse a tree whose Python does not import its own femtools; the femtools file it imports.
    Its modules are compiled first, so that no revision's first run pays for that."""
    code = ("import compileall, femtools, femtools_cli, os\n"
            "compileall.compile_dir('.', quiet=1, workers=1)\nprint(os.path.realpath(femtools.__file__))")
    rc, _, _ = run(tree, [python, "-c", code], rundir, "1")
    if rc:
        raise SystemExit(f"before_after: {tree.label} does not import femtools: {(rundir / 'stderr.txt').read_text()}")
    return (rundir / "stdout.txt").read_text().strip()


# ------------------------------------------------------------------------------------------ data
def prepare(before: Tree, python: str, out: Path, benches, mode: str, a) -> dict:
    """Builds and frames, made once by the before revision in ``out/data``; the paths by name."""
    data = out / "data"
    logs = out / "runs" / "prepare"
    paths = {"build": Path(a.build).resolve() if a.build else data / "build", "small": data / "small"}
    if mode == "quick":  # the small preset everywhere
        paths["small"] = paths["build"]
    builds = ([] if a.build else [("build", ["--preset", "small"] if mode == "quick" else [])]) + \
        ([("small", ["--preset", "small"])] if mode == "full" and any(b.name == "checks" for b in benches) else [])
    for name, extra in builds:
        _step(before, [python, "-m", "femtools_cli.main", "build", paths[name], *extra], logs / name, a.blas_threads)
    for b in benches:
        if b.prep:
            v = _values(b, mode, paths, data)
            code = b.prep.format(**v)
            cmd = ([python, "-m", "femtools_cli.main", *shlex.split(code[4:])] if code.startswith("cli ") else
                   [python, "-c", "import sys\nsys.path.insert(0, 'benchmarks')\nfrom pathlib import Path as P\n"
                    + code])
            Path(v["work"]).mkdir(parents=True, exist_ok=True)
            _step(before, cmd, logs / b.name, a.blas_threads)
    return paths


def _step(tree: Tree, cmd: list, rundir: Path, threads: str) -> None:
    rc, seconds, _ = run(tree, cmd, rundir, threads)
    print(f"  prepared {rundir.name} ({seconds:.0f} s)", flush=True)
    if rc:
        raise SystemExit(f"before_after: preparing {rundir.name} failed (exit {rc}): see {rundir}/stderr.txt")


def _values(b: Bench, mode: str, paths: dict, data: Path) -> dict:
    return {**(b.quick if mode == "quick" else b.full), "build": str(paths["build"]), "small": str(paths["small"]),
            "work": str(data / (b.work or b.name))}


def snapshot(folder: Path) -> dict:
    """``{relative path: (size, mtime_ns, inode)}`` of every file under ``folder``."""
    out = {}
    for p in folder.rglob("*") if folder.is_dir() else ():
        if p.is_file() and not p.is_symlink():
            st = p.stat()
            out[str(p.relative_to(folder))] = (st.st_size, st.st_mtime_ns, st.st_ino)
    return out


def written(before: dict, after: dict) -> list:
    """Files a run created, changed or removed between two snapshots."""
    return sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))


# ------------------------------------------------------------------------------------------ fingerprint
FP_FRAMES = {"full": (3, 10), "quick": (2, 6)}  # independent frames, sequence frames


def prepare_fingerprint(before: Tree, python: str, paths: dict, out: Path, mode: str, threads: str) -> Path:
    """Frames (independent, 640x480), a short sequence and a batch manifest, by the before revision."""
    fp = out / "data" / "fingerprint"
    n, m = FP_FRAMES[mode]
    cli = [python, "-m", "femtools_cli.main", "synth-frames", paths["build"]]
    _step(before, [*cli, fp / "frames", "--n-sequences", 1, "--n-frames", n, "--motion", "independent", "--seed", 11,
                   "--no-qa"], out / "runs" / "prepare" / "fingerprint-frames", threads)
    _step(before, [*cli, fp / "sequence", "--n-sequences", 1, "--n-frames", m, "--seed", 12, "--no-qa"],
          out / "runs" / "prepare" / "fingerprint-sequence", threads)
    jobs = [{"id": f"fit{i}", "kind": "fit", "frame": str(fp / "frames" / "seq_000"), "index": i} for i in range(2)]
    jobs.append({"id": "track", "kind": "track", "sequence": str(fp / "sequence" / "seq_000"),
                 "options": {"video": False}})
    (fp / "manifest.json").write_text(json.dumps({"format": "femtools.batch.v1", "jobs": jobs}, indent=1))
    return fp


def fingerprint_job(build: str, data: str, out: str) -> None:
    """At one revision (run by the script in its environment): the public API on the frames of
    ``data``, every result array into ``out/arrays.npz``."""
    import numpy as np

    from femtools.fitting.build import load_fit_build
    from femtools.fitting.fit import FitOptions, fit_frame
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames
    from femtools.tracking.options import TrackOptions
    from femtools.tracking.track import track

    data, out = Path(data), Path(out)
    arrays: dict = {}
    fb = load_fit_build(build)
    cmp.flatten(fb.levels, "load_fit_build", arrays, skip=(), max_size=100_000)
    for i, fr in enumerate(read_synth_frames(data / "frames").sequences[0].frames()):
        for tag, o in (("fit_frame", FitOptions()), ("fit_frame use_depth=False", FitOptions(use_depth=False))):
            r = fit_frame(fb, fr, o)
            cmp.flatten(r, f"{tag}/frame {i}", arrays)
            arrays[f"{tag}/frame {i}/vertices(full)"] = r.vertices(fb.full.model)
    seq = list(read_synth_frames(data / "sequence").sequences[0].frames())
    for identity in ("first", "keyframes"):
        cmp.flatten(track(fb, seq, TrackOptions(identity=identity, keyframes=3)), f"track identity={identity}", arrays)
    batch = out.parent / "batch"  # one path for both revisions: paths in the results compare equal
    shutil.rmtree(batch, ignore_errors=True)
    rc = subprocess.run([sys.executable, "-m", "femtools_cli.main", "batch", build, data / "manifest.json", batch,
                         "--engine", "process", "--n-workers", "2"], stdout=subprocess.DEVNULL).returncode
    arrays["femtools batch/exit status"] = np.asarray(rc)
    for p in sorted((batch / "jobs").rglob("*.npz")):
        with np.load(p) as z:
            for k in z.files:
                cmp.flatten(z[k], f"femtools batch/{p.relative_to(batch / 'jobs')}/{k}", arrays)
    synth = out.parent / "synth_frames"
    shutil.rmtree(synth, ignore_errors=True)
    synth_frames_stage(Path(build), synth, preset_options("default", n_sequences=1, n_frames=2, seed=3,
                                                          motion="independent", qa=False))
    s = read_synth_frames(synth).sequences[0]
    cmp.flatten({"frames": list(s.frames()), "truth": s.truth(), "vertices": np.asarray(s.vertices())},
                "synth_frames_stage", arrays, skip=())
    np.savez(out / "arrays.npz", **arrays)
    print(f"{len(arrays)} arrays")


def fingerprint(trees, python: str, paths: dict, fp: Path, out: Path, threads: str) -> dict:
    """The job at each revision; ``{label: (seconds, arrays)}``."""
    import numpy as np

    res = {}
    for t in trees:
        rundir = out / "runs" / "fingerprint" / t.label
        job = out / "trees" / "job" / HERE.name  # a copy: both revisions run the same job code
        rc, seconds, _ = run(t, [python, job, "_fingerprint", paths["build"], fp, rundir], rundir, threads)
        if rc:
            raise SystemExit(f"before_after: the fingerprint job failed at {t.label}: see {rundir}/stderr.txt")
        with np.load(rundir / "arrays.npz") as z:
            res[t.label] = (seconds, {k: z[k] for k in z.files})
        print(f"  fingerprint {t.label}: {len(res[t.label][1])} arrays, {seconds:.0f} s", flush=True)
    return res


# ------------------------------------------------------------------------------------------ benchmarks
def run_benchmarks(trees, python: str, paths: dict, out: Path, benches, skips: dict, mode: str, a) -> list:
    """Each benchmark at both revisions back to back, ``a.repeats`` times, the order alternating;
    a result dict per benchmark."""
    results = []
    data = out / "data"
    for i, b in enumerate(benches):
        v = _values(b, mode, paths, data)
        res = {"bench": b, "runs": [], "skipped": skips[b.name]}
        results.append(res)
        if res["skipped"]:
            print(f"{b.name}: skipped ({res['skipped']})", flush=True)
            continue
        for r in range(a.repeats):
            for t in sorted(trees, key=lambda t: run_order(i, r).index(t.label)):
                script = t.path / "benchmarks" / b.script
                args = [x.format(**v) for x in b.args]
                before = snapshot(data)
                rc, seconds, text = run(t, [python, script, *[x for x in args if x]],
                                        out / "runs" / b.name / f"{r + 1}-{t.label}", a.blas_threads)
                figs = cmp.parse_figures(text.replace(str(out), "OUT_DIR"), b.keep, b.time_columns, b.time_context)
                res["runs"].append({"tree": t.label, "repeat": r + 1, "rc": rc, "seconds": seconds, "figures": figs,
                                    "written": written(before, snapshot(data)), "command": shlex.join(
                                        [f"benchmarks/{b.script}", *[x for x in args if x]]).replace(str(out),
                                                                                                     "OUT_DIR")})
                print(f"{b.name} #{r + 1} {t.label}: exit {rc}, {seconds:.0f} s, {len(figs)} figures", flush=True)
    return results


def run_order(index: int, repeat: int) -> tuple:
    """Which revision runs first: benchmark ``index``, repeat ``repeat`` (both from 0) alternate
    (before-after, after-before, ...), so that a change of the machine's load hits both alike."""
    return ("before", "after") if (index + repeat) % 2 == 0 else ("after", "before")


def _skip_reason(b: Bench, tree: Tree, python: str, out: Path, threads: str) -> str:
    if b.needs == "ict" and not (tree.path.parent / "shared/data/ict_facekit/ict_face_light.npz").is_file():
        return "needs the ICT-FaceKit light model, shared/data/ict_facekit (see --shared)"
    if b.needs == "eos":
        rc, _, _ = run(tree, [python, "-c", "import eos"], out / "runs" / "eos-probe", threads)
        if rc:
            return "needs eos-py (`pip install eos-py`, the bench extra): not installed"
    return ""


# ------------------------------------------------------------------------------------------ main
def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", type=Path, metavar="OUT_DIR", help="worktrees, data, runs and the report")
    p.add_argument("--before", default=BEFORE, help=f"revision before (default {BEFORE}: main before issue 18)")
    p.add_argument("--after", default=None, help="revision after (default: this working tree, uncommitted files too)")
    p.add_argument("--only", default=",".join(NAMES), help=f"comma list of {', '.join(NAMES)}")
    p.add_argument("--quick", action="store_true", help="each benchmark's smallest sensible settings, small build")
    p.add_argument("--repeats", type=int, default=1, help="runs per benchmark and revision (interleaved)")
    p.add_argument("--build", default=None, help="an existing build to use instead of building one in OUT_DIR/data")
    p.add_argument("--python", default=sys.executable, help="the interpreter (its venv has femtools' dependencies)")
    p.add_argument("--shared", type=Path, default=None, help="the shared/ folder with data/ict_facekit "
                   "(default: beside the main worktree)")
    p.add_argument("--blas-threads", default="1", help="OPENBLAS/OMP/MKL threads of every run")
    p.add_argument("--keep", action="store_true", help="keep the worktrees")
    a = p.parse_args(argv)
    a.only = [s.strip() for s in a.only.split(",") if s.strip()]
    unknown = set(a.only) - set(NAMES)
    if unknown or a.repeats < 1:
        p.error(f"unknown --only {', '.join(sorted(unknown))}" if unknown else "--repeats must be >= 1")
    return a


def _shared(repo: Path, given: Path | None) -> Path | None:
    common = Path(git(repo, "rev-parse", "--path-format=absolute", "--git-common-dir").strip())
    for c in ([given] if given else [repo.parent / "shared", common.parent.parent / "shared"]):
        if c.is_dir():
            return c.resolve()
    return None


def main(argv=None) -> int:
    a = _args(argv)
    t_start = time.perf_counter()
    mode = "quick" if a.quick else "full"
    repo = Path(git(HERE.parent, "rev-parse", "--show-toplevel").strip())
    out = a.out.resolve()
    root = out / "trees"
    remove_trees(repo, root)
    root.mkdir(parents=True, exist_ok=True)
    (root / "job").mkdir()
    for f in (HERE, HERE.with_name("before_after_compare.py")):
        shutil.copy2(f, root / "job" / f.name)
    shared = _shared(repo, a.shared)
    if shared and not (root / "shared").exists():
        (root / "shared").symlink_to(shared)  # benchmarks/ict_fit_case.py finds it beside the worktrees
    benches = [b for b in BENCHES if b.name in a.only]
    trees = []
    try:
        trees = [add_tree(repo, root, "before", a.before), add_tree(repo, root, "after", a.after)]
        files = {t.label: check_tree(t, a.python, out / "runs" / "probe" / t.label) for t in trees}
        print(f"before: {trees[0].note}\nafter: {trees[1].note}\nmode {mode}, OUT_DIR {out}", flush=True)
        t0 = time.perf_counter()
        skips = {b.name: _skip_reason(b, trees[0], a.python, out, a.blas_threads) for b in benches}
        paths = prepare(trees[0], a.python, out, [b for b in benches if not skips[b.name]], mode, a)
        fp = None
        if "fingerprint" in a.only:
            data = prepare_fingerprint(trees[0], a.python, paths, out, mode, a.blas_threads)
            fp = fingerprint(trees, a.python, paths, data, out, a.blas_threads)
        t_prep = time.perf_counter() - t0
        results = run_benchmarks(trees, a.python, paths, out, benches, skips, mode, a)
    finally:
        if not a.keep:
            remove_trees(repo, root)
    total = time.perf_counter() - t_start
    head = [f"# Before and after ({mode}{f', {a.repeats} repeats' if a.repeats > 1 else ''})", "",
            f"- before: {trees[0].note}; after: {trees[1].note}",
            f"- imports checked: every process of every run imported femtools from its revision's worktree "
            f"({files['before']}, {files['after']})".replace(str(out), "OUT_DIR"),
            f"- machine: {platform.machine()}, {os.cpu_count()} cores, {_cpu()}, Python {platform.python_version()}, "
            f"BLAS threads {a.blas_threads}; load average at the end {os.getloadavg()[0]:.1f}",
            f"- total {total / 60:.1f} min (data and fingerprint {t_prep / 60:.1f} min); built data in OUT_DIR/data",
            ""]
    body = (cmp.fingerprint_report(fp, out) if fp else []) + ["## Benchmarks", ""]
    for res in results:
        body += cmp.bench_report(res, out)
    (out / "before_after.md").write_text("\n".join(head + body))
    print(f"\n{out / 'before_after.md'} ({total / 60:.1f} min)")
    return 0


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "cpu unknown"


if __name__ == "__main__":
    if sys.argv[1:2] == ["_fingerprint"]:
        fingerprint_job(*sys.argv[2:5])
    else:
        sys.exit(main())
