"""Benchmark of the ray-cast renderer (issue 8, section 3).

Usage: ``.venv/bin/python benchmarks/bench_render.py [BUILD] [--repeats N]``; BUILD is a finished
``femtools build`` folder (default ``out``; make one with ``femtools build /tmp/renderbuild``).

For the full model and each pyramid level (the mean face, posed 1000 mm in front of a Kinect v1
camera, 525 px focal length) at 640x480 and at the level's image size (2K @ 160x120, 4K @
320x240, 8K and full @ 640x480) it prints medians over repeats, in ms:

- ``bvh``: Open3D ``RaycastingScene`` build alone (add_triangles + the lazy BVH commit);
- ``build``: :meth:`Renderer.set_mesh` for a new shape (BVH + vertex and face normals);
- ``cast``: rays of the projected box, the cast and the per-hit lists (triangle, barycentrics,
  depth, normals), cached scene; ``cast full``: the same for every pixel (``crop=False``);
- ``shade``: 1st-order SH per vertex + interpolation to the hit pixels;
- ``total new shape``: a whole ``render`` call for a new shape (what a fitting iteration pays),
  per-hit lists only; ``(best)``: its fastest repeat, a guide on a shared machine;
- ``+ images``: the same plus the (h, w) colour, depth, mask and normal images (what a QA
  overlay or synth-frames pays);
- ``total new pose``: ``render`` for a new pose of a cached shape (tracking's rigid steps);
- ``full-frame total``: ``total new shape`` with ``crop=False`` (every pixel cast);
- ``visible``: :meth:`Renderer.visible_vertices` (one ray per vertex, cached scene).

Then the peer: trimesh's ``RayMeshIntersector`` (``trimesh.ray.ray_triangle``, numpy + rtree)
on the same rays of the full model, its time and its agreement with Open3D.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np


def _median_ms(fn, repeats: int, best: dict | None = None, key: str = "") -> float:
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t0)
    if best is not None:
        best[key] = float(np.min(times) * 1e3)
    return float(np.median(times) * 1e3)


def _levels(build: Path):
    """(name, V, F, albedo, image scale) for the full model and each pyramid level."""
    from femtools.model import load_bundle
    from femtools.transfer.albedo import load_albedo

    out = []
    for name, bundle, transfer, scale in (("full", "model", "transfer", 1.0),
                                          ("8K", "pyramid/level_8000", "pyramid/level_8000", 1.0),
                                          ("4K", "pyramid/level_4000", "pyramid/level_4000", 0.5),
                                          ("2K", "pyramid/level_2000", "pyramid/level_2000", 0.25)):
        if not (build / bundle).is_dir():
            print(f"skipping {name}: no {build / bundle}")
            continue
        m = load_bundle(build / bundle)
        V = m.synthesize(m.mu_alpha, m.mu_beta)
        try:
            albedo = load_albedo(build / transfer).mean
            assert albedo.shape == (m.n_vertices, 3), albedo.shape
        except Exception as exc:  # a build without albedo still benchmarks the geometry
            print(f"{name}: no albedo ({exc}); using a constant 0.6")
            albedo = np.full((m.n_vertices, 3), 0.6)
        out.append((name, V, np.asarray(m.faces, dtype=np.int64), np.asarray(albedo), scale))
    return out


def _bvh_ms(P: np.ndarray, F: np.ndarray, repeats: int) -> float:
    import open3d as o3d

    Pt = o3d.core.Tensor(P.astype(np.float32))
    Ft = o3d.core.Tensor(F.astype(np.uint32))
    ray = o3d.core.Tensor(np.array([[0, 0, 0, 0, 0, 1]], np.float32))

    def build(_):
        s = o3d.t.geometry.RaycastingScene()
        s.add_triangles(Pt, Ft)
        s.cast_rays(ray)

    return _median_ms(build, repeats)


def bench_level(name, V, F, albedo, camera, repeats: int) -> dict:
    from femtools.geometry import sh
    from femtools.geometry.camera import Pose
    from femtools.geometry.raycast import Renderer

    pose = Pose.facing_camera(1000.0)
    coeffs = sh.ambient_directional(0.35, (0.3, -0.4, -0.85), 0.65, 1)
    r = Renderer(camera, F)
    r_full = Renderer(camera, F, crop=False)
    first = r.render(V, pose, albedo=albedo, coeffs=coeffs)  # warm (imports, threads)
    r_full.cast(V, pose)
    # shapes differing by a few nm defeat the scene cache without changing what is seen
    shapes = [V + 1e-6 * (i + 1) for i in range(repeats)]
    yaw = [Pose(np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
                @ pose.R, pose.t) for a in np.radians(np.linspace(-20, 20, repeats))]
    row = {"name": name, "size": f"{camera.width}x{camera.height}", "n_faces": len(F),
           "hits": int(first.mask.sum()), "rays": first.timings["n_rays"]}
    row["bvh"] = _bvh_ms(pose.apply(V), F, repeats)
    row["build"] = _median_ms(lambda i: r.set_mesh(shapes[i]), repeats)
    r.set_mesh(V)
    row["cast"] = float(np.median([r.cast(V, pose).timings["cast_ms"] for _ in range(repeats)]))
    row["cast_full"] = float(np.median([r_full.cast(V, pose).timings["cast_ms"]
                                        for _ in range(repeats)]))
    row["shade"] = float(np.median([r.render(V, pose, albedo=albedo, coeffs=coeffs)
                                    .timings["shade_ms"] for _ in range(repeats)]))
    row["total_shape"] = _median_ms(lambda i: r.render(shapes[i], pose, albedo=albedo,
                                                       coeffs=coeffs), repeats, row, "best")

    def with_images(i):
        out = r.render(shapes[i], pose, albedo=albedo, coeffs=coeffs)
        return out.color, out.depth, out.mask, out.normal

    row["total_images"] = _median_ms(with_images, repeats)
    r.set_mesh(V)
    row["total_pose"] = _median_ms(lambda i: r.render(V, yaw[i], albedo=albedo, coeffs=coeffs),
                                   repeats)
    row["total_shape_full"] = _median_ms(lambda i: r_full.render(shapes[i], pose, albedo=albedo,
                                                                 coeffs=coeffs), repeats)
    row["visible"] = _median_ms(lambda i: r.visible_vertices(V, pose), repeats)
    row["n_visible"] = int(r.visible_vertices(V, pose).sum())
    return row


def bench_peer(V, F, camera, repeats: int) -> None:
    """trimesh's ray engine on the rays the renderer casts (the projected box), camera frame."""
    try:
        import trimesh
        from trimesh.ray.ray_triangle import RayMeshIntersector
    except ImportError:
        print("peer: trimesh not installed (pip install 'femtools[bench]' rtree); skipped")
        return
    from femtools.geometry.camera import Pose
    from femtools.geometry.raycast import Renderer

    pose = Pose.facing_camera(1000.0)
    P = pose.apply(V)
    ours = Renderer(camera, F).cast(P)
    uv = camera.project(P)
    c0, r0 = np.floor(uv.min(axis=0)).astype(int)
    c1, r1 = np.ceil(uv.max(axis=0)).astype(int) + 1
    grid = camera.pixel_grid()[r0:r1, c0:c1].reshape(-1, 2)
    dirs = camera.backproject(grid, np.ones(len(grid)))
    origins = np.zeros_like(dirs)
    try:
        t0 = time.perf_counter()
        mesh = trimesh.Trimesh(P, F, process=False)
        engine = RayMeshIntersector(mesh)
        setup = time.perf_counter() - t0
        t0 = time.perf_counter()
        loc, ray_idx, tri = engine.intersects_location(origins, dirs, multiple_hits=False)
        cast = time.perf_counter() - t0
    except ImportError as exc:  # rtree
        print(f"peer: trimesh ray engine unavailable ({exc}); skipped")
        return
    face = np.full(len(dirs), -1)
    depth = np.full(len(dirs), np.nan)
    face[ray_idx] = tri
    depth[ray_idx] = loc[:, 2]
    o_face = ours.face[r0:r1, c0:c1].reshape(-1)
    o_depth = ours.depth[r0:r1, c0:c1].reshape(-1)
    both = (face >= 0) & (o_face >= 0)
    same_mask = float(np.mean((face >= 0) == (o_face >= 0)))
    same_tri = float(np.mean(face[both] == o_face[both]))
    ddepth = np.abs(depth[both] - o_depth[both])
    o3d_ms = float(np.median([Renderer(camera, F).cast(P).timings["cast_ms"] for _ in range(3)]))
    print(f"peer trimesh RayMeshIntersector (ray_triangle, numpy+rtree), full model, {len(dirs)} rays "
          f"of the projected box: setup {setup * 1e3:.0f} ms, cast {cast * 1e3:.0f} ms "
          f"(ours: cast {o3d_ms:.2f} ms on a built scene)")
    print(f"  agreement: hit/miss {100 * same_mask:.3f} % of rays, same triangle {100 * same_tri:.3f} % "
          f"of common hits ({both.sum()}), |depth diff| median {np.median(ddepth):.2e} mm, "
          f"max {ddepth.max():.2e} mm")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("build", nargs="?", default="out")
    p.add_argument("--repeats", type=int, default=30)
    args = p.parse_args(argv)
    import open3d as o3d

    from femtools.geometry.camera import Camera

    build = Path(args.build)
    kinect = Camera.kinect_v1()
    levels = _levels(build)
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"build {build}; open3d {o3d.__version__}; {os.cpu_count()} cores, load average {load}; "
          f"median of {args.repeats}; mean face at 1000 mm, Kinect v1 (f = 525 px)")
    head = (f"{'level':5s} {'image':8s} {'faces':>6s} {'rays':>7s} {'hits':>6s} {'bvh':>6s} "
            f"{'build':>6s} {'cast':>6s} {'cast full':>9s} {'shade':>6s} {'total new shape':>15s} {'(best)':>6s} "
            f"{'+ images':>8s} {'total new pose':>14s} {'full-frame total':>16s} {'visible':>7s}")
    print(head)
    runs = []
    for name, V, F, albedo, scale in levels:
        runs.append((name, V, F, albedo, kinect))
        if scale != 1.0:
            runs.append((name, V, F, albedo, kinect.scaled(scale)))
    for name, V, F, albedo, cam in runs:
        r = bench_level(name, V, F, albedo, cam, args.repeats)
        print(f"{r['name']:5s} {r['size']:8s} {r['n_faces']:6d} {r['rays']:7d} {r['hits']:6d} "
              f"{r['bvh']:6.2f} {r['build']:6.2f} {r['cast']:6.2f} {r['cast_full']:9.2f} "
              f"{r['shade']:6.2f} {r['total_shape']:15.2f} {r['best']:6.2f} {r['total_images']:8.2f} {r['total_pose']:14.2f} "
              f"{r['total_shape_full']:16.2f} {r['visible']:7.2f}")
    if levels and levels[0][0] == "full":
        _, V, F, _, _ = levels[0]
        bench_peer(V, F, kinect, args.repeats)


if __name__ == "__main__":
    main()
