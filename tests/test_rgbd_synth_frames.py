"""``femtools synth-frames`` against its own truth: noise-free depth and landmarks reproduce the truth
vertices, the sensor noise has the modelled statistics, the files read back, sequences are smooth,
the occluder hides the mouth, a seed reproduces, bad builds are refused naming what to run.

One small build (the ``small`` pipeline preset, ~3K vertices) is made per module; the stage runs at
320x240 on it in a second or two.
"""

import shutil

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.geometry.camera import Camera, Pose
from femtools.geometry.raycast import Renderer
from femtools.rgbd.synth_frames import preset_options, read_build, sequence_parameters, synth_frames_stage
from femtools.rgbd.synth_frames_artifacts import read_synth_frames
from femtools.rgbd.synth_frames_sensor import kinect_depth, quantisation_step_mm
from femtools.semantics.schema import INNER49_GROUPS

#: noise and holes off: what the renderer sees, rounded to whole mm by the depth PNG
CLEAN = dict(scale=0.5, n_frames=3, seed=3, depth_noise_at_1m_mm=0.0, depth_subpixel=0, depth_dropout=0.0,
             depth_grazing_deg=90.0, depth_edge_px=0, color_noise=0.0, landmarks_noise_px=0.0,
             pose_distance_mm=(1000.0, 1000.0))


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    from femtools.pipeline import PipelineOptions, run_pipeline

    out = tmp_path_factory.mktemp("sf_build") / "build"
    run_pipeline(out, PipelineOptions(preset="small"))
    return out


@pytest.fixture(scope="module")
def clean(build, tmp_path_factory):
    out = tmp_path_factory.mktemp("sf_clean") / "frames"
    r = synth_frames_stage(build, out, preset_options("small", biwi=True, **CLEAN))
    return r, read_synth_frames(out)


@pytest.fixture(scope="module")
def inputs(build):
    return read_build(build)


def depth_pose(truth):
    return Pose.from_matrix(truth["depth_to_color"]).inverse()


