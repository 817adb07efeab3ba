"""Peer benchmark (issue 9): eos's ``fit_shape_and_pose`` beside femtools' stage-1 fit, same 2-D landmarks.

Usage::

    .venv/bin/python benchmarks/bench_fit_eos.py [--build out] [--frames DIR] [--n-frames 8] [--seed 2]
                                                 [--level full] [--repeat 3] [--eos-iterations 5]
                                                 [--synth NAME=VALUE ...]

Needs ``eos-py`` (``pip install eos-py``; the script says so and exits 0 without it).

eos (Patrik Huber's 3D Morphable Model fitter) fits a *linear* shape model and expression model to 2-D
landmarks under a *scaled-orthographic* camera, alternating a linear pose estimate, the front-facing
contour, the occluding-edge contour and two regularised linear solves. It has no depth term. femtools'
stage 1 (:func:`femtools.fitting.landmarks_depth.fit_landmarks_depth`) fits the *bilinear* model with a
calibrated *perspective* camera by Levenberg-Marquardt, with or without the depth map.

The eos model (:func:`eos_model`) is built from the femtools model of ``--level``, so both fit the same
shape space, to first order:

- identity: an eos ``PcaModel`` with mean ``S(mu_alpha, mu_beta)`` and, as basis, the identity map at the
  mean expression ``dS/dalpha = C x3 mu_beta`` (exactly linear in ``alpha`` at fixed ``beta``) with its
  columns scaled by ``sigma_alpha``, orthonormalised by an SVD ``U s V^T``; eigenvalues ``s^2``. eos's
  standard-normal coefficients are then ``V^T (alpha - mu_alpha) / sigma_alpha``: the femtools prior
  ``N(mu_alpha, diag sigma_alpha^2)`` exactly.
- expression: a second ``PcaModel`` (eos's PCA expression model), mean 0, from ``dS/dbeta = C x2 mu_alpha``
  and ``sigma_beta`` the same way. eos adds the two, so its model is the first-order expansion of the
  bilinear model about the prior means; the cross term ``(alpha - mu_alpha) x (beta - mu_beta)`` is what it
  cannot represent (row "eos model at the true parameters").
- landmarks: a ``LandmarkMapper`` file maps the 49 inner landmark names (``1``..``49``, the order of the
  ``inner49_contour17`` scheme) to the ``semantics.landmarks`` vertices.
- contours: ``ContourLandmarks`` names ``50``..``57`` (iBUG jaw 1-8, subject's right)
  and ``59``..``66`` (iBUG 10-17, left); the chin (``58``, iBUG 9) is on both sides, since femtools has no
  fixed chin vertex (its chin is a contour line). ``ModelContour``: every vertex of the contour lines of
  that side plus the chin line (eos picks, for each contour landmark, the nearest projected candidate of
  the side facing the camera). ``EdgeTopology`` from the triangles, 1-based with 0 marking a boundary edge
  as eos's ``generate-edge-topology.py`` writes it (for the occluding-edge fit of the side turned away).
  Three eos variants (:data:`CONTOUR_MODES`): inner landmarks only; plus the front-facing contour (an edge
  topology without interior edges switches the occluding-edge term off); plus both contour terms, eos's
  full ``fit_shape_and_pose``.
- priors: eos's linear solves minimise ``|A c - u|^2 / 3 px^2 + lambda |c|^2`` (the detector sigma sqrt(3) px
  is fixed in the Python binding); femtools minimises ``|r|^2 / sigma_lm^2 + |c|^2`` (``sigma_lm`` = 2 px at
  640 wide, ``lambda_id = lambda_exp = 1``). ``lambda = 3 / sigma_lm^2`` (0.75 at 640x480) is therefore
  femtools' prior; eos's default 30 pulls 40x harder towards the mean face. Both are run.

Frames: ``femtools synth-frames`` of ``--build`` (default preset: Kinect v1 noise, 640x480, landmarks with
1.5 px noise, independent person, expression and pose per frame within +-60 degrees of yaw), written to
a temporary folder, or ``--frames`` (an existing synth-frames output; its first sequence). Landmarks
missing in a frame (hidden or off the image) are left out for every method alike.

Error: per-vertex distance over the face region (:attr:`femtools.fitting.build.FitLevel.face_region`)
between the fitted shape *in the model frame* and the true posed vertices, after the least-squares
similarity (rotation, translation, uniform scale; Umeyama) over that region; median and p95 pooled over
the frames. A scaled-orthographic camera fixes neither depth nor absolute size, so this is the measure
both share. ``scale`` is the mean Procrustes scale (1 = the fitted face has the true size); ``posed`` is
femtools' own error with its fitted pose and no alignment (eos has no metric pose). Time: wall time of
the fit call, minimum over ``--repeat`` per frame (the machine is shared), median over the frames; eos's
model is built once beforehand (set-up time printed).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import _blas  # benchmarks/_blas.py, beside this script


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--build", default="out", help="a finished femtools build (default: out)")
    p.add_argument("--frames", default=None, help="an existing synth-frames output (default: synthesised)")
    p.add_argument("--n-frames", type=int, default=8)
    p.add_argument("--seed", type=int, default=2, help="synth-frames seed (2: yaw -11, +51, +29, -35, +13, +7, "
                                                       "+34, -37 deg)")
    p.add_argument("--synth", action="append", default=[], metavar="NAME=VALUE",
                   help="a synth-frames option for the frames (flat name, e.g. landmarks_noise_px=0); repeatable")
    p.add_argument("--level", default="full", help="model level for every method: full, 8000, 4000, 2000")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--eos-iterations", type=int, default=5, help="eos num_iterations (its default: 5)")
    _blas.add_option(p)
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
_blas.limit(ARGS)

import numpy as np  # noqa: E402

#: names of the 66 points of the inner49_contour17 scheme as given to eos (1-based, as in its mapping files)
INNER = [str(i + 1) for i in range(49)]
CONTOUR = [str(50 + i) for i in range(17)]
RIGHT = CONTOUR[:9]   # iBUG jaw 1-8 (subject's right) and the chin
LEFT = CONTOUR[8:]    # the chin and iBUG 10-17


@dataclass(frozen=True, eq=False)
class EosSetup:
    """An eos model made from a femtools level, with its landmark and contour definitions."""

    model: object
    mapper: object
    contour_landmarks: object
    model_contour: object
    edge_topology: object
    no_edges: object              # one boundary edge: eos's occluding-edge term then finds nothing
    identity_basis: np.ndarray    # (3n, K_id) dS/dalpha at mu_beta, mm per unit alpha
    expression_basis: np.ndarray  # (3n, K_exp) dS/dbeta at mu_alpha
    mean: np.ndarray              # (3n,) S(mu_alpha, mu_beta), mm
    seconds: float


def edge_topology(F: np.ndarray):
    """eos ``EdgeTopology`` of triangles ``F (m, 3)``: per edge its two faces (1-based; ``[0, f]`` on the
    boundary, as eos skips edges whose first face is 0) and its two vertices (1-based)."""
    import eos

    F = np.asarray(F, dtype=np.int64)
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [0, 2]], F[:, [1, 2]]]), axis=1)
    face = np.tile(np.arange(1, len(F) + 1), 3)
    order = np.lexsort((E[:, 1], E[:, 0]))
    E, face = E[order], face[order]
    edges, first, count = np.unique(E, axis=0, return_index=True, return_counts=True)
    adj = np.zeros((len(edges), 2), np.int64)
    inner = count >= 2  # a non-manifold edge keeps its first two faces
    adj[:, 1] = face[first]
    adj[inner, 0], adj[inner, 1] = face[first[inner]], face[first[inner] + 1]
    return eos.morphablemodel.EdgeTopology(adj.tolist(), (edges + 1).tolist())


def _pca(basis: np.ndarray, sigma: np.ndarray, mean: np.ndarray, triangles: list):
    """eos ``PcaModel`` of the Gaussian ``mean + basis (p - mu)``, ``p ~ N(mu, diag sigma^2)``."""
    import eos

    U, s, _ = np.linalg.svd(basis * sigma, full_matrices=False)
    return eos.morphablemodel.PcaModel(mean.astype(np.float32), U.astype(np.float32), (s ** 2).astype(np.float32),
                                       triangles)


def eos_model(level, workdir: Path) -> EosSetup:
    """The eos model, landmark mapper and contour definitions of a femtools level (module docstring)."""
    import eos

    t0 = time.perf_counter()
    m, sem = level.model, level.semantics
    tri = np.asarray(m.faces).tolist()
    mean = m.synthesize(m.mu_alpha, m.mu_beta).ravel()
    A = m.identity_basis(m.mu_beta)
    B = m.expression_basis(m.mu_alpha)
    shape = _pca(A, m.sigma_alpha, mean, tri)
    expression = _pca(B, m.sigma_beta, np.zeros_like(mean), tri)
    model = eos.morphablemodel.MorphableModel(shape, expression, color_model=eos.morphablemodel.PcaModel(),
                                              vertex_definitions=None)
    # eos reads its definitions only from files: a TOML mapping (ibug_to_sfm.txt's layout) and a JSON contour
    mapping = workdir / "femtools_to_eos.txt"
    lines = ["[landmark_mappings]"] + [f"{n} = {int(v)}" for n, v in zip(INNER, sem.landmarks)]
    lines += ["[contour_landmarks]", f"right = [{', '.join(RIGHT)}]", f"left = [{', '.join(LEFT)}]"]
    mapping.write_text("\n".join(lines) + "\n")
    contours = [np.asarray(c, np.int64) for c in sem.contours]
    side = {"right_contour": np.unique(np.concatenate(contours[:9])).tolist(),
            "left_contour": np.unique(np.concatenate(contours[8:])).tolist()}
    contour_json = workdir / "femtools_model_contours.json"
    contour_json.write_text(json.dumps({"model_contour": side}))
    return EosSetup(model=model, mapper=eos.core.LandmarkMapper(str(mapping)),
                    contour_landmarks=eos.fitting.ContourLandmarks.load(str(mapping)),
                    model_contour=eos.fitting.ModelContour.load(str(contour_json)),
                    edge_topology=edge_topology(m.faces),
                    no_edges=eos.morphablemodel.EdgeTopology([[0, 1]], [[1, 2]]), identity_basis=A, expression_basis=B, mean=mean,
                    seconds=time.perf_counter() - t0)


def eos_landmarks(L: np.ndarray, contours: bool) -> list:
    """eos ``Landmark`` list of the frame's 66 points (missing ones left out; contour ones if ``contours``)."""
    import eos

    names = INNER + CONTOUR if contours else INNER
    return [eos.core.Landmark(n, np.asarray(L[i], np.float32)) for i, n in enumerate(names) if np.isfinite(L[i]).all()]


