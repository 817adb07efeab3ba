"""Expression tracking (femtools.tracking) on ``femtools synth-frames`` sequences with known truth:
the per-frame Jacobians against finite differences, a smooth sequence tracked within measured
bounds, lost frames re-initialised, gaps tracked across, frames of changing size refused, the
stage's files written atomically and read back, the CLI and the batch entry point.

One small build (the ``small`` pipeline preset, ~3K vertices, levels 2000/1000/500) and one
160x120 sequence per module (~30 s), then about a second per tracked sequence.
"""

from dataclasses import replace

import numpy as np
import pytest

from femtools.errors import InputError, OptionsError
from femtools.tracking.identity import Identity
from femtools.tracking.options import TrackOptions
from femtools.tracking.tracker import Tracker

N_FRAMES = 10


@pytest.fixture(scope="module")
def build(small_build):
    """The session's small build (conftest.small_build): the tracker only reads it."""
    return small_build


@pytest.fixture(scope="module")
def fit_build(build):
    from femtools.fitting.build import load_fit_build

    return load_fit_build(build)


@pytest.fixture(scope="module")
def seq(build, tmp_path_factory):
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    out = tmp_path_factory.mktemp("track_frames") / "frames"
    synth_frames_stage(build, out, preset_options("small", qa=False, n_frames=N_FRAMES, seed=5, biwi=True))
    s = read_synth_frames(out).sequences[0]
    return dict(dir=s.frames_dir, root=out, biwi=s.biwi_dir, frames=list(s.frames()), truth=s.truth(),
                V=np.asarray(s.vertices(), np.float64))


def _rot_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


def _true_identity(truth):
    return Identity(alpha=truth["alpha"][0], albedo_coeffs=truth["albedo_coeffs"][0], method="truth", frames=(),
                    R=(), t=(), beta=(), sh=())


def _errors(fit_build, seq, i, ft, alpha):
    full, tr = fit_build.full, seq["truth"]
    reg = full.face_region
    posed = np.linalg.norm(ft.vertices(full.model, alpha) - seq["V"][i], axis=1)[reg].mean()
    a = tr["alpha"][i]
    expr = np.linalg.norm(full.model.synthesize(a, ft.beta) - full.model.synthesize(a, tr["beta"][i]), axis=1)[reg]
    return posed, expr.mean(), _rot_deg(ft.R, tr["R"][i]), float(np.linalg.norm(ft.t - tr["t"][i]))


# ------------------------------------------------------------------------------------ Jacobians
def test_frame_lookups_project_as_the_camera_and_miss_behind_it():
    """The per-vertex depth and colour lookups project through Camera.projection: a point behind
    the camera has no depth and no colour (the hand-written division sampled its mirror image)."""
    from femtools.geometry.camera import Camera, Pose
    from femtools.tracking.rig import FrameData

    cam = Camera(fx=100.0, fy=100.0, cx=15.5, cy=11.5, width=32, height=24)
    rgb = np.zeros((24, 32, 3))
    rgb[..., 0] = np.arange(32)[None, :] / 32.0
    fd = FrameData(cam, cam, np.full((24, 32), 500.0), rgb, Pose(), Pose())
    X = np.array([[10.0, -5.0, 500.0], [0.0, 0.0, -500.0], [0.0, 0.0, 0.0]])
    q, c = fd.depth_points(X), fd.colors(X)
    np.testing.assert_allclose(q[0], X[0], atol=1e-9)
    np.testing.assert_allclose(c[0, 0], cam.project(X[:1])[0, 0] / 32.0, atol=1e-12)
    assert np.isnan(q[1:]).all() and np.isnan(c[1:]).all()


