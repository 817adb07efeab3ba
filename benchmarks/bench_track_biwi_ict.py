"""Benchmark of expression tracking on Biwi-format sequences rendered from ICT-FaceKit geometry (issue 10,
"the error on Biwi-format sequences rendered from ICT geometry (model mismatch), with the head-pose error
computed as Biwi defines it").

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_track_biwi_ict.py [--work /tmp/femtools_bench_ict_fit]
        [--frames 60] [--seed 0] [--yaw 40] [--pitch 12] [--roll 8] [--levels 2000,full]
        [--identity first,keyframes] [--keyframes 5] [--smooth 0] [--repeat 3] [--floor-every 10]
        [--synth-build out | --synth-build ""] [--set FLAT=VALUE ...] [--blas-threads 1]

What it does:

1. **Build**: the femtools build of ICT identities of ``benchmarks/ict_fit_case.py`` (cached in
   ``--work/build``, shared with ``bench_fit_ict.py``; a rerun resumes and skips every stage).
2. **Sequence** (cached in ``--work/track_biwi_s<seed>_n<frames>``): one held-out ICT person (all 100
   identity modes from N(0, 1), seed ``8000 + seed``: not a training identity, not the donor, not a
   ``bench_fit_ict`` frame) at 30 fps with a smooth expression trajectory of raw ICT blendshapes
   (:data:`EXPRESSION_CHANNELS`, each ``max ((1 + s(t)) / 2)^2`` of a smooth signal ``s`` of
   ``synth_frames_sample.smooth_signal``) and head motion: a yaw sweep ``--yaw sin(2 pi t / T)`` over the
   sequence (0, +40, 0, -40, 0 deg), smooth pitch within ``--pitch`` and roll within ``--roll``, the head
   0.8-1.0 m away. Rendered by ``ict_fit_case.IctFrameRenderer`` (Kinect v1 colour and depth cameras and
   sensor noise of ``synth-frames``) under one light for the whole sequence (the light options' ranges
   collapsed to one draw); written with ``write_biwi`` (``depth.cal``, ``rgb.cal``, run-length ``.bin``
   depth, RGB PNG, ``frame_NNNNN_pose.txt``) and a landmark file ``landmarks.csv`` (scheme ibug68: the
   kit's 68 vertices, the 17 jaw points on the silhouette, 1.5 px noise, missing where hidden).
3. **Tracking**: ``open_sequence(BIWI_DIR, landmarks=FILE)`` (what ``femtools track BUILD BIWI_DIR OUT
   --landmarks FILE`` reads), then ``track(build, sequence, TrackOptions(level, identity, keyframes))`` at
   each ``--levels`` level with the identity from frame 1 and from K keyframes.
4. **Errors** over every fitted frame:

   * **Head pose as Biwi defines it** (:func:`biwi_head_pose`): the rotation of the head frame and the
     head centre in the **depth** camera, mm. The Biwi release's head frame is aligned with the camera
     axes for a face looking into the camera (its pose files hold near-identity rotations there, and the
     evaluation code's Euler angles are 0 for them), so the head frame is the model frame turned by
     :data:`BIWI_FROM_MODEL` = diag(1, -1, -1) (x the subject's left, y down, z into the head); its origin
     is a fixed model point. **Truth**: the subject's own template centre, the centroid of its neutral
     mesh (Biwi's centre comes from each subject's template), under the true pose. **Estimate**: the
     fitted model-to-colour pose mapped into that frame with the model's head centre
     ``head_centre_model`` (the centroid of the mean shape, as ``synth-frames`` defines it). Reported:
     the rotation error (angle of ``R_est^T R_true``, deg), the absolute yaw, pitch and roll errors of
     the Euler angles the Biwi evaluation code takes (:func:`biwi_angles`), the head-centre error (mm),
     and the centre error at one model point (``head_centre_model`` under both poses: the pose error
     without the fixed offset between the model's centre and the subject's, printed with it), and in a
     second table the signed mean errors (bias) per angle and per centre axis, and the centre error with
     the estimate's own template centre (the centroid of the fitted identity's neutral). Means over the
     frames, as Biwi's evaluation reports them.
   * **Surface**: the distance of every face-region vertex of the tracked full-resolution mesh (the
     tracked parameters on the full model, ``FitLevel.face_region``) to the true posed ICT surface
     (open3d closest point), pooled over the frames (median, p95), and the vertex-to-vertex error (same
     topology on both sides), split at each true vertex into its parts along the true surface normal and
     along the surface (``ict_fit_case.vertex_error_split``). **Model floor** every ``--floor-every`` frames: the true mesh projected
     onto the model (rigid + alpha + beta, known correspondence): the best the model can represent (its
     vertex error split the same way), and
     the pose that projection takes (rotation, centre at the model point against the truth).
   * **Speed**: fps of the tracking (``TrackResult.fps``: per-frame tracking, identity fit and PNG/.bin
     decoding excluded; decoding runs in a second thread), the best of ``--repeat`` passes (the machine
     is shared; the later passes reuse the fitted identity), and the identity fit's seconds.

5. **Comparison** (``--synth-build``, default ``out``; empty to skip): the same numbers on a
   ``femtools synth-frames --biwi`` sequence of that build (the model tracks its own faces: no model
   mismatch) with the same yaw/pitch/roll limits, tracked through its Biwi copy and its landmark file.
   Its head centre is the model's by construction (synth-frames' definition), so both centre columns
   agree there.

BLAS: the tracker's matrices are small; multi-threaded OpenBLAS stalls on the shared 2-core VM, so the
benchmark runs with ``OPENBLAS_NUM_THREADS=1`` unless ``--blas-threads`` says otherwise.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import sys
import time
from pathlib import Path

import _blas  # benchmarks/_blas.py, beside this script


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--work", default="/tmp/femtools_bench_ict_fit", help="cache folder of the ICT build and sequence")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--seed", type=int, default=0, help="seed of the person, trajectories, light and noise")
    p.add_argument("--yaw", type=float, default=40.0, help="yaw sweep amplitude, deg")
    p.add_argument("--pitch", type=float, default=12.0, help="largest |pitch|, deg")
    p.add_argument("--roll", type=float, default=8.0, help="largest |roll|, deg")
    p.add_argument("--levels", default="2000,full")
    p.add_argument("--identity", default="first,keyframes", help="identity modes: first, keyframes")
    p.add_argument("--keyframes", type=int, default=5)
    p.add_argument("--smooth", type=float, default=0.0, help="smooth_beta (smooth_pose = smooth / 10); 0: the paper")
    p.add_argument("--repeat", type=int, default=3, help="tracking passes timed per row (fps: the best)")
    p.add_argument("--floor-every", type=int, default=10, help="model floor on every k-th frame (0: none)")
    p.add_argument("--synth-build", default="out", help="femtools' own build for the synth-frames comparison "
                                                       "('' to skip)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="FLAT=VALUE",
                   help="a TrackOptions option by its flat name, as femtools track --set (repeatable)")
    p.add_argument("--identities", type=int, default=60, help="ICT identities of the model (as bench_fit_ict)")
    p.add_argument("--expressions", type=int, default=29, help="neutral + combined ICT expressions (as bench_fit_ict)")
    _blas.add_option(p)
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
_blas.limit(ARGS)
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

#: Biwi's head frame in model axes: a face looking into the camera (model-to-camera diag(1, -1, -1),
#: femtools.conventions.MODEL_TO_CAMERA_FACING) has the identity rotation, as in the release
BIWI_FROM_MODEL = np.diag([1.0, -1.0, -1.0])
#: raw ICT blendshapes of the expression trajectory, (names moved together, largest weight)
EXPRESSION_CHANNELS = ((("jawOpen",), 0.5), (("mouthSmile_L", "mouthSmile_R"), 0.7),
                       (("browInnerUp_L", "browInnerUp_R"), 0.7), (("eyeBlink_L", "eyeBlink_R"), 0.6),
                       (("mouthPucker",), 0.5), (("browDown_L", "browDown_R"), 0.5), (("mouthFunnel",), 0.4),
                       (("cheekPuff_L", "cheekPuff_R"), 0.4))
FPS = 30.0  # IctFrameRenderer time-stamps frame i at i / 30 s
CASE_VERSION = 1  # bump when the sequence's definition changes (the cache key)


# ------------------------------------------------------------------------------------ Biwi head pose
def biwi_head_pose(R, t, centre_model, depth_to_color):
    """The Biwi head pose of a model-to-colour-camera pose (module docstring).

    Parameters
    ----------
    R : (3, 3) float64
        Model-to-colour-camera rotation (``X_color = R X + t``).
    t : (3,) float64, mm
    centre_model : (3,) float64, mm
        The head centre in model coordinates.
    depth_to_color : Pose
        ``X_color = depth_to_color.apply(X_depth)``.

    Returns
    -------
    rotation : (3, 3) float64
        Head frame to depth camera (identity for a face looking into the camera).
    centre : (3,) float64, mm
        The head centre in the depth camera.
    """
    to_depth = depth_to_color.inverse()
    R, t = np.asarray(R, np.float64), np.asarray(t, np.float64)
    c = to_depth.apply((R @ np.asarray(centre_model, np.float64) + t)[None])[0]
    return to_depth.R @ R @ BIWI_FROM_MODEL, c


def biwi_angles(rotation) -> np.ndarray:
    """``(pitch, yaw, roll)`` deg of a Biwi pose-file rotation, as the Biwi evaluation code takes them.

    The file's three rows form ``R``; with ``M = R^T``: ``pitch = atan2(M21, M22)``, ``yaw =
    -atan2(-M20, sqrt(M21^2 + M22^2))``, ``roll = -atan2(M10, M00)`` (the decomposition ``M = Rz(-roll)
    Ry(-yaw) Rx(pitch)``; 0, 0, 0 for a face looking into the camera).
    """
    M = np.asarray(rotation, np.float64).T
    pitch = np.arctan2(M[2, 1], M[2, 2])
    yaw = -np.arctan2(-M[2, 0], np.hypot(M[2, 1], M[2, 2]))
    roll = -np.arctan2(M[1, 0], M[0, 0])
    return np.degrees([pitch, yaw, roll])


def rotation_error_deg(Ra, Rb) -> float:
    """Angle of ``Ra^T Rb``, deg."""
    c = (np.trace(np.asarray(Ra).T @ np.asarray(Rb)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def angle_errors(est, true) -> np.ndarray:
    """``(3,)`` absolute differences of two angle triples, deg, wrapped to [0, 180]."""
    d = (np.asarray(est) - np.asarray(true) + 180.0) % 360.0 - 180.0
    return np.abs(d)


# --------------------------------------------------------------------------------------- sequence
def trajectories(n: int, seed: int, yaw_deg: float, pitch_deg: float, roll_deg: float,
                 distance_mm=(800.0, 1000.0)) -> dict:
    """Per-frame head angles (deg), distance (mm) and raw ICT blendshape weights (module docstring)."""
    from femtools.rgbd.synth_frames_sample import smooth_signal

    rng = np.random.default_rng([seed, 21])
    t = np.arange(n) / FPS
    T = n / FPS
    lo, hi = distance_mm
    out = {"yaw": yaw_deg * np.sin(2.0 * np.pi * t / T),
           "pitch": pitch_deg * smooth_signal(rng, n, FPS, (0.3, 0.8)),
           "roll": roll_deg * smooth_signal(rng, n, FPS, (0.2, 0.6)),
           "distance": 0.5 * (lo + hi) + 0.5 * (hi - lo) * smooth_signal(rng, n, FPS, (0.1, 0.4)),
           "expression": [dict() for _ in range(n)]}
    for names, top in EXPRESSION_CHANNELS:
        w = top * ((1.0 + smooth_signal(rng, n, FPS, (0.2, 0.9))) / 2.0) ** 2
        for i in range(n):
            for name in names:
                out["expression"][i][name] = float(w[i])
    return out


def person_seed(seed: int) -> int:
    return 8000 + int(seed)


def make_sequence(build, ict, folder: Path, n: int, seed: int, yaw: float, pitch: float, roll: float):
    """Render the sequence into ``folder`` (``seq/`` Biwi, ``landmarks.csv``, ``truth.npz``, ``case.json``)
    unless it already holds it. Returns ``(truth dict, seconds per rendered frame or 0 when cached)``."""
    from ict_fit_case import FrameSpec, IctFrameRenderer, held_out_face

    from femtools.rgbd.biwi import write_biwi
    from femtools.rgbd.landmarks2d import LandmarkTrack, write_landmarks_csv
    from femtools.rgbd.synth_frames_options import LightOptions, SynthFramesOptions

    lines = np.concatenate([np.asarray(c, np.int64) for c in build.full.semantics.contours])
    doc = {"version": CASE_VERSION, "frames": n, "seed": seed, "yaw": yaw, "pitch": pitch, "roll": roll,
           "contours_sha1": hashlib.sha1(lines.tobytes()).hexdigest()}
    rec = folder / "case.json"
    if rec.is_file() and (folder / "truth.npz").is_file() and json.loads(rec.read_text()) == doc:
        t = np.load(folder / "truth.npz")
        return {k: t[k] for k in t.files}, 0.0
    folder.mkdir(parents=True, exist_ok=True)
    traj = trajectories(n, seed, yaw, pitch, roll)
    # one light for the sequence: a draw of synth-frames' light ranges, the ranges then collapsed to it
    # (IctFrameRenderer draws a light per frame from its options)
    r = np.random.default_rng([seed, 22])
    d = LightOptions()
    amb, strength, elev = r.uniform(*d.ambient), r.uniform(*d.strength), r.uniform(5.0, 35.0)
    light = LightOptions(order=d.order, ambient=(amb, amb), strength=(strength, strength), cone_deg=0.0,
                         elevation_deg=elev, tint=0.0)
    renderer = IctFrameRenderer(ict, build.full.semantics, SynthFramesOptions(light=light))
    ps = person_seed(seed)
    nv = build.full.model.n_vertices
    neutral = held_out_face(ict, FrameSpec(index=0, person_seed=ps, yaw_deg=0, pitch_deg=0, roll_deg=0,
                                           distance_mm=0, expression={}))
    centre_subject = neutral[:nv].mean(axis=0)
    t0 = time.perf_counter()
    outs = []
    for i in range(n):
        spec = FrameSpec(index=i, person_seed=ps, yaw_deg=float(traj["yaw"][i]), pitch_deg=float(traj["pitch"][i]),
                         roll_deg=float(traj["roll"][i]), distance_mm=float(traj["distance"][i]),
                         expression=traj["expression"][i])
        outs.append(renderer.render(spec, seed=seed))
    seconds = (time.perf_counter() - t0) / n
    d2c = renderer.depth_to_color
    heads = {i: biwi_head_pose(o["pose"].R, o["pose"].t, centre_subject, d2c) for i, o in enumerate(outs)}
    write_biwi(folder / "seq", [o["frame"] for o in outs], head_poses=heads)
    write_landmarks_csv(folder / "landmarks.csv", LandmarkTrack(
        frames=np.arange(n), points=np.stack([o["frame"].landmarks for o in outs]), scheme="ibug68",
        source=str(folder / "landmarks.csv")))
    truth = {"vertices": np.stack([o["vertices"] for o in outs]).astype(np.float32), "faces": outs[0]["faces"],
             "R": np.stack([o["pose"].R for o in outs]), "t": np.stack([o["pose"].t for o in outs]),
             "centre_subject": centre_subject, "depth_kept": np.array([o["depth_kept"] for o in outs]),
             "landmark_vertices": np.stack([o["landmark_vertices"] for o in outs]),
             "yaw": traj["yaw"], "pitch": traj["pitch"], "roll": traj["roll"], "distance": traj["distance"]}
    np.savez_compressed(folder / "truth.npz", **truth)
    (folder / "expression.json").write_text(json.dumps(traj["expression"]))
    rec.write_text(json.dumps(doc, indent=1))
    return truth, seconds


def make_synth_sequence(build_dir: Path, folder: Path, n: int, seed: int, yaw: float, pitch: float, roll: float):
    """A ``synth-frames --biwi`` sequence of femtools' own build (cached in ``folder``): its one sequence."""
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    o = preset_options("default", n_sequences=1, n_frames=n, seed=seed, qa=False, biwi=True, pose_yaw_deg=yaw,
                       pose_pitch_deg=pitch, pose_roll_deg=roll, pose_distance_mm=(800.0, 1000.0),
                       pose_frequency_hz=(0.2, 0.5))
    key = folder / "bench_options.json"
    want = json.dumps({"build": str(build_dir.resolve()), "options": repr(o)})
    if not (key.is_file() and key.read_text() == want and (folder / "synth_frames.json").is_file()):
        synth_frames_stage(build_dir, folder, o)
        key.write_text(want)
    return read_synth_frames(folder).sequences[0]