#: eos contour variants: the 66 points and which of eos's two contour terms run
CONTOUR_MODES = {"none": "49 inner", "front": "49 inner + front contour",
                 "both": "49 inner + front contour + occluding edges"}


def fit_eos(setup: EosSetup, frame, *, contour: str, lam: float, iterations: int):
    """One eos fit, ``contour`` one of :data:`CONTOUR_MODES`: ``(eos Mesh (model frame, mm), RenderingParameters)``.

    ``"front"`` gives eos an edge topology without interior edges, so its occluding-edge term finds no
    boundary and only the front-facing contour (``ModelContour``) runs.
    """
    import eos

    lms = eos_landmarks(frame.landmarks, contour != "none")
    w, h = frame.color_camera.width, frame.color_camera.height
    if contour == "none":
        mesh, pose, _, _ = eos.fitting.fit_shape_and_pose(setup.model, lms, setup.mapper, w, h,
                                                          num_iterations=iterations, lambda_identity=lam,
                                                          lambda_expressions=lam)
    else:
        edges = setup.edge_topology if contour == "both" else setup.no_edges
        mesh, pose, _, _ = eos.fitting.fit_shape_and_pose(
            setup.model, lms, setup.mapper, w, h, edges, setup.contour_landmarks, setup.model_contour,
            num_iterations=iterations, lambda_identity=lam, lambda_expressions=lam)
    return mesh, pose