def test_cameras_sizes_and_read_back(clean):
    r, out = clean
    assert r.summary()["image"] == "320x240" and r.n_frames == 3
    seq = out.sequences[0]
    frames = list(seq.frames())
    truth = seq.truth()
    assert len(frames) == 3 and [f.index for f in frames] == [0, 1, 2]
    fr = frames[0]
    assert fr.color_camera == Camera.kinect_v1().scaled(0.5)
    assert fr.depth_camera == Camera(fx=290.0, fy=290.0, cx=159.5, cy=119.5, width=320, height=240)
    assert fr.rgb.shape == (240, 320, 3) and fr.depth.shape == (240, 320)
    assert fr.landmark_scheme == "inner49_contour17" and fr.landmarks.shape == (66, 2)
    np.testing.assert_allclose(fr.depth_to_color.matrix, truth["depth_to_color"], atol=1e-12)
    np.testing.assert_allclose(fr.depth_to_color.t, [-25.0, 0.0, 0.0])
    assert not fr.is_registered
    np.testing.assert_allclose(truth["K_color"], fr.color_camera.K)
    np.testing.assert_array_equal(truth["timestamp"], [0.0, 1 / 30, 2 / 30])
    # the Biwi copy holds the same images, cameras and the head pose in the depth camera
    biwi = seq.biwi()
    b = biwi[1]
    np.testing.assert_array_equal(b.rgb, frames[1].rgb)
    np.testing.assert_array_equal(b.depth, frames[1].depth)
    assert b.color_camera == fr.color_camera and b.depth_camera == fr.depth_camera
    np.testing.assert_allclose(b.depth_to_color.matrix, fr.depth_to_color.matrix, atol=1e-5)
    head = biwi.head_pose(1)
    dp = depth_pose(truth)
    from femtools.rgbd.biwi import MODEL_FROM_HEAD

    np.testing.assert_allclose(head.rotation, dp.R @ truth["R"][1] @ MODEL_FROM_HEAD, atol=1e-5)
    # Biwi's head frame: the head's own pitch/yaw/roll in camera axes, the identity facing the camera
    from femtools.conventions import MODEL_TO_CAMERA_FACING as F
    from femtools.rgbd.synth_frames_sample import rotation_xyz

    np.testing.assert_allclose(head.rotation, dp.R @ F @ rotation_xyz(*truth["angles_deg"][1]) @ F.T, atol=1e-5)
    np.testing.assert_allclose(F @ MODEL_FROM_HEAD, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(head.center, dp.apply(truth["head_centre_cam"][1][None])[0], atol=1e-3)


def test_truth_parameters_reproduce_truth_vertices(clean, inputs):
    _, out = clean
    seq = out.sequences[0]
    t, V = seq.truth(), seq.vertices()
    assert V.shape == (3, inputs.model.n_vertices, 3) and V.dtype == np.float32
    for i in range(3):
        Vm = inputs.model.synthesize(t["alpha"][i], t["beta"][i])
        np.testing.assert_allclose(V[i], Pose(t["R"][i], t["t"][i]).apply(Vm), atol=1e-3)
    # the head centre is 1000 mm away (distance fixed by the options)
    np.testing.assert_allclose(t["head_centre_cam"][:, 2], 1000.0)
    np.testing.assert_allclose(Pose(t["R"][0], t["t"][0]).apply(t["head_centre_model"][None])[0],
                               t["head_centre_cam"][0], atol=1e-9)
    # a smooth sequence keeps one person and one light
    assert np.ptp(t["alpha"], axis=0).max() == 0 and np.ptp(t["albedo_coeffs"], axis=0).max() == 0
    assert np.ptp(t["sh"], axis=0).max() == 0 and np.ptp(t["beta"], axis=0).max() > 0


def test_noise_free_depth_is_the_truth_vertices_depth(clean, inputs):
    _, out = clean
    seq = out.sequences[0]
    t, V = seq.truth(), seq.vertices()
    for i, fr in enumerate(seq.frames()):
        # the truth vertices (colour camera) moved into the depth camera and ray-cast there
        ref = Renderer(fr.depth_camera, inputs.F).cast(depth_pose(t).apply(V[i].astype(np.float64))).depth
        np.testing.assert_array_equal(np.isfinite(fr.depth), np.isfinite(ref))
        assert np.isfinite(ref).sum() > 2000
        ok = np.isfinite(ref)
        assert np.abs(fr.depth[ok] - ref[ok]).max() <= 0.5 + 1e-6  # whole millimetres
    # registered into the colour camera, it matches the colour camera's view of the truth
    from femtools.rgbd.frame import register_depth_to_color

    reg = register_depth_to_color(fr)
    ref_c = Renderer(fr.color_camera, inputs.F).cast(V[-1].astype(np.float64)).depth
    both = np.isfinite(reg.depth) & np.isfinite(ref_c)
    assert both.sum() > 0.8 * np.isfinite(ref_c).sum()
    good = np.median(np.abs(reg.depth[both] - ref_c[both]))
    assert good < 1.0  # a nearest-pixel splat of 3.4 mm pixels on a sloping face, whole-mm depth
    # the transform's direction matters: its inverse (colour -> depth) misplaces the depth
    from femtools.rgbd.frame import reproject_depth

    wrong = reproject_depth(fr.depth, fr.depth_camera, fr.depth_to_color.inverse(), fr.color_camera)
    both = np.isfinite(wrong) & np.isfinite(ref_c)
    assert np.median(np.abs(wrong[both] - ref_c[both])) > 3 * good


def test_noise_free_landmarks_are_the_projected_truth_vertices(clean, inputs):
    from femtools.geometry.silhouette import silhouette_vertices

    _, out = clean
    seq = out.sequences[0]
    t, V = seq.truth(), seq.vertices()
    sem = inputs.semantics
    for i, fr in enumerate(seq.frames()):
        idx = t["landmark_vertices"][i]
        assert idx.shape == (66,) and (idx >= 0).sum() >= 40
        expect = np.full((66, 2), np.nan)
        expect[idx >= 0] = fr.color_camera.project(V[i][idx[idx >= 0]].astype(np.float64))
        np.testing.assert_allclose(fr.landmarks, expect, atol=1e-4)  # float32 truth vertices
        np.testing.assert_array_equal(t["landmarks"][i], fr.landmarks)
        # the inner 49 are the semantics' vertices, the 17 contour points the silhouette rule's
        inner = idx[:49]
        np.testing.assert_array_equal(inner[inner >= 0], np.asarray(sem.landmarks)[inner >= 0])
        Vc = V[i].astype(np.float64)
        r = Renderer(fr.color_camera, inputs.F)
        picks = silhouette_vertices(Vc, r.cast(Vc).vertex_normals, r.visible_vertices(Vc), sem.contours)
        np.testing.assert_array_equal(idx[49:][idx[49:] >= 0], picks[idx[49:] >= 0])


def test_noise_statistics(build, clean, tmp_path):
    """Depth noise std at ~1 m is 1.5 (z / 1 m)^2 mm, colour and landmark noise as asked."""
    _, ref = clean
    opts = dict(CLEAN, depth_noise_at_1m_mm=1.5, color_noise=0.02, landmarks_noise_px=1.5)
    out = read_synth_frames(synth_frames_stage(build, tmp_path / "noisy", preset_options("small", **opts)).out_dir)
    a, b = list(out.sequences[0].frames()), list(ref.sequences[0].frames())
    # the parameters do not depend on the noise (separate random streams)
    np.testing.assert_array_equal(out.sequences[0].truth()["alpha"], ref.sequences[0].truth()["alpha"])
    dz = np.concatenate([(x.depth - y.depth)[np.isfinite(x.depth) & np.isfinite(y.depth)] for x, y in zip(a, b)])
    z = np.concatenate([y.depth[np.isfinite(x.depth) & np.isfinite(y.depth)] for x, y in zip(a, b)])
    assert dz.size > 5000 and 900 < np.median(z) < 1000
    # both images are rounded to whole mm: each rounding adds 1/12 mm^2 of variance
    expect = np.sqrt(np.mean((1.5 * (z / 1000.0) ** 2) ** 2) + 2 / 12)
    assert abs(dz.std() - expect) < 0.05 * expect, (dz.std(), expect)
    assert abs(dz.mean()) < 0.1
    dc = np.concatenate([(x.rgb - y.rgb).ravel() for x, y in zip(a, b)])
    assert abs(dc.std() - np.sqrt(0.02 ** 2 + 2 / (12 * 255 ** 2))) < 0.002
    dl = np.concatenate([(x.landmarks - y.landmarks).ravel() for x, y in zip(a, b)])
    dl = dl[np.isfinite(dl)]
    assert abs(dl.std() - 1.5 * 0.5) < 0.1  # 1.5 px at 640x480 is 0.75 px at 320x240


def test_kinect_depth_model():
    rng = np.random.default_rng(0)
    # axial noise grows with the square of the distance
    for z0, sigma in ((1000.0, 1.5), (2000.0, 6.0)):
        z = kinect_depth(np.full(200_000, z0), rng, baseline_mm=75, focal_px=580, noise_at_1m_mm=1.5, subpixel=0,
                         round_mm=False)
        assert abs(z.std() - sigma) < 0.02 * sigma and abs(z.mean() - z0) < 0.05
    # 1/8-pixel disparity: every depth is b f / (k / 8) for an integer k (before the mm rounding)
    z = kinect_depth(rng.uniform(900, 1100, 10_000), rng, baseline_mm=75, focal_px=580, noise_at_1m_mm=0,
                     subpixel=8, round_mm=False)
    k = 8 * 75 * 580 / z
    np.testing.assert_allclose(k, np.rint(k), atol=1e-9)
    steps = np.diff(np.unique(z))
    np.testing.assert_allclose(steps.mean(), quantisation_step_mm(1000.0, 75, 580, 8), rtol=0.05)
    assert 2.8 < quantisation_step_mm(1000.0, 75, 580, 8) < 2.95
    # NaN stays NaN
    assert np.isnan(kinect_depth(np.array([np.nan]), rng, baseline_mm=75, focal_px=580, noise_at_1m_mm=1.5,
                                 subpixel=8)).all()


def test_default_sensor_makes_holes_at_silhouettes(build, clean, tmp_path):
    _, ref = clean
    opts = {k: v for k, v in CLEAN.items() if not k.startswith("depth_")}
    out = read_synth_frames(synth_frames_stage(build, tmp_path / "holes", preset_options("small", **opts)).out_dir)
    from scipy import ndimage

    for x, y in zip(out.sequences[0].frames(), ref.sequences[0].frames()):
        full = np.isfinite(y.depth)
        kept = np.isfinite(x.depth)
        assert (kept <= full).all() and 0.6 < kept.sum() / full.sum() < 0.98
        rim = full & ~ndimage.binary_erosion(full)
        assert not kept[rim].any()  # the silhouette band (1 px at 320x240) has no depth


def test_sequences_are_smooth_and_independent_frames_are_not(inputs):
    from femtools.rgbd.synth_frames_sample import streams

    cam = Camera.kinect_v1()
    smooth = preset_options("default", n_frames=90)
    P = sequence_parameters(inputs.model, 5, smooth, streams(1, 1)[0], cam, np.zeros(3))
    ang = np.array([p["angles_deg"] for p in P])
    centre = np.array([p["head_centre_cam"] for p in P])
    bound = 2 * np.pi * smooth.pose.frequency_hz[1] / smooth.fps  # largest change of a unit signal per frame
    assert (np.abs(np.diff(ang, axis=0)) <= bound * np.array([30, 60, 10]) + 1e-9).all()
    assert (np.abs(np.diff(centre[:, 2])) <= bound * 300 + 1e-9).all()
    assert np.abs(ang[:, 1]).max() <= 60 and np.abs(ang[:, 0]).max() <= 30
    assert (centre[:, 2] >= 600).all() and (centre[:, 2] <= 1200).all()
    rel = [np.degrees(np.arccos(np.clip((np.trace(a["pose"].R.T @ b["pose"].R) - 1) / 2, -1, 1)))
           for a, b in zip(P, P[1:])]
    assert max(rel) < 4.0
    beta = np.array([p["beta"] for p in P]) / inputs.model.sigma_beta
    assert np.abs(np.diff(beta, axis=0)).max() < 0.5
    indep = preset_options("default", n_frames=90, motion="independent")
    Q = sequence_parameters(inputs.model, 5, indep, streams(1, 1)[0], cam, np.zeros(3))
    assert np.abs(np.diff([q["angles_deg"][1] for q in Q])).max() > 30
    assert np.ptp([q["alpha"] for q in Q], axis=0).max() > 0


def test_occluder_hides_the_mouth(build, clean, tmp_path):
    _, ref = clean
    opts = dict(CLEAN, occluder_enabled=True, occluder_hides_landmarks=True)
    out = read_synth_frames(synth_frames_stage(build, tmp_path / "occ", preset_options("small", **opts)).out_dir)
    from femtools.rgbd.frame import register_depth_to_color

    mouth = np.flatnonzero(np.array(INNER49_GROUPS) == "mouth")
    t_ref = ref.sequences[0].truth()
    t = out.sequences[0].truth()
    V = ref.sequences[0].vertices()
    for i, (x, y) in enumerate(zip(out.sequences[0].frames(), ref.sequences[0].frames())):
        uv = t_ref["landmarks_true"][i][mouth]
        uv = uv[np.isfinite(uv[:, 0])]
        assert len(uv) >= 10
        px = np.rint(uv).astype(int)
        # colour: the occluder's blue instead of the lips
        c = x.rgb[px[:, 1], px[:, 0]]
        assert (c[:, 2] > c[:, 0] + 0.1).all()
        assert np.abs(c - y.rgb[px[:, 1], px[:, 0]]).max(axis=1).min() > 0.1
        # depth (registered to colour): the occluder is nearer than the mouth by about its gap
        d = register_depth_to_color(x).depth[px[:, 1], px[:, 0]]
        z_mouth = V[i][t_ref["landmark_vertices"][i][mouth][t_ref["landmark_vertices"][i][mouth] >= 0], 2]
        d = d[np.isfinite(d)]
        assert len(d) >= 5 and (d < z_mouth.min() - 10).all()
        # hidden landmarks are missing; the others are as without the occluder
        assert np.isnan(x.landmarks[mouth][:, 0]).sum() >= len(uv) - 2
        assert np.isfinite(t["occluder_cam"][i]).all()
        others = np.setdiff1d(np.arange(66), mouth)
        same = np.isfinite(x.landmarks[others, 0])
        np.testing.assert_allclose(x.landmarks[others][same], y.landmarks[others][same])


def test_same_seed_same_frames(build, clean, tmp_path):
    _, ref = clean
    out = synth_frames_stage(build, tmp_path / "again", preset_options("small", biwi=True, **CLEAN)).out_dir
    for sub in ("color/000001.png", "depth/000002.png", "landmarks.csv"):
        assert (out / "seq_000" / sub).read_bytes() == (ref.directory / "seq_000" / sub).read_bytes()
    a, b = read_synth_frames(out).sequences[0], ref.sequences[0]
    np.testing.assert_array_equal(a.vertices(), b.vertices())
    other = synth_frames_stage(build, tmp_path / "other", preset_options("small", **dict(CLEAN, seed=4))).out_dir
    first = "seq_000/color/000001.png"
    assert (other / first).read_bytes() != (ref.directory / first).read_bytes()


def test_pyramid_level_renders_with_full_resolution_truth(build, tmp_path, inputs):
    lvl = read_build(build, 1000)
    assert lvl.n_render < inputs.model.n_vertices
    r = synth_frames_stage(build, tmp_path / "lvl", preset_options("small", level=1000, **dict(CLEAN, n_frames=1)))
    assert r.summary()["level"] == 1000 and r.n_vertices == lvl.n_render
    seq = read_synth_frames(r.out_dir).sequences[0]
    t, V, fr = seq.truth(), seq.vertices(), seq.frames()[0]
    assert V.shape[1] == inputs.model.n_vertices
    idx = t["landmark_vertices"][0]
    assert set(idx[idx >= 0]) <= set(lvl.level_to_full)  # full-resolution indices of level vertices
    np.testing.assert_allclose(fr.landmarks[idx >= 0], fr.color_camera.project(V[0][idx[idx >= 0]].astype(float)),
                               atol=1e-4)


def test_bad_builds_name_what_to_run(build, tmp_path):
    for missing, stage in (("pyramid", "decimate"), ("semantics", "semantics")):
        b = tmp_path / f"no_{missing}"
        shutil.copytree(build, b, ignore=shutil.ignore_patterns(missing))
        with pytest.raises(InputError, match=f"{missing}.*femtools build .*femtools {stage}"):
            synth_frames_stage(b, tmp_path / "out", preset_options("small"))
        assert not (tmp_path / "out").exists()
    with pytest.raises(InputError, match="does not exist: run `femtools build"):
        synth_frames_stage(tmp_path / "nothing", tmp_path / "out", preset_options("small"))
    with pytest.raises(InputError, match="no level 123"):
        synth_frames_stage(build, tmp_path / "out", preset_options("small", level=123))
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    with pytest.raises(InputError):
        synth_frames_stage(build, foreign, preset_options("small"))
    assert (foreign / "keep.txt").read_text() == "mine"
    with pytest.raises(InputError, match="not a synth-frames output"):
        read_synth_frames(foreign)


def test_cli(build, tmp_path):
    from click.testing import CliRunner

    from femtools_cli.main import main

    r = CliRunner().invoke(main, ["synth-frames", str(build), str(tmp_path / "f"), "--preset", "small",
                                  "--n-frames", "2", "--occluder-enabled"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert "synth-frames: frames: 2" in r.output and "synth-frames: image: 160x120" in r.output
    out = read_synth_frames(tmp_path / "f")
    assert out.n_frames == 2 and (tmp_path / "f" / "qa" / "index.html").is_file()
    assert out.meta["summary"]["frames"] == 2 and out.build_dir.resolve() == build.resolve()
    bad = CliRunner().invoke(main, ["synth-frames", str(build / "model"), str(tmp_path / "g")])
    assert bad.exit_code == 2 and "run `femtools build" in bad.output


def test_sensor_functions_do_not_mutate_inputs():
    from femtools.rgbd.synth_frames_sensor import color_sensor, depth_holes

    rng = np.random.default_rng(2)
    z = rng.uniform(900, 1100, (20, 30))
    z[:3] = np.nan
    cos = rng.uniform(0, 1, z.shape)
    rgb = rng.uniform(0, 1, (20, 30, 3))
    before = [z.copy(), cos.copy(), rgb.copy()]
    kinect_depth(z, rng, baseline_mm=75, focal_px=580, noise_at_1m_mm=1.5, subpixel=8)
    holes = depth_holes(z, cos, rng, grazing_deg=75, edge_px=2, edge_jump_mm=20, dropout=0.1)
    color_sensor(rgb, rng, noise=0.05)
    for a, b in zip((z, cos, rgb), before):
        np.testing.assert_array_equal(a, b)
    assert holes[3].all() and not holes[:3].any()  # the row next to the missing rows is an edge