# ------------------------------------------------------------------------------------- evaluation
def evaluate(result, model, region, V_true, F_true, R_true, t_true, centre_model, depth_to_color, biwi_true) -> dict:
    """Per-frame errors of one tracked sequence (module docstring) and their summary.

    Parameters
    ----------
    result : TrackResult
    model : BilinearModel
        The full-resolution model (the tracked parameters mean the same on every level).
    region : (n,) bool
        Face-region vertices of ``model``.
    V_true : (N, n', 3) float, mm
        True posed meshes (colour camera); ``F_true (m, 3)`` their triangles. Vertex ``i`` of
        ``model`` is vertex ``i`` of the truth (same topology).
    R_true, t_true : (N, 3, 3), (N, 3) float64
        True model-to-colour-camera poses.
    centre_model : (3,) float64, mm
        The model's head centre (``head_centre_model``).
    depth_to_color : Pose
    biwi_true : list of (rotation (3, 3), centre (3,))
        The pose files, as the Biwi reader returns them.
    """
    from ict_fit_case import VertexErrorSplit, vertex_error_split

    from femtools.geometry.surface import SurfaceQuery

    alpha = result.identity.alpha
    # the fitted person's own template centre: the centroid of its neutral (the training tensor's
    # expression 0), as the truth's is the subject's
    centre_fit = model.synthesize(alpha, model.U_exp[0]).mean(axis=0)
    rows, p2s, v2v, split = [], [], [], []
    for i, ft in enumerate(result.frames):
        if not ft.fitted:
            rows.append(None)
            continue
        Rb, cb = biwi_head_pose(ft.R, ft.t, centre_model, depth_to_color)
        Rt, ct = biwi_true[i]
        # the same model point under both poses: the pose error without the centre-definition offset
        _, c_same = biwi_head_pose(R_true[i], t_true[i], centre_model, depth_to_color)
        _, c_fit = biwi_head_pose(ft.R, ft.t, centre_fit, depth_to_color)
        dang = (biwi_angles(Rb) - biwi_angles(Rt) + 180.0) % 360.0 - 180.0
        V = ft.vertices(model, alpha)[region]
        Vt = np.asarray(V_true[i], np.float64)
        d = np.asarray(SurfaceQuery(Vt, F_true, name="true mesh").closest_points(V).distance)
        p2s.append(d)
        split.append(vertex_error_split(V, Vt, F_true, region))
        v2v.append(split[-1].total)
        rows.append({"frame": int(ft.frame), "status": ft.status, "reason": ft.reason,
                     "rotation_deg": rotation_error_deg(Rb, Rt), "pitch_deg": float(abs(dang[0])),
                     "yaw_deg": float(abs(dang[1])), "roll_deg": float(abs(dang[2])),
                     "signed_pyr_deg": [float(x) for x in dang], "centre_mm": float(np.linalg.norm(cb - ct)),
                     "centre_same_point_mm": float(np.linalg.norm(cb - c_same)),
                     "centre_template_mm": float(np.linalg.norm(c_fit - ct)),
                     "centre_delta_mm": [float(x) for x in cb - ct], "p2s_median_mm": float(np.median(d))})
    ok = [r for r in rows if r is not None]
    P, W, S = np.concatenate(p2s), np.concatenate(v2v), VertexErrorSplit.pooled(split)

    def mean(k):
        return np.mean([r[k] for r in ok], axis=0)
    counts = result.counts()
    return {"per_frame": rows, "fitted": len(ok), "lost": counts["lost"],
            # the first frame starts from its landmarks (status reinit, reason start): not a failure
            "reinit": sum(f.status == "reinit" and f.reason != "start" for f in result.frames),
            "rotation_deg": float(mean("rotation_deg")),
            "rotation_deg_median": float(np.median([r["rotation_deg"] for r in ok])),
            "yaw_deg": float(mean("yaw_deg")), "pitch_deg": float(mean("pitch_deg")), "roll_deg": float(mean("roll_deg")),
            "bias_pyr_deg": [float(x) for x in mean("signed_pyr_deg")],
            "centre_mm": float(mean("centre_mm")), "centre_same_point_mm": float(mean("centre_same_point_mm")),
            "centre_template_mm": float(mean("centre_template_mm")),
            "bias_centre_mm": [float(x) for x in mean("centre_delta_mm")],
            "p2s_median_mm": float(np.median(P)), "p2s_p95_mm": float(np.percentile(P, 95)),
            "v2v_median_mm": float(np.median(W)), "v2v_p95_mm": float(np.percentile(W, 95)),
            "normal_median_mm": float(np.median(S.normal)), "normal_p95_mm": float(np.percentile(S.normal, 95)),
            "tangential_median_mm": float(np.median(S.tangential)),
            "tangential_p95_mm": float(np.percentile(S.tangential, 95)), "fps": float(result.fps()),
            "ms_per_frame_median": float(np.median([f.timings.get("total", np.nan) for f in result.frames])),
            "identity_seconds": float(result.identity_seconds),
            "identity_frames": [int(x) for x in result.identity.frames]}


