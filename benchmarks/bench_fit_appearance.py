"""Benchmark of the appearance fit (issue 9, stages 3 and 4): SH lighting and albedo, time and error.

Usage: ``.venv/bin/python benchmarks/bench_fit_appearance.py [BUILD] [--repeats N] [--sweep]``;
BUILD is a finished ``femtools build`` folder (default ``out``; make one with
``.venv/bin/femtools build /tmp/apbuild``). Nothing is written.

The frame: the build's mean face (mean identity and expression) 800 mm in front of a Kinect v1
colour camera (525 px focal length), turned 20 degrees in yaw, with an albedo drawn from the
transferred model's prior (``AlbedoModel.synthesize(c)``, ``c ~ N(0, I)``, clipped to [0, 1] as
``femtools synth-frames`` does) under an ambient + directional light raised 25 degrees, rendered
by the ray-cast renderer at 640x480. The 160x120 image is its 4x4 block mean (an image pyramid
level; pixels whose 16 sub-pixels do not all see the face are masked out). Three images each:
``clean``; ``sensor``: Gaussian noise 0.01 then 8-bit quantisation (synth-frames' colour
sensor); ``spec+shadow``: the sensor image with a specular blob (5 % of the face pixels) and a
cast shadow (x0.3, 5 %).

Cases: the full model at 640x480 and at 160x120, and the 2K pyramid level at 160x120 (the
hierarchy's pairing; a coarser mesh than the one that made the image). Per case and image, the
median over repeats, in ms, of

- ``samples``: :func:`pixel_samples` (hit pixels, the barycentric map);
- ``light``: :func:`fit_lighting` with the mean albedo (the first pass; robust, default options);
- ``albedo``: :func:`fit_albedo` under that lighting;
- ``alternation``: :func:`fit_appearance` with the default options (its fastest repeat and its
  passes in brackets: the VM is shared, so the fastest repeat is a guide to the unloaded time);

and the errors of the alternation against the truth: ``E err`` the RMS error of the irradiance
``E(n)`` over the pixels' vertex normals relative to its RMS (the lighting as it acts; the
coefficients of a face seen from one side are ill-conditioned at order 2, so their own error is
printed as ``l err``), ``a err`` the RMS albedo error over the visible vertices (colour units;
the mean albedo's error in brackets) and ``c err`` the RMS error of the first 10 coefficients.

``--sweep`` adds the albedo error against ``prior_weight`` (the ``sensor`` image; full model at
640x480, 2K level at 160x120), the alternation on every pixel against ``max_pixels`` 8000 and
4000 (full model, 640x480), and the ``pixel`` shading model's errors on the clean image.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ORDERS = (1, 2)


def _median_ms(fn, repeats: int, best: dict | None = None):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    if best is not None:
        best["ms"] = float(np.min(times) * 1e3)
    return float(np.median(times) * 1e3), out


def _load(build: Path):
    from femtools.model import load_bundle
    from femtools.transfer.albedo import load_albedo

    out = {}
    for name, d in (("full", build / "model"), ("2K", build / "pyramid" / "level_2000")):
        if not d.is_dir():
            print(f"skipping {name}: no {d}")
            continue
        m = load_bundle(d)
        transfer = build / "transfer" if name == "full" else d
        out[name] = (m.synthesize(m.mu_alpha, m.mu_beta), np.asarray(m.faces, dtype=np.int64),
                     load_albedo(transfer))
    return out


def _pose():
    from femtools.geometry.camera import Pose

    a = np.radians(20.0)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    facing = Pose.facing_camera(800.0)
    return Pose(facing.R @ Ry, facing.t)


def _light(order):
    from femtools.geometry import sh

    e = np.radians(25.0)
    d = np.array([0.35, -np.sin(e), -np.cos(e)])
    return sh.ambient_directional([0.45, 0.43, 0.4], d, [0.55, 0.55, 0.6], order)


def _corrupt(pixels, width, image, rng):
    img = np.array(image).reshape(-1, 3)
    rows, cols = np.divmod(pixels, width)
    d2 = (rows - rows.mean() + 0.1 * np.ptp(rows)) ** 2 + (cols - cols.mean()) ** 2
    blob = d2 <= np.quantile(d2, 0.05)
    img[pixels[blob]] += 0.1 + 0.6 * np.exp(-2 * d2[blob] / d2[blob].max())[:, None]
    band = (cols - rows) <= np.quantile(cols - rows, 0.05)
    img[pixels[band]] *= 0.3
    return np.clip(img, 0, 1).reshape(image.shape)


def _images(V, F, albedo, order, rng):
    """640x480 and 160x120 images (clean, sensor, spec+shadow) and the 160x120 mask."""
    from femtools.geometry.camera import Camera
    from femtools.geometry.raycast import Renderer
    from femtools.rgbd.synth_frames_sensor import color_sensor

    cam = Camera.kinect_v1()
    out = Renderer(cam, F).render(V, _pose(), albedo=albedo, coeffs=_light(order))
    clean = np.asarray(out.color)
    h, w = cam.shape
    small = {"clean": clean.reshape(h // 4, 4, w // 4, 4, 3).mean(axis=(1, 3))}
    mask = np.asarray(out.mask).reshape(h // 4, 4, w // 4, 4).all(axis=(1, 3))
    big = {"clean": clean}
    for imgs in (big, small):
        sensor = color_sensor(imgs["clean"], rng, noise=0.01)
        imgs["sensor"] = sensor
        hh, ww = imgs["clean"].shape[:2]
        face = np.flatnonzero((out.mask if hh == h else mask).reshape(-1))
        imgs["spec+shadow"] = _corrupt(face, ww, sensor, rng)
    return big, small, mask


def _errors(fit, s, model, c_true, L, albedo_true):
    from femtools.fitting.appearance_linear import albedo_vertices
    from femtools.geometry import sh

    Nv = s.vertex_normals[s.barycentric.vertices]
    E_true = sh.irradiance(Nv, L)
    e_err = np.sqrt(np.mean((sh.irradiance(Nv, fit.sh) - E_true) ** 2) / np.mean(E_true ** 2))
    l_err = np.linalg.norm(fit.sh - L) / np.linalg.norm(L)
    vis = s.barycentric.vertices
    a_fit = albedo_vertices(model, fit.albedo_coeffs)[vis]
    a_err = np.sqrt(np.mean((a_fit - albedo_true[vis]) ** 2))
    a_mean = np.sqrt(np.mean((model.mean[vis] - albedo_true[vis]) ** 2))
    c_err = np.sqrt(np.mean((fit.albedo_coeffs[:10] - c_true[:10]) ** 2))
    return e_err, l_err, a_err, a_mean, c_err


def bench(levels, repeats: int, sweep: bool) -> None:
    from femtools.fitting.appearance import AppearanceOptions, fit_appearance
    from femtools.fitting.appearance_linear import fit_albedo, fit_lighting
    from femtools.fitting.appearance_pixels import pixel_samples
    from femtools.geometry.camera import Camera
    from femtools.geometry.raycast import Renderer

    V, F, model = levels["full"]
    Bs = model.basis.astype(np.float64) * model.std
    p = np.linalg.lstsq(Bs, model.mean.ravel(), rcond=None)[0]
    off = np.linalg.norm(model.mean.ravel() - Bs @ p) / np.linalg.norm(model.mean)
    print(f"albedo model: {model.n_vertices} vertices, M = {model.n_components}; the mean lies "
          f"{100 * off:.1f} % outside the components' span; its in-span part is |c| = {np.linalg.norm(p):.1f}")
    rng = np.random.default_rng(0)
    c_true = rng.standard_normal(model.n_components)
    albedo_true = model.synthesize(c_true)
    kinect = Camera.kinect_v1()
    header = (f"{'case':<16} {'order':>5} {'image':<12} {'pixels':>6} {'samples':>8} {'light':>7} "
              f"{'albedo':>7} {'alternation':>19} {'E err':>7} {'l err':>7} {'a err':>15} {'c err':>6}")
    for order in ORDERS:
        big, small, mask = _images(V, F, albedo_true, order, rng)
        L = _light(order)
        o = AppearanceOptions(order=order)
        print()
        print(header)
        for case, level, cam, imgs, m in (
                ("full @ 640x480", levels["full"], kinect, big, None),
                ("full @ 160x120", levels["full"], kinect.scaled(0.25), small, mask),
                ("2K @ 160x120", levels.get("2K"), kinect.scaled(0.25), small, mask)):
            if level is None:
                continue
            Vc, Fc, mc = level
            out = Renderer(cam, Fc).cast(Vc, _pose())
            a_true = mc.synthesize(c_true)
            for name, img in imgs.items():
                t_s, s = _median_ms(lambda: pixel_samples(out, Fc, img, mask=m), repeats)
                t_l, lf = _median_ms(lambda: fit_lighting(s, order, albedo=mc.mean), repeats)
                t_a, _ = _median_ms(lambda: fit_albedo(s, mc, lighting=lf.coeffs, prior_weight=o.prior_weight),
                                    repeats)
                best = {}
                t_f, fit = _median_ms(lambda: fit_appearance(s, mc, o), repeats, best)
                e_err, l_err, a_err, a_mean, c_err = _errors(fit, s, mc, c_true, L, a_true)
                print(f"{case:<16} {order:>5} {name:<12} {s.n_pixels:>6} {t_s:>8.1f} {t_l:>7.1f} {t_a:>7.1f} "
                      f"{t_f:>7.1f} ({best['ms']:.0f}, {fit.passes}) {e_err:>7.4f} {l_err:>7.4f} {a_err:>7.4f} ({a_mean:.3f}) "
                      f"{c_err:>6.3f}")
        if not sweep:
            continue
        print(f"\nprior_weight sweep (order {order}, sensor image): albedo RMS error, c err, passes")
        sweeps = [("full @ 640x480", levels["full"], kinect, big["sensor"], None)]
        if "2K" in levels:
            sweeps.append(("2K @ 160x120", levels["2K"], kinect.scaled(0.25), small["sensor"], mask))
        for case, (Vc, Fc, mc), cam, img, m in sweeps:
            s = pixel_samples(Renderer(cam, Fc).cast(Vc, _pose()), Fc, img, mask=m)
            for lam in (0.0, 1e-7, 1e-6, 1e-5, 1e-4):
                fit = fit_appearance(s, mc, replace(o, prior_weight=lam, alternations=10))
                _, _, a_err, _, c_err = _errors(fit, s, mc, c_true, L, mc.synthesize(c_true))
                print(f"  {case:<16} {lam:>7.0e}  {a_err:.4f}  {c_err:.3f}  {fit.passes}")
        out = Renderer(kinect, F).cast(V, _pose())
        for max_pixels in (None, 8000, 4000):
            s = pixel_samples(out, F, big["sensor"], max_pixels=max_pixels)
            best = {}
            t_f, fit = _median_ms(lambda: fit_appearance(s, model, o), repeats, best)
            e_err, l_err, a_err, _, c_err = _errors(fit, s, model, c_true, L, albedo_true)
            print(f"max_pixels {max_pixels} (full @ 640x480, sensor): {s.n_pixels} pixels, alternation "
                  f"{t_f:.1f} ms (best {best['ms']:.1f}), E err {e_err:.4f}, a err {a_err:.4f}, c err {c_err:.3f}")
        sp = pixel_samples(out, F, big["clean"], shading="pixel")
        fit = fit_appearance(sp, model, replace(o, shading="pixel"))
        e_err, l_err, a_err, _, c_err = _errors(fit, sp, model, c_true, L, albedo_true)
        print(f"pixel shading on the clean (Gouraud) render: E err {e_err:.4f}, l err {l_err:.4f}, "
              f"a err {a_err:.4f}, c err {c_err:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("build", nargs="?", default="out", type=Path)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sweep", action="store_true")
    args = ap.parse_args()
    if not (args.build / "model").is_dir():
        raise SystemExit(f"{args.build}: no model; make a build with `.venv/bin/femtools build /tmp/apbuild`")
    bench(_load(args.build), max(args.repeats, 1), args.sweep)


if __name__ == "__main__":
    main()
