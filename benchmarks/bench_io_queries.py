"""How fast femtools reads OBJ meshes and answers surface queries, each as a ratio to a baseline
timed in the same run on the same data (the speed that tests no longer assert).

1. :func:`femtools.mesh.obj.read_obj` on the FaceWarehouse-size grid of
   ``tests/test_mesh_io.py`` (``quad_grid(110, 104)``: 11,655 vertices, 11,440 quads with
   ``vt``, written by :func:`~femtools.mesh.obj.write_obj` at its default 9 digits) and on
   ICT-FaceKit's neutral (``--ict``, when the npz is there: 11,248 vertices, 11,144 quads,
   28,911 ``vt``) against

   - ``trimesh.load_mesh(path, process=False, maintain_order=True)`` (a peer, when installed:
     ``femtools[bench]``; it keeps the vertices, triangulates the quads and builds its texture
     visuals),
   - a plain Python parser written here (split each line, ``float``/``int`` each field, one
     ``np.array`` at the end), checked to give the same arrays as ``read_obj``,
   - femtools' own line-by-line parser (``_slow_parse``, what irregular files fall back to).

2. :class:`femtools.geometry.surface.SurfaceQuery` on the sphere of
   ``tests/test_geometry_surface.py`` (radius 80 mm, resolution 160: 50,882 vertices, 101,760
   faces, a full model's size) with 11,500 query points near the surface:

   - ``closest_points`` against Open3D's ``RaycastingScene.compute_closest_points`` called
     directly on a scene of the same mesh built beforehand: the ratio is what the wrapper adds
     (validation, float64 points from barycentrics, interpolated normals);
   - ``nearest_vertices`` against ``scipy.spatial.cKDTree.query`` (prebuilt tree), one worker
     and all workers;
   - the set-up (``SurfaceQuery(V, F)`` and a first 10-point query of each kind, which builds
     Open3D's BVH lazily) against a ``RaycastingScene`` with its first query plus a ``cKDTree``.

Figures: median (and best) over ``--repeats`` timed calls after one warm-up call, in ms, the
femtools call and its baseline taking turns; ratio = femtools median / baseline median (below 1:
femtools is faster). Open3D's ray casting and KD-tree use every core whatever the BLAS limit;
cKDTree uses ``workers``.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_io_queries.py --blas-threads 1
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import _blas  # benchmarks/_blas.py, beside this script

ROOT = Path(__file__).resolve().parents[1]
ICT_NPZ = ROOT.parent / "shared/data/ict_facekit/ict_face_light.npz"  # where tests/conftest.py looks


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ict", type=Path, default=ICT_NPZ, help="ICT-FaceKit npz (skipped when absent)")
    p.add_argument("--repeats", type=int, default=15, help="timed calls per row (after one warm-up)")
    _blas.add_option(p)
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
_blas.limit(ARGS)

import numpy as np  # noqa: E402

ROWS: list[tuple[str, str, float, float, str, float, float]] = []


def timed_pair(f, g, repeats: int) -> tuple[list[float], list[float]]:
    """Wall times (s) of ``f()`` and ``g()`` called in turn ``repeats`` times after one warm-up
    call each: taking turns spreads a loaded machine's slow moments over both."""
    f()
    g()
    tf, tg = [], []
    for _ in range(repeats):
        for fn, ts in ((f, tf), (g, tg)):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
    return tf, tg


def row(case: str, ours: str, f_ours, base: str, f_base, repeats: int) -> None:
    """Time ``f_ours`` against ``f_base`` and record both medians, both bests and their ratio."""
    tf, tg = timed_pair(f_ours, f_base, repeats)
    m, b, mb, bb = float(np.median(tf)), min(tf), float(np.median(tg)), min(tg)
    ROWS.append((case, ours, m, b, base, mb, bb))
    print(f"{case}: {ours} {m * 1e3:.2f} ms (best {b * 1e3:.2f}), {base} {mb * 1e3:.2f} ms "
          f"(best {bb * 1e3:.2f}), ratio {m / mb:.3f}", flush=True)


def plain_obj(path: Path):
    """The baseline parser: ``v``, ``vt`` and ``f v/vt ...`` lines, one Python loop, no checks.

    Returns ``(V (n, 3), faces (m, k), uv (t, 2), faces_uv (m, k))``, 0-based, uniform polygons.
    """
    V, uv, faces, faces_uv = [], [], [], []
    with open(path, encoding="latin-1") as fh:
        for line in fh:
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                V.append([float(x) for x in parts[1:4]])
            elif parts[0] == "vt":
                uv.append([float(x) for x in parts[1:3]])
            elif parts[0] == "f":
                corners = [c.split("/") for c in parts[1:]]
                faces.append([int(c[0]) - 1 for c in corners])
                faces_uv.append([int(c[1]) - 1 for c in corners])
    return np.array(V), np.array(faces), np.array(uv), np.array(faces_uv)