def model_floor(model, V_true, F_true, R_true, t_true, centre_model, region, every: int) -> dict | None:
    """The model floor (module docstring) on every ``every``-th frame: point-to-surface median and p95
    (mm), and the pose of that projection against the truth (rotation deg, head centre at the model
    point mm), or None when ``every`` is 0."""
    import warnings

    from ict_fit_case import VertexErrorSplit, vertex_error_split

    from femtools.geometry.surface import SurfaceQuery
    from femtools.model.projection import ProjectionWarning, project

    if every <= 0:
        return None
    rows = np.flatnonzero(region)
    ds, rot, cen, split = [], [], [], []
    for i in range(0, len(V_true), every):
        Vt = np.asarray(V_true[i], np.float64)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ProjectionWarning)
            p = project(model, Vt[rows], vertices=rows, rigid=True, max_iter=100)
        P = model.synthesize(p.alpha, p.beta)[rows] @ p.R.T + p.t
        ds.append(np.asarray(SurfaceQuery(Vt, F_true, name="true mesh").closest_points(P).distance))
        split.append(vertex_error_split(P, Vt, F_true, rows))
        rot.append(rotation_error_deg(p.R, R_true[i]))
        cen.append(float(np.linalg.norm(p.R @ centre_model + p.t - R_true[i] @ centre_model - t_true[i])))
    d, S = np.concatenate(ds), VertexErrorSplit.pooled(split)
    return {"p2s_median_mm": float(np.median(d)), "p2s_p95_mm": float(np.percentile(d, 95)),
            "v2v_median_mm": float(np.median(S.total)), "v2v_p95_mm": float(np.percentile(S.total, 95)),
            "normal_median_mm": float(np.median(S.normal)), "normal_p95_mm": float(np.percentile(S.normal, 95)),
            "tangential_median_mm": float(np.median(S.tangential)),
            "tangential_p95_mm": float(np.percentile(S.tangential, 95)),
            "rotation_deg": float(np.mean(rot)), "centre_same_point_mm": float(np.mean(cen)), "frames": len(rot)}