def test_track_problem_jacobians_match_finite_differences(fit_build, seq):
    """Every block's analytic Jacobian (landmarks, depth, colour, priors, temporal prior) in the
    increment (w, dt, dbeta) against central differences of the residuals along retract."""
    from femtools.geometry.rotations import rotvec_matrix
    from femtools.tracking.problem import Prediction, TrackProblem
    from femtools.tracking.rig import ExpressionRig, FrameData

    tr = seq["truth"]
    level = fit_build.level(2000)
    rig = ExpressionRig(level, tr["alpha"][0], tr["albedo_coeffs"][0])
    fr = seq["frames"][1]
    fd = FrameData.from_frame(fr)
    rng = np.random.default_rng(0)
    R0, t0, b0 = tr["R"][1], tr["t"][1], tr["beta"][1]
    S = rig.shape(b0)
    X = S @ R0.T + t0
    N = rig.normals(S) @ R0.T
    v = np.flatnonzero((np.einsum("ij,ij->i", N, X) < 0) & rig.face_region)[::5]
    q = X[v] + rng.normal(scale=1.0, size=(len(v), 3))
    lv = rig.landmarks[:20]
    uv = fr.color_camera.project(X[lv]) + rng.normal(size=(20, 2))
    color = {"vertices": v, "shading": rng.uniform(0.2, 0.8, (len(v), 3)), "weight": 100.0, "loss": "linear",
             "scale": 1.0}
    pred = Prediction(R=rotvec_matrix(np.array([0.01, -0.02, 0.005])) @ R0, t=t0 + 1.0, beta=b0 + 0.01, w_beta=2.0,
                      w_pose=3.0, sigma_rad=0.02, sigma_mm=2.0)
    for beta_fixed in (None, b0):
        p = TrackProblem(rig, fr.color_camera, lv, uv, v, q, N[v], w_landmark=1.0, w_depth=1.0, depth_loss="linear",
                         depth_scale=1.0, lambda_exp=1.0, beta_fixed=beta_fixed, prediction=pred, color=color,
                         frame=fd, R0=R0)
        x = np.concatenate([[0.003, -0.002, 0.001], t0 + 0.5, b0 + 0.02])[:p.n_params]
        names = [b.name for b in p.blocks(x)]
        assert names[:3] == ["landmarks", "depth", "color"] and "smooth_pose" in names
        for b in p.blocks(x, jacobian=True):
            J = np.zeros((b.r.size, p.n_params))
            J[:, b.cols if b.cols is not None else slice(None)] = b.J
            num = np.zeros_like(J)
            smooth = np.ones_like(J, dtype=bool)
            for j in range(p.n_params):
                h = 1e-6 if j < 3 else 1e-5
                e = np.zeros(p.n_params)
                e[j] = h
                rp = next(c.r for c in p.blocks(p.retract(x, e), False) if c.name == b.name)
                rm = next(c.r for c in p.blocks(p.retract(x, -e), False) if c.name == b.name)
                num[:, j] = (rp - rm) / (2 * h)
                # the bilinear image is piecewise smooth: skip samples whose step crossed a pixel edge
                # (forward and backward differences disagree there)
                smooth[:, j] = np.abs(rp + rm - 2 * b.r) <= 1e-3 * np.abs(rp - rm) + 1e-12
            # the pose prior's rotation Jacobian is the identity, exact at the prediction only
            tol = 0.05 if b.name == "smooth_pose" else 1e-4
            scale = np.abs(num).max() + 1e-12
            assert smooth.mean() > 0.98, (b.name, smooth.mean())
            err = np.abs(J - num)[smooth]
            assert err.max() <= tol * scale, (b.name, err.max(), scale)


# ------------------------------------------------------------------------------------ tracking
def test_smooth_sequence_is_tracked_within_measured_bounds(fit_build, seq):
    """Measured on this sequence (seed 5): posed error 0.7-1.0 mm, expression 0.38-0.70 mm, rotation
    0.36-1.0 deg; the translation of the model origin absorbs the first frame's identity error (a
    constant 2.8-3.3 mm here). The bounds leave about 50% headroom."""
    tr = Tracker(fit_build, TrackOptions())
    rows = []
    for i, fr in enumerate(seq["frames"]):
        ft = tr.push(fr)
        assert ft.status == ("reinit" if i == 0 else "tracked"), (i, ft.status, ft.reason)
        rows.append(_errors(fit_build, seq, i, ft, tr.identity.alpha))
        assert ft.n_depth_pairs > 100 and ft.landmark_rms_px < 2.0
        assert set(ft.timings) >= {"associate", "rigid", "solve", "lighting", "total"}
        assert np.isfinite(ft.sh).all()
    r = np.array(rows)
    assert tr.identity.method == "first" and tr.identity.frames == (seq["frames"][0].index,)
    assert r[:, 0].max() < 1.5 and r[:, 1].max() < 1.0, r
    assert r[:, 2].max() < 1.5 and r[:, 3].max() < 5.0, r