def similarity_errors(V: np.ndarray, V_true: np.ndarray, region: np.ndarray) -> tuple[np.ndarray, float]:
    """Distances (mm) over ``region`` after the least-squares similarity of ``V`` onto ``V_true``, and its scale."""
    from femtools.solvers.rigid import umeyama

    T = umeyama(V[region], V_true[region], scale=True)
    return np.linalg.norm(T.apply(V[region]) - V_true[region], axis=1), T.s


def timed(fn, repeat: int):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def load_frames(args, build: Path, tmp: Path):
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    src = Path(args.frames) if args.frames else tmp / "frames"
    if not args.frames:
        extra = dict(kv.split("=", 1) for kv in args.synth)
        synth_frames_stage(build, src, preset_options("default", **{"n_sequences": 1, "n_frames": args.n_frames,
                                                                    "seed": args.seed, "motion": "independent",
                                                                    "qa": False, **extra}))
    seq = read_synth_frames(src).sequences[0]
    frames = list(seq.frames())[: args.n_frames]
    return frames, seq.truth(), np.asarray(seq.vertices(), np.float64)[: len(frames)]


def main(args) -> int:
    if importlib.util.find_spec("eos") is None:
        print("bench_fit_eos: eos-py is not installed, nothing to compare; install it with "
              "`.venv/bin/pip install eos-py` (or the bench extra) and run again.", file=sys.stderr)
        return 0
    import eos  # noqa: F401  (fail here, not mid-table, if the binary does not load)

    from femtools.fitting.build import load_fit_build
    from femtools.fitting.energies import FitTermsOptions
    from femtools.fitting.landmarks_depth import LandmarksDepthOptions, fit_landmarks_depth

    build = Path(args.build)
    fb = load_fit_build(build, albedo=False)
    lvl = fb.level(args.level)
    m, sem, region = lvl.model, lvl.semantics, lvl.face_region
    with tempfile.TemporaryDirectory(prefix="bench_eos_") as tmp:
        tmp = Path(tmp)
        frames, truth, V_all = load_frames(args, build, tmp)
        if V_all.shape[1] == fb.full.n_vertices and lvl.n_vertices != fb.full.n_vertices:
            V_all = V_all[:, lvl.level_to_full]
        if V_all.shape[1] != lvl.n_vertices:
            print(f"bench_fit_eos: truth has {V_all.shape[1]} vertices, level {lvl.name} {lvl.n_vertices}",
                  file=sys.stderr)
            return 2
        setup = eos_model(lvl, tmp)
        cam = frames[0].color_camera
        lam_f = 3.0 / FitTermsOptions().landmark_sigma_for(cam) ** 2
        yaw = truth["angles_deg"][: len(frames), 1]
        print(f"eos {importlib.metadata.version('eos-py')}; build {build} level {lvl.name}: {m.n_vertices} vertices, "
              f"{m.id_dims} x {m.exp_dims} dims, face region {int(region.sum())} vertices; eos model set-up "
              f"{setup.seconds:.2f} s")
        print(f"{len(frames)} frames {cam.width}x{cam.height}, yaw {', '.join(f'{y:+.0f}' for y in yaw)} deg, distance "
              f"{', '.join(f'{z:.0f}' for z in truth['t'][: len(frames), 2])} mm; landmarks present (of 66): "
              f"{', '.join(str(int(np.isfinite(f.landmarks).all(axis=1).sum())) for f in frames)}; "
              f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")

        it, rep = args.eos_iterations, args.repeat

        def reference(V_of):
            return lambda fr, i: (None, V_of(i), {})

        def eos_run(contour, lam):
            def run(fr, i):
                t, (mesh, pose) = timed(lambda: fit_eos(setup, fr, contour=contour, lam=lam, iterations=it), rep)
                return t, np.asarray(mesh.vertices, np.float64), {"yaw": float(pose.get_yaw_pitch_roll()[0])}
            return run

        def femtools_run(o):
            def run(fr, i):
                t, fit = timed(lambda: fit_landmarks_depth(m, fr, sem, o), rep)
                return t, m.synthesize(fit.alpha, fit.beta), {"fit": fit}
            return run

        methods = {
            "mean face (no fit)": reference(lambda i: m.synthesize(m.mu_alpha, m.mu_beta)),
            "eos model at the true parameters": reference(lambda i: (
                setup.mean + setup.identity_basis @ (truth["alpha"][i] - m.mu_alpha)
                + setup.expression_basis @ (truth["beta"][i] - m.mu_beta)).reshape(-1, 3)),
        }
        for contour, label in CONTOUR_MODES.items():
            for lam, lam_name in ((30.0, "30"), (lam_f, f"{lam_f:.2f}")):
                methods[f"eos, {label}, lambda {lam_name}"] = eos_run(contour, lam)
        methods["femtools, landmarks only (use_depth=False)"] = femtools_run(LandmarksDepthOptions(use_depth=False))
        methods["femtools, landmarks + depth (stage 1)"] = femtools_run(LandmarksDepthOptions())

        rows, per_frame = [], {}
        for name, run in methods.items():
            ts, E, scales, posed, yaw_err, terms, conv = [], [], [], [], [], set(), 0
            for i, fr in enumerate(frames):
                t, V, extra = run(fr, i)
                e, s = similarity_errors(V, V_all[i], region)
                E.append(e)
                scales.append(s)
                if t is not None:
                    ts.append(t)
                if "yaw" in extra:
                    yaw_err.append(abs(extra["yaw"] - yaw[i]))
                if "fit" in extra:
                    fit = extra["fit"]
                    posed.append(np.linalg.norm(fit.vertices(m) - V_all[i], axis=1)[region])
                    terms.update(fit.active_terms)
                    conv += fit.converged
            e = np.concatenate(E)
            per_frame[name] = [float(np.median(x)) for x in E]
            note = f"|yaw error| median {np.median(yaw_err):.1f} deg" if yaw_err else ""
            if terms:
                order = ("landmarks", "contours", "depth", "prior_id", "prior_exp")
                note = ("+".join(sorted(terms, key=lambda n: order.index(n) if n in order else len(order)))
                        + f"; converged {conv}/{len(frames)}")
            rows.append((name, 1e3 * np.median(ts) if ts else np.nan, np.median(e), np.percentile(e, 95),
                         np.mean(scales), np.median(np.concatenate(posed)) if posed else np.nan, note))

    print(f"\n1. shape error over the face region after similarity alignment, pooled over {len(frames)} frames")
    print(f"{'method':<62} {'ms/fit':>7} {'median mm':>9} {'p95 mm':>7} {'scale':>6} {'posed mm':>8}  notes")
    for name, ms, med, p95, s, pm, note in rows:
        print(f"{name:<62} {'-' if np.isnan(ms) else f'{ms:.1f}':>7} {med:9.3f} {p95:7.3f} {s:6.3f} "
              f"{'-' if np.isnan(pm) else f'{pm:.3f}':>8}  {note}")
    print("\n2. median mm per frame (same measure), by true yaw")
    print(f"{'method':<62} " + " ".join(f"{y:+6.0f}" for y in yaw))
    for name, v in per_frame.items():
        print(f"{name:<62} " + " ".join(f"{x:6.2f}" for x in v))
    return 0


if __name__ == "__main__":
    sys.exit(main(ARGS))