def run_case(name, build, sequence, levels, identities, keyframes, smooth, truth_args, repeat: int = 1,
             sets: dict | None = None) -> list[dict]:
    """Track ``sequence`` at every level x identity mode; one evaluated row each (``sets``: more
    TrackOptions by flat name)."""
    from femtools.options import build_options
    from femtools.tracking.options import TrackOptions
    from femtools.tracking.track import track

    out = []
    for lv in levels:
        for idm in identities:
            o = build_options(TrackOptions, {"level": lv, "identity": idm, "keyframes": keyframes,
                                             "smooth_beta": smooth, "smooth_pose": smooth / 10.0} | (sets or {}))
            t0 = time.perf_counter()
            res = track(build, sequence, o)
            wall = time.perf_counter() - t0
            ev = evaluate(res, build.full.model, np.asarray(build.full.face_region), **truth_args)
            # the machine is shared: fps is the best of `repeat` passes (the later ones with the identity
            # fitted, the same per-frame work), the least disturbed
            fps = [res.fps()] + [track(build, sequence, o, identity=res.identity).fps() for _ in range(repeat - 1)]
            ev.update(case=name, level=lv, identity=idm if idm == "first" else f"K = {keyframes}", wall_s=wall,
                      fps=float(max(fps)), fps_passes=[float(f) for f in fps])
            out.append(ev)
            print(f"  {name} level {lv} identity {ev['identity']}: {ev['fps']:.0f} fps, rotation "
                  f"{ev['rotation_deg']:.2f} deg, centre {ev['centre_mm']:.1f} mm, p2s {ev['p2s_median_mm']:.2f} mm "
                  f"({wall:.1f} s)", flush=True)
    return out