def test_true_identity_and_smoothness(fit_build, seq):
    """With the true identity given, the expression error stays in the same band; the temporal
    prior lowers the frame-to-frame vertex acceleration (jitter) of the tracked meshes."""
    jitter = {}
    for w in (0.0, 20.0):
        tr = Tracker(fit_build, TrackOptions(smooth_beta=w, smooth_pose=w / 10), identity=_true_identity(seq["truth"]))
        Vs = []
        for i, fr in enumerate(seq["frames"]):
            ft = tr.push(fr)
            _, expr, _, _ = _errors(fit_build, seq, i, ft, seq["truth"]["alpha"][0])
            assert expr < 0.9
            Vs.append(fit_build.full.model.synthesize(seq["truth"]["alpha"][0], ft.beta))
        V = np.array(Vs)[:, fit_build.full.face_region]
        jitter[w] = float(np.linalg.norm(V[2:] - 2 * V[1:-1] + V[:-2], axis=2).mean())
    assert jitter[20.0] < 0.8 * jitter[0.0], jitter


def test_lost_frames_are_flagged_and_reinitialised(fit_build, seq):
    frames = seq["frames"]
    tr = Tracker(fit_build, TrackOptions(), identity=_true_identity(seq["truth"]))
    for fr in frames[:3]:
        tr.push(fr)
    # too few landmarks: lost, not fitted; the next frame starts again from its landmarks
    L = np.array(frames[3].landmarks)
    L[4:] = np.nan
    lost = tr.push(replace(frames[3], landmarks=L, max_missing_landmarks=1.0))
    assert lost.status == "lost" and lost.reason == "landmarks" and not lost.fitted and lost.n_landmarks == 4
    back = tr.push(frames[4])
    assert back.status == "reinit" and back.reason == "lost"
    posed, expr, rot, t = _errors(fit_build, seq, 4, back, seq["truth"]["alpha"][0])
    assert posed < 1.8 and rot < 1.5
    # a wrong state (the head 80 mm off its prediction): the checks fail and the frame is re-fitted
    for h in tr._history:
        h.t = h.t + np.array([80.0, 0.0, 0.0])
    ft = tr.push(frames[5])
    assert ft.status == "reinit" and ft.reason in ("landmark_rms", "depth_rms", "depth_fraction"), ft.reason
    posed, expr, rot, t = _errors(fit_build, seq, 5, ft, seq["truth"]["alpha"][0])
    assert posed < 1.8 and t < 2.0
    assert tr.push(frames[6]).status == "tracked"


def test_every_frame_failing_its_checks_is_lost_and_counted(fit_build, seq):
    from femtools.tracking.options import LostOptions
    from femtools.tracking.track import track

    o = TrackOptions(lost=LostOptions(landmark_rms_px=1e-6))
    r = track(fit_build, seq["frames"][:4], o, identity=_true_identity(seq["truth"]))
    assert r.counts() == {"tracked": 0, "reinit": 0, "lost": 4}
    assert r.summary()["lost"] == 4 and all(f.reason == "landmark_rms" for f in r.frames)


def test_gaps_are_tracked_across_and_noted(fit_build, seq):
    from femtools.rgbd.frame import FrameSequence
    from femtools.tracking.track import track

    frames = {f.index: f for f in seq["frames"]}
    keep = [0, 1, 2, 5, 6, 9]  # gaps 3-4 and 7-8
    s = FrameSequence(keep, lambda n: frames[n], source="gappy")
    r = track(fit_build, s, TrackOptions(), identity=_true_identity(seq["truth"]))
    assert [f.gap for f in r.frames] == [0, 0, 0, 2, 0, 2]
    assert r.gaps == ((3, 4), (7, 8)) and r.summary()["gaps"] == 2 and r.summary()["missing_frames"] == 4
    assert [f.status for f in r.frames] == ["reinit"] + ["tracked"] * 5
    for f in r.frames:
        posed, *_ = _errors(fit_build, seq, f.frame, f, seq["truth"]["alpha"][0])
        assert posed < 1.8
    # a gap longer than lost.max_gap restarts from the landmarks
    r = track(fit_build, s, TrackOptions(lost=replace(TrackOptions().lost, max_gap=1)),
              identity=_true_identity(seq["truth"]))
    assert [(f.status, f.reason) for f in r.frames][3] == ("reinit", "gap")


def test_frames_of_changing_size_are_refused(fit_build, seq):
    from femtools.rgbd.frame import Frame

    fr = seq["frames"][0]
    tr = Tracker(fit_build, TrackOptions(), identity=_true_identity(seq["truth"]))
    tr.push(fr)
    small = Frame(rgb=fr.rgb[::2, ::2], depth=fr.depth[::2, ::2], color_camera=fr.color_camera.scaled(0.5),
                  depth_camera=fr.depth_camera.scaled(0.5), depth_to_color=fr.depth_to_color,
                  landmarks=fr.landmarks / 2, landmark_scheme=fr.landmark_scheme, index=1, source="small frame",
                  max_missing_landmarks=1.0)
    with pytest.raises(InputError, match="first frame had"):
        tr.push(small)
    with pytest.raises(InputError, match="increasing frame number"):
        tr.push(fr)


