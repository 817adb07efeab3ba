"""The mesh step of ``femtools fit`` (textures + ``fit.glb``), split, at two revisions in one run (issue 21/19).

Usage::

    .venv/bin/python benchmarks/bench_fit_mesh_step.py --build B --frame FR/seq_000 \\
        [--before 54f0a1a] [--relight default|true|false] [--repeats 3] [--keep] WORK
    .venv/bin/python benchmarks/bench_fit_mesh_step.py --build B --frame FR/seq_000 --relight-baseline WORK

``--before`` (default: main when the speed work started, just after the glTF, atlas and texture
merges) is checked out with ``git worktree add --detach`` under ``WORK/before``; "after" is the tree
this script sits in. Each run is a fresh Python process with the revision's folder first on
``PYTHONPATH`` (it checks that ``femtools`` came from there): it opens the build and the frame and
fits it (``fit_frame``, default options), as ``femtools fit`` does before its mesh step, so that the
imports the fit makes are not charged to the mesh; then it times ``_write_mesh`` and ``_write_glb``
once, with the parts (``level_atlas``, ``frame_texture``, ``complete_texture``, ``pca_texture``,
``write_fit_textures``, ``model_rig``, ``write_glb``) timed by wrappers. Revisions alternate
(before-after, after-before, ...); the table gives the median of the repeats and after / before.

It also checks that the outputs agree: ``texture.png``'s largest pixel difference (8-bit) and the
``fit.glb`` vertices at the default weights (mm), from one run of each revision. ``--relight`` sets
``texture.relight`` in both (``default``: each revision's own default).

``--relight-baseline``: no second revision; "before" is this tree with ``texture.relight=false`` (the
fit's own light) and "after" this tree with its default (the light re-estimated,
``relit_frame_texture``, which calls ``frame_texture`` inside: its time is in both rows): what the
relit texture path costs per frame, as a ratio in one run (the textures then differ by design).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
BEFORE = "54f0a1a"  # main after the glTF, atlas and texture merges of issue 21, before this speed work
PARTS = ("level_atlas", "frame_texture", "relit_frame_texture", "complete_texture", "pca_texture",
         "write_fit_textures", "model_rig", "write_glb", "_write_mesh", "_write_glb", "mesh")

CHILD = r"""
import json, sys, time, functools
from pathlib import Path
import femtools
assert Path(femtools.__file__).resolve().is_relative_to(Path(sys.argv[1]).resolve()), femtools.__file__
from dataclasses import replace
from femtools.fitting import fit_stage as fs, texture_fit as tf, texture as tx
from femtools.mesh import gltf
from femtools.fitting.fit import FitOptions, fit_frame
T = {}
def timed(mod, name):
    f = getattr(mod, name)
    @functools.wraps(f)
    def w(*a, **k):
        t0 = time.perf_counter(); r = f(*a, **k); T[name] = T.get(name, 0.0) + time.perf_counter() - t0
        return r
    setattr(mod, name, w)
for name in ("level_atlas", "frame_texture", "complete_texture", "pca_texture", "write_fit_textures",
             "relit_frame_texture"):
    if hasattr(tf, name):
        timed(tf, name)
timed(tx, "frame_texture")  # the one relit_frame_texture calls
for name in ("model_rig", "write_glb"):
    timed(gltf, name)
for name in ("_write_mesh", "_write_glb"):
    timed(fs, name)
b, f = fs._open_inputs(sys.argv[2], sys.argv[3], None, None)
o = FitOptions()
if sys.argv[5] != "default":
    o = replace(o, texture=replace(o.texture, relight=sys.argv[5] == "true"))