def print_table(rows) -> None:
    cols = ["case", "level", "identity", "fps", "identity s", "rotation deg", "yaw deg", "pitch deg", "roll deg",
            "centre mm", "centre mm (model point)", "p2s median mm", "p2s p95 mm", "v2v median mm", "re-init/lost"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "|".join("---" for _ in cols) + "|")
    for r in rows:
        vals = [r["case"], r["level"], r["identity"], f"{r['fps']:.0f}", f"{r['identity_seconds']:.1f}",
                f"{r['rotation_deg']:.2f}", f"{r['yaw_deg']:.2f}", f"{r['pitch_deg']:.2f}", f"{r['roll_deg']:.2f}",
                f"{r['centre_mm']:.2f}", f"{r['centre_same_point_mm']:.2f}", f"{r['p2s_median_mm']:.2f}",
                f"{r['p2s_p95_mm']:.2f}", f"{r['v2v_median_mm']:.2f}", f"{r['reinit']}/{r['lost']}"]
        print("| " + " | ".join(vals) + " |")
    print()


def main(a) -> int:
    from ict_fit_case import ICT_NPZ, ict_build

    from femtools.datasets.ict import load_ict
    from femtools.fitting.build import load_fit_build
    from femtools.rgbd.biwi import read_biwi
    from femtools.rgbd.open import open_sequence

    if not ICT_NPZ.is_file():
        print(f"ICT-FaceKit light model absent: {ICT_NPZ}", file=sys.stderr)
        return 2
    levels = [s.strip() for s in a.levels.split(",") if s.strip()]
    identities = [s.strip() for s in a.identity.split(",") if s.strip()]
    if any(i not in ("first", "keyframes") for i in identities):
        print("--identity takes first and/or keyframes", file=sys.stderr)
        return 2
    work = Path(a.work)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores (shared with other jobs), python "
          f"{platform.python_version()}, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")
    t0 = time.perf_counter()
    build_dir = ict_build(work, n_identities=a.identities, n_expressions=a.expressions)
    build = load_fit_build(build_dir)
    t_build = time.perf_counter() - t0
    ict = load_ict(ICT_NPZ)
    model = build.full.model
    centre_model = model.synthesize(model.mu_alpha, model.mu_beta).mean(axis=0)
    folder = work / f"track_biwi_s{a.seed}_n{a.frames}"
    truth, t_render = make_sequence(build, ict, folder, a.frames, a.seed, a.yaw, a.pitch, a.roll)
    biwi_dir, lm_file = folder / "seq", folder / "landmarks.csv"
    seq = open_sequence(biwi_dir, landmarks=lm_file)
    d2c = seq[0].depth_to_color
    # the pose files as the Biwi reader returns them are the truth (and must be what was meant)
    biwi_true, reader = [], read_biwi(biwi_dir)
    for i, n in enumerate(seq.numbers):
        hp = reader.head_pose(n)
        want = biwi_head_pose(truth["R"][i], truth["t"][i], truth["centre_subject"], d2c)
        if not (np.allclose(hp.rotation, want[0], atol=1e-7) and np.allclose(hp.center, want[1], atol=1e-5)):
            raise AssertionError(f"frame {n}: pose file disagrees with the rendered pose")
        biwi_true.append((hp.rotation, hp.center))
    ang = np.array([biwi_angles(R) for R, _ in biwi_true])
    offset = float(np.linalg.norm(truth["centre_subject"] - centre_model))
    print(f"build: {build_dir} ({model.n_vertices} vertices, "
          f"{model.id_dims} x {model.exp_dims}; {t_build:.1f} s incl. a resumed or fresh pipeline)")
    print(f"sequence: {biwi_dir} ({len(seq)} frames at {FPS:g} fps, "
          f"{'cached' if t_render == 0 else f'{t_render:.2f} s each to render'}), landmarks {lm_file}; "
          f"Biwi angles from the pose files: yaw {ang[:, 1].min():+.0f}..{ang[:, 1].max():+.0f}, pitch "
          f"{ang[:, 0].min():+.0f}..{ang[:, 0].max():+.0f}, roll {ang[:, 2].min():+.0f}..{ang[:, 2].max():+.0f} deg; "
          f"depth kept {truth['depth_kept'].mean():.2f}; subject's centre {offset:.1f} mm from the model's")
    print(f"femtools track reads the same: .venv/bin/femtools track {build_dir} {biwi_dir} OUT --landmarks "
          f"{lm_file}\n")
    region = np.asarray(build.full.face_region)
    truth_args = dict(V_true=truth["vertices"], F_true=truth["faces"], R_true=truth["R"], t_true=truth["t"],
                      centre_model=centre_model, depth_to_color=d2c,
                      biwi_true=biwi_true)
    sets = dict(x.partition("=")[::2] for x in a.sets)
    rows = run_case("ICT (Biwi)", build, seq, levels, identities, a.keyframes, a.smooth, truth_args, a.repeat, sets)
    floors = {"ICT (Biwi)": model_floor(model, truth["vertices"], truth["faces"], truth["R"], truth["t"], centre_model,
                                        region, a.floor_every)}

    if a.synth_build:
        sb = Path(a.synth_build)
        fb = load_fit_build(sb)
        s = make_synth_sequence(sb, work / f"track_synth_s{a.seed}_n{a.frames}", a.frames, a.seed, a.yaw, a.pitch,
                                a.roll)
        st = s.truth()
        sseq = open_sequence(s.biwi_dir, landmarks=s.frames_dir / "landmarks.csv")
        sd2c = sseq[0].depth_to_color
        c_model = np.asarray(st["head_centre_model"], np.float64)
        sbiwi, sreader, model_axes = [], s.biwi(), 0
        for i, n in enumerate(sseq.numbers):
            hp = sreader.head_pose(n)
            want = biwi_head_pose(st["R"][i], st["t"][i], c_model, sd2c)
            # synth-frames has written the model-to-depth rotation (its head frame the model's axes, a face
            # looking into the camera diag(1, -1, -1)): such a file is turned into Biwi's head frame on read
            R_file = hp.rotation
            if not np.allclose(R_file, want[0], atol=1e-7):
                R_file, model_axes = R_file @ BIWI_FROM_MODEL, model_axes + 1
            if not (np.allclose(R_file, want[0], atol=1e-7) and np.allclose(hp.center, want[1], atol=1e-5)):
                raise AssertionError(f"synth-frames frame {n}: pose file disagrees with its truth")
            sbiwi.append((R_file, hp.center))
        if model_axes:
            print(f"note: {model_axes} of {len(sseq)} synth-frames pose files hold the model-to-depth rotation (a "
                  "frontal face diag(1, -1, -1), Biwi evaluation pitch ~180 deg), not Biwi's head frame; converted")
        Vs = np.asarray(s.vertices(), np.float64)
        sargs = dict(V_true=Vs, F_true=np.asarray(fb.full.model.faces), R_true=st["R"], t_true=st["t"],
                     centre_model=c_model, depth_to_color=sd2c, biwi_true=sbiwi)
        sang = np.array([biwi_angles(R) for R, _ in sbiwi])
        print(f"\nsynth-frames comparison: {s.biwi_dir} ({len(sseq)} frames, build {sb}); Biwi angles yaw "
              f"{sang[:, 1].min():+.0f}..{sang[:, 1].max():+.0f}, pitch {sang[:, 0].min():+.0f}.."
              f"{sang[:, 0].max():+.0f}, roll {sang[:, 2].min():+.0f}..{sang[:, 2].max():+.0f} deg")
        rows += run_case("synth-frames (own model)", fb, sseq, levels, identities, a.keyframes, a.smooth, sargs,
                         a.repeat, sets)
        floors["synth-frames (own model)"] = None  # the model holds its own faces exactly

    print(f"\n## Head pose (Biwi definition) and surface error, {a.frames} frames 640x480, identity fit not counted\n")
    print_table(rows)
    print("Vertex error split at each true vertex (true surface normal), median / p95 mm, beside the model floor\n")
    print("| case | level | identity | v2v | normal | tangential | p2s |")
    print("|---|---|---|---|---|---|---|")
    splits = [(r["case"], r["level"], r["identity"], r) for r in rows]
    splits += [(k, "full", "floor", f) for k, f in floors.items() if f is not None]
    for case, lv, idm, r in splits:
        print(f"| {case} | {lv} | {idm} | " + " | ".join(f"{r[k + '_median_mm']:.2f} / {r[k + '_p95_mm']:.2f}"
                                                        for k in ("v2v", "normal", "tangential", "p2s")) + " |")
    print()
    print("Signed mean errors (estimate - truth): Biwi pitch, yaw, roll (deg) and head centre x, y, z (mm, depth "
          "camera: x right, y down, z away)\n")
    print("| case | level | identity | pitch | yaw | roll | centre x | centre y | centre z | centre mm (fitted template) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        b, c = r["bias_pyr_deg"], r["bias_centre_mm"]
        print(f"| {r['case']} | {r['level']} | {r['identity']} | {b[0]:+.2f} | {b[1]:+.2f} | {b[2]:+.2f} | {c[0]:+.2f} | "
              f"{c[1]:+.2f} | {c[2]:+.2f} | {r['centre_template_mm']:.2f} |")
    print()
    for k, f in floors.items():
        if f is not None:
            print(f"model floor, {k} ({f['frames']} frames, every {a.floor_every}th: the true mesh projected onto the "
                  f"model, rigid + alpha + beta, known correspondence): point-to-surface median {f['p2s_median_mm']:.2f} "
                  f"mm, p95 {f['p2s_p95_mm']:.2f} mm; its pose: rotation {f['rotation_deg']:.2f} deg, centre at the "
                  f"model point {f['centre_same_point_mm']:.2f} mm")
    res = work / f"results_track_biwi_s{a.seed}_n{a.frames}.json"
    res.write_text(json.dumps({"rows": rows, "floors": floors, "args": vars(a)}, indent=1))
    print(f"results: {res}")
    return 0


if __name__ == "__main__":
    sys.exit(main(ARGS))