def test_open_sequence_reads_every_layout(fit_build, seq, tmp_path):
    """The frame folder, the synth-frames output and the Biwi copy (whose landmarks come from a
    file) give the same frames and the same tracks."""
    from femtools.rgbd.open import open_sequence

    folder = open_sequence(seq["dir"])
    assert open_sequence(seq["root"]).numbers == folder.numbers
    with pytest.raises(InputError, match="without landmarks"):
        open_sequence(seq["biwi"])
    biwi = open_sequence(seq["biwi"], landmarks=seq["dir"] / "landmarks.csv")
    assert biwi.numbers == folder.numbers
    a, b = folder[2], biwi[2]
    np.testing.assert_allclose(b.landmarks, a.landmarks)
    np.testing.assert_allclose(b.rgb, a.rgb, atol=1 / 255)
    ident = _true_identity(seq["truth"])
    ta, tb = Tracker(fit_build, TrackOptions(), identity=ident), Tracker(fit_build, TrackOptions(), identity=ident)
    for i in range(3):
        fa, fb_ = ta.push(folder[i]), tb.push(biwi[i])
    np.testing.assert_allclose(fb_.t, fa.t, atol=0.5)
    # a landmark file per frame: the folder without its CSV, one .pts per frame in landmarks/
    import shutil

    from femtools.rgbd.landmarks2d import write_pts
    from femtools.semantics.schema import CONTOUR_IBUG, INNER49

    per = tmp_path / "per_frame"
    shutil.copytree(seq["dir"], per)
    (per / "landmarks.csv").unlink()
    (per / "landmarks").mkdir()
    order = [i - 1 for _, _, i in INNER49] + [i - 1 for i in CONTOUR_IBUG]
    for n in folder.numbers:  # iBUG 68 as a detector writes it (the 2 points inner49 drops: NaN)
        P68 = np.full((68, 2), np.nan)
        P68[order] = folder.frame(n).landmarks
        write_pts(per / "landmarks" / f"{n:06d}.pts", P68)
    pf = open_sequence(per)
    assert pf.numbers == folder.numbers
    assert pf[2].landmark_scheme == "ibug68"
    np.testing.assert_allclose(pf[2].landmarks[order], a.landmarks, atol=1e-5, equal_nan=True)
    with pytest.raises(InputError, match="not a sequence"):
        open_sequence(tmp_path)
    (tmp_path / "x.txt").write_text("no")
    with pytest.raises(InputError, match="poses"):
        open_sequence(tmp_path / "x.txt")


# ------------------------------------------------------------------------------------ stage, CLI
def test_stage_writes_its_files_and_reads_back(build, seq, tmp_path):
    from femtools.tracking.artifacts import TRACK_KEYS, read_track
    from femtools.tracking.stage import track_stage

    out = tmp_path / "track"
    r = track_stage(build, seq["dir"], out, TrackOptions(meshes="level", smooth_beta=5.0))
    s = r.summary()
    assert s["frames"] == N_FRAMES and s["tracked"] == N_FRAMES - 1 and s["lost"] == 0 and s["fps"] > 0
    t = read_track(out)
    assert set(TRACK_KEYS) <= set(t.arrays) and len(t.frames) == N_FRAMES
    assert t.arrays["beta"].shape == (N_FRAMES, 10) and t.arrays["timings_ms"].shape == (N_FRAMES, 7)
    assert t.frames[3]["status"] == "tracked" and len(t.frames[3]["beta"]) == 10
    np.testing.assert_allclose(t.arrays["t"][3], t.frames[3]["t_mm"], atol=1e-5)
    assert len(t.meshes) == N_FRAMES and t.video is not None and t.video.suffix in (".gif", ".mp4")
    assert (out / "qa" / "index.html").is_file() and (out / "qa" / "figures" / "trajectories.png").is_file()
    assert t.meta["identity"]["method"] == "first"
    from femtools.mesh.ply import read_ply

    m = read_ply(t.meshes[2])
    assert m.V.shape == (2000, 3) and np.isfinite(m.V).all()