r = fit_frame(b, f, o)
view = fs._finest_image(f, r)
out = Path(sys.argv[4]); out.mkdir(parents=True, exist_ok=True)
t0 = time.perf_counter()
paths = fs._write_mesh(out, b, r, view, o)
paths.update(fs._write_glb(out, b, r, out / paths["texture"] if "texture" in paths else None))
T["mesh"] = time.perf_counter() - t0
print(json.dumps(T))
"""


def _run(tree: Path, build: str, frame: str, out: Path, relight: str = "default") -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               MKL_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-c", CHILD, str(tree), build, frame, str(out), relight], cwd=tree, env=env,
                       capture_output=True, text=True)
    if p.returncode:
        raise SystemExit(f"{tree}: the run failed\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def _compare(before: Path, after: Path) -> dict:
    import numpy as np
    from PIL import Image
    from pygltflib import GLTF2

    a = np.asarray(Image.open(before / "texture.png"), np.int16)
    b = np.asarray(Image.open(after / "texture.png"), np.int16)

    def verts(p):
        g = GLTF2().load(str(p))
        from femtools.mesh.gltf import MM_TO_M  # noqa: F401  (the units: metres in the file)

        prim = g.meshes[0].primitives[0]
        blob = g.binary_blob()

        def acc(i):
            ac = g.accessors[i]
            bv = g.bufferViews[ac.bufferView]
            n = {"VEC3": 3, "SCALAR": 1, "VEC2": 2}[ac.type]
            return np.frombuffer(blob, np.float32, ac.count * n, bv.byteOffset + (ac.byteOffset or 0)).reshape(-1, n)

        V = acc(prim.attributes.POSITION).astype(np.float64)
        for w, t in zip(g.meshes[0].weights or [], prim.targets or []):
            V = V + w * acc(t["POSITION"])
        return V * 1000.0

    va, vb = verts(before / "fit.glb"), verts(after / "fit.glb")
    n = min(len(va), len(vb))
    return {"texture_max_diff_8bit": int(np.abs(a - b).max()), "texture_share_differing": float((a != b).mean()),
            "glb_vertex_max_diff_mm": float(np.abs(va[:n] - vb[:n]).max())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work", type=Path)
    ap.add_argument("--build", required=True)
    ap.add_argument("--frame", required=True)
    ap.add_argument("--before", default=BEFORE)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--keep", action="store_true", help="keep the before worktree")
    ap.add_argument("--relight", choices=("default", "true", "false"), default="default")
    ap.add_argument("--relight-baseline", action="store_true", help="this tree, relight false against its default")
    a = ap.parse_args(argv)
    work = a.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    before = work / "before"
    if a.relight_baseline:
        trees, relight, a.before = {"before": ROOT, "after": ROOT}, {"before": "false", "after": "default"}, "relight false"
    else:
        if not before.is_dir():
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(before), a.before], check=True,
                           capture_output=True)
        trees, relight = {"before": before, "after": ROOT}, {"before": a.relight, "after": a.relight}
    runs = {"before": [], "after": []}
    try:
        for i in range(a.repeats):
            for name in (("before", "after") if i % 2 == 0 else ("after", "before")):
                runs[name].append(_run(trees[name], a.build, a.frame, work / f"out_{name}_{i}", relight[name]))
                print(name, i, json.dumps({k: round(v, 3) for k, v in runs[name][-1].items()}), flush=True)
        agree = _compare(work / "out_before_0", work / "out_after_0")
    finally:
        if not a.keep and not a.relight_baseline:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(before)], check=False)
    print(f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
          f"median of {a.repeats} runs per revision, alternating")
    print(f"| s | before ({a.before}) | after | after / before |\n|---|---|---|---|")
    for part in PARTS:
        vals = {k: statistics.median(r.get(part, 0.0) for r in runs[k]) for k in runs}
        ratio = f"{vals['after'] / vals['before']:.2f}" if vals["before"] > 0 else "-"
        label = {"mesh": "**mesh step (all of it)**", "_write_mesh": "_write_mesh (textures, OBJ, shaded.png)",
                 "_write_glb": "_write_glb (rig + file)"}.get(part, part)
        print(f"| {label} | {vals['before']:.3f} | {vals['after']:.3f} | {ratio} |")
    if a.relight_baseline:
        own = [r.get("relit_frame_texture", 0.0) - r.get("frame_texture", 0.0) for r in runs["after"]]
        print(f"\nthe re-estimate's own seconds (relit_frame_texture less its frame_texture, per run): "
              f"median {statistics.median(own):.3f} ({' '.join(f'{x:.3f}' for x in own)})")
    print("\noutputs:", json.dumps(agree))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