def bench_obj(case: str, path: Path, repeats: int) -> None:
    from femtools.mesh.obj import _read_lines, _slow_parse, read_obj

    m = read_obj(path)
    for got, want in zip(plain_obj(path), (m.V, m.faces, m.uv, m.faces_uv)):
        np.testing.assert_array_equal(got, want)  # the baseline does the same work
    print(f"{case}: {path.stat().st_size / 1e6:.2f} MB, {m.n_vertices} vertices, {len(m.faces)} faces, "
          f"{len(m.uv)} vt", flush=True)
    try:
        import trimesh
    except ImportError:
        print(f"{case}: trimesh is not installed (pip install 'femtools[bench]'): its row is left out")
    else:
        def peer():
            with warnings.catch_warnings():  # its guess at a texture for a file without a material
                warnings.simplefilter("ignore", RuntimeWarning)
                return trimesh.load_mesh(path, process=False, maintain_order=True)

        t = peer()
        print(f"{case}: trimesh {trimesh.__version__} gives {len(t.vertices)} vertices, {len(t.faces)} triangles")
        row(case, "`read_obj`", lambda: read_obj(path), f"trimesh {trimesh.__version__} `load_mesh`", peer, repeats)
    row(case, "`read_obj`", lambda: read_obj(path), "plain Python parser (here)", lambda: plain_obj(path), repeats)
    row(case, "`read_obj`", lambda: read_obj(path), "femtools line parser `_slow_parse`",
        lambda: _slow_parse(_read_lines(path), path), repeats)


def bench_obj_files(tmp: Path, ict: Path, repeats: int) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    from conftest import quad_grid  # the grid of tests/test_mesh_io.py

    from femtools.mesh import write_obj

    V, Q, uv, Quv = quad_grid(110, 104)
    bench_obj("FaceWarehouse-size grid", write_obj(tmp / "fw.obj", V + 0.123456, Q, uv, Quv), repeats)
    if ict.is_file():
        d = np.load(ict)
        p = write_obj(tmp / "ict.obj", d["neutral"], d["quads"], d["uv"], d["quads_uv"])
        bench_obj("ICT-FaceKit neutral", p, repeats)
    else:
        print(f"ICT-FaceKit npz absent ({ict}): its rows are left out")


def bench_queries(repeats: int) -> None:
    import open3d as o3d
    from scipy.spatial import cKDTree

    from femtools.geometry.surface import SurfaceQuery

    m = o3d.geometry.TriangleMesh.create_sphere(radius=80.0, resolution=160)
    V, F = np.asarray(m.vertices), np.asarray(m.triangles, dtype=np.int64)
    rng = np.random.default_rng(5)
    P = V[rng.integers(0, len(V), 11500)] * (1 + rng.normal(scale=0.02, size=(11500, 1)))
    case = "sphere, 11,500 points"
    print(f"{case}: {len(V)} vertices, {len(F)} faces, {len(P)} points, open3d {o3d.__version__}", flush=True)

    def o3d_scene():
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
        scene.compute_closest_points(o3d.core.Tensor(P[:10].astype(np.float32)))  # commits the BVH
        return scene

    def ours_setup():
        q = SurfaceQuery(V, F)
        q.closest_points(P[:10])
        q.nearest_vertices(P[:10])
        return q

    row(case, "`SurfaceQuery(V, F)` + first queries", ours_setup, "`RaycastingScene` + `cKDTree` build",
        lambda: (o3d_scene(), cKDTree(V)), repeats)
    q, scene, tree = ours_setup(), o3d_scene(), cKDTree(V)
    P32 = o3d.core.Tensor(P.astype(np.float32))
    row(case, "`closest_points`", lambda: q.closest_points(P), "`RaycastingScene.compute_closest_points`",
        lambda: scene.compute_closest_points(P32), repeats)
    for workers in (1, -1):
        row(case, "`nearest_vertices`", lambda: q.nearest_vertices(P), f"`cKDTree.query`, workers={workers}",
            lambda w=workers: tree.query(P, workers=w), repeats)
    np.testing.assert_allclose(q.nearest_vertices(P)[1], tree.query(P)[0], rtol=0, atol=1e-9)


def table() -> str:
    lines = ["| case | femtools | ms (best) | baseline | ms (best) | ratio |", "|---|---|---|---|---|---|"]
    for case, ours, m, b, base, mb, bb in ROWS:
        lines.append(f"| {case} | {ours} | {m * 1e3:.2f} ({b * 1e3:.2f}) | {base} | "
                     f"{mb * 1e3:.2f} ({bb * 1e3:.2f}) | {m / mb:.3f} |")
    return "\n".join(lines)


def main(args) -> None:
    import scipy

    print(f"Python {sys.version.split()[0]}, numpy {np.__version__}, scipy {scipy.__version__}, "
          f"repeats {args.repeats}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        bench_obj_files(Path(tmp), args.ict, args.repeats)
    bench_queries(args.repeats)
    print(table())


if __name__ == "__main__":
    main(ARGS)