def test_stage_is_atomic(build, seq, tmp_path, monkeypatch):
    from femtools.tracking import tracker as tracker_mod
    from femtools.tracking.stage import track_stage

    out = tmp_path / "track"
    track_stage(build, seq["dir"], out, TrackOptions(video=False))
    before = (out / "tracks.npz").read_bytes()
    calls = {"n": 0}
    push = tracker_mod.Tracker.push

    def failing(self, frame):
        calls["n"] += 1
        if calls["n"] == 4:
            raise InputError(frame.source, "simulated failure")
        return push(self, frame)

    monkeypatch.setattr(tracker_mod.Tracker, "push", failing)
    with pytest.raises(InputError, match="simulated"):
        track_stage(build, seq["dir"], out, TrackOptions(video=False, smooth_beta=1.0))
    assert (out / "tracks.npz").read_bytes() == before
    assert not [p for p in out.parent.iterdir() if "femtools-tmp" in p.name]
    with pytest.raises(InputError, match="simulated"):
        calls["n"] = 0
        track_stage(build, seq["dir"], tmp_path / "new", TrackOptions(video=False))
    assert not (tmp_path / "new").exists()
    with pytest.raises(InputError, match="not a sequence"):
        track_stage(build, tmp_path, tmp_path / "new2")


def test_cli_and_batch_job(build, seq, tmp_path):
    from click.testing import CliRunner

    from femtools.fitting.build import load_fit_build
    from femtools.tracking.stage import track_job
    from femtools_cli.main import main

    r = CliRunner().invoke(main, ["track", str(build), str(seq["dir"]), str(tmp_path / "cli"), "--no-video",
                                  "--smooth-beta", "2", "--set", "lost_max_gap=5"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert f"track: frames: {N_FRAMES}" in r.output and "track: lost: 0" in r.output
    import json

    opts = json.loads((tmp_path / "cli" / "options.json").read_text())["options"]
    assert opts["smooth_beta"] == 2.0 and opts["lost_max_gap"] == 5
    r = CliRunner().invoke(main, ["track", str(build), str(tmp_path / "nowhere"), str(tmp_path / "x")])
    assert r.exit_code == 2 and "nowhere" in r.output
    summary = track_job(load_fit_build(build), {"sequence": str(seq["dir"]), "options": {"video": "false",
                                                                                          "smooth_beta": 2}},
                        tmp_path / "job")
    assert summary["frames"] == N_FRAMES and (tmp_path / "job" / "tracks.npz").is_file()
    # the same job run twice (CLI, batch entry) gives the same parameters, bit for bit
    from femtools.tracking.artifacts import read_track

    a, b = read_track(tmp_path / "cli").arrays, read_track(tmp_path / "job").arrays
    for k in ("R", "t", "beta", "sh", "alpha", "status"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    with pytest.raises(InputError, match="sequence"):
        track_job(load_fit_build(build), {"options": {}}, tmp_path / "job2")


# ------------------------------------------------------------------------------------ keyframes
@pytest.mark.slow
def test_keyframe_identity_beats_the_first_frame(fit_build, build, tmp_path):
    """K = 5 keyframes jointly (Schur-complement LM) against the first frame alone, on a longer
    sequence: measured 1.0 -> 0.46 mm identity error on the default build (benchmarks/bench_track.py)."""
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames
    from femtools.tracking.identity import fit_identity_first
    from femtools.tracking.keyframes import fit_identity_keyframes, select_keyframes

    synth_frames_stage(build, tmp_path / "f", preset_options("small", qa=False, n_frames=30, seed=8, scale=0.5))
    s = read_synth_frames(tmp_path / "f").sequences[0]
    frames, truth = list(s.frames()), s.truth()
    level, full = fit_build.level(2000), fit_build.full
    n0 = full.model.U_exp[0]

    def err(alpha):
        d = full.model.synthesize(alpha, n0) - full.model.synthesize(truth["alpha"][0], n0)
        return float(np.linalg.norm(d, axis=1)[full.face_region].mean())

    o = TrackOptions()
    first = fit_identity_first(level, frames[0], o)
    kf = fit_identity_keyframes(level, [frames[i] for i in select_keyframes(len(frames), 5)], o)
    assert kf.method == "keyframes" and len(kf.frames) == 5 and kf.info["cost_end"] < kf.info["cost_start"]
    assert err(kf.alpha) < err(first.alpha), (err(kf.alpha), err(first.alpha))


def test_keyframe_system_is_the_frames_normal_equations(fit_build, seq):
    """The joint fit's normal equations at ``z = [x_1, x_2, alpha]``: the frames' costs plus one
    identity prior, and a gradient and block-arrow matrix that are each frame's laid out on ``z``
    (checked against a dense assembly); the one LM on them (Schur ``linear_solve``) lowers the
    cost and leaves the keyframes at its result."""
    from femtools.fitting.landmarks_depth import fit_landmarks_depth
    from femtools.fitting.params import param_slices
    from femtools.solvers.lm import LMOptions, normal_equations, prior_block
    from femtools.tracking.keyframes import _joint_lm, _Keyframe, _system
    from femtools.tracking.schur import BlockArrow, dense_block_arrow

    level, o = fit_build.level(2000), TrackOptions().identity_fit
    model = level.model
    frames = [seq["frames"][0], seq["frames"][-1]]
    starts = [fit_landmarks_depth(model, fr, level.semantics, o) for fr in frames]
    alpha = np.mean([f.alpha for f in starts], axis=0)
    terms = replace(o.terms, lambda_id=0.0)
    kfs = [_Keyframe(level, fr, f, o.terms) for fr, f in zip(frames, starts)]
    for k in kfs:
        k.set_problem(k.associate(alpha, o.terms.depth_max_distance_mm), terms)
    sa, sb, p = param_slices(model)
    loc = np.r_[0:6, sb.start:sb.stop]
    n_loc = loc.size
    z = np.concatenate([k.x(alpha)[loc] for k in kfs] + [alpha])
    ne = _system(kfs, z, model, 2.0, True)
    assert isinstance(ne.H, BlockArrow) and ne.H.sizes == (n_loc, n_loc, sa.stop - sa.start)
    prior = prior_block("prior_id", alpha, model.mu_alpha, model.sigma_alpha, 2.0, None)
    c0, g0, H0 = prior.contribution()
    n = z.size
    A, g, cost = np.zeros((n, n)), np.zeros(n), c0
    A[2 * n_loc:, 2 * n_loc:] += H0
    g[2 * n_loc:] += g0
    for i, k in enumerate(kfs):
        nk = normal_equations(k.problem.blocks(k.x(alpha), True), p)
        idx = np.full(p, -1)
        idx[loc] = i * n_loc + np.arange(n_loc)
        idx[sa] = 2 * n_loc + np.arange(sa.stop - sa.start)
        A[np.ix_(idx, idx)] += nk.H
        g[idx] += nk.g
        cost += nk.cost
    np.testing.assert_allclose(dense_block_arrow(ne.H), A, rtol=1e-10, atol=1e-10 * np.abs(A).max())
    np.testing.assert_allclose(ne.g, g, rtol=1e-10, atol=1e-10 * np.abs(g).max())
    assert ne.cost == pytest.approx(cost, rel=1e-12)
    # a cost-only evaluation contracts the float32 rows in float32 (FrameProblem.cost_atol)
    assert _system(kfs, z, model, 2.0, False).cost == pytest.approx(cost, rel=1e-6)
    assert set(ne.block_costs) >= {"prior_id", "landmarks", "depth"}
    res, solve_s = _joint_lm(kfs, alpha, model, 2.0, LMOptions(max_iter=6, ftol=1e-7))
    a, history, steps = res.x[2 * n_loc:], res.cost_history, res.iterations
    assert history[0] == pytest.approx(cost) and history[-1] < history[0] and 1 <= steps <= 6 and solve_s > 0
    z1 = np.concatenate([k.x(a)[loc] for k in kfs] + [a])
    assert _system(kfs, z1, model, 2.0, False).cost == pytest.approx(history[-1], rel=1e-6)


def test_keyframe_identity_at_a_finer_level_is_tracked_unchanged(fit_build, seq):
    """keyframe_level: the joint keyframe fit runs on the full model, and the 2K level tracks with its
    alpha as it is (level vertices are rows of the full model)."""
    from femtools.tracking.keyframes import fit_identity_keyframes
    from femtools.tracking.track import keyframe_frames, track

    o = TrackOptions(identity="keyframes", keyframes=2, keyframe_level="full", identity_rounds=1, video=False)
    r = track(fit_build, seq["frames"], o)
    kf = fit_identity_keyframes(fit_build.full, keyframe_frames(seq["frames"], 2, o.lost.min_landmarks), o)
    np.testing.assert_allclose(r.identity.alpha, kf.alpha, rtol=0, atol=1e-9)
    assert r.identity.method == "keyframes"
    with pytest.raises(OptionsError, match="keyframe_level"):
        TrackOptions(keyframe_level="abc")
