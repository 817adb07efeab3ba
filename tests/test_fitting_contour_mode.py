"""Which kind of jaw landmarks a frame has (``contour_mode``: silhouette, fixed, auto): the landmark
file's ``contour`` field (CSV comment, JSON key), its round trip, old files without it, the
detector's file, the resolution of ``auto``, the fixed vertices, and landmark-only fits of a
yawed frame whose jaw points are fixed vertices, in each mode.

Frames are rendered as in tests/test_fitting_contour_term.py, on the ``small``-preset model built
in memory (~3K vertices, 20 x 10 dims) with its synthetic semantics.
"""

import json

import numpy as np
import pytest

from femtools.errors import InputError, OptionsError
from femtools.fitting.contours import resolve_contour_mode, with_contour_mode
from femtools.fitting.core_rows import fixed_contours
from femtools.fitting.energies import FitTermsOptions, FrameProblem
from femtools.fitting.init import inner_landmarks
from femtools.fitting.landmarks_depth import LandmarksDepthOptions, face_region, fit_landmarks_depth
from femtools.fitting.params import pack
from femtools.geometry.camera import Camera, Pose
from femtools.geometry.raycast import Renderer
from femtools.geometry.silhouette import carry_line_vertices, frontal_contour_vertices, pyramid_fixed_contours
from femtools.rgbd.frame import Frame
from femtools.rgbd.landmarks2d import LandmarkTrack, read_landmarks2d, write_landmarks2d, write_landmarks_csv, write_pts
from femtools.rgbd.synth_frames_render import project_landmarks

CAM = Camera.kinect_v1()


@pytest.fixture(scope="module")
def face():
    from femtools.model import BuildOptions, build_bilinear
    from femtools.semantics.synthetic import synthetic_semantics
    from femtools.synth import preset_options
    from femtools.synth.stage import generate_tensor

    template, _, tensor = generate_tensor(preset_options("small"))
    model = build_bilinear(tensor, BuildOptions(), faces=template.triangles())
    sem = synthetic_semantics(template, model.faces)
    return dict(model=model, sem=sem, region=face_region(model, sem),
                centre=model.synthesize(model.mu_alpha, model.mu_beta).mean(axis=0))


def head_pose(face, yaw, distance=800.0):
    from scipy.spatial.transform import Rotation

    R = Pose.facing_camera(distance).R @ Rotation.from_euler("y", yaw, degrees=True).as_matrix()
    return Pose(R, np.array([0.0, 0.0, distance]) - R @ face["centre"])


def render_fixed(face, alpha, beta, pose, *, noise_px, rng):
    """A frame whose 17 jaw points are the fixed vertices projected (hidden or not), inner landmarks visible only."""
    m, sem = face["model"], face["sem"]
    V = m.synthesize(alpha, beta)
    visible = Renderer(CAM, m.faces).visible_vertices(V, pose)
    Vc = pose.apply(V)
    idx = np.concatenate([np.where(visible[sem.landmarks], sem.landmarks, -1), fixed_contours(m, sem)])
    uv, _ = project_landmarks(CAM, Vc, idx)
    uv = uv + rng.normal(0.0, noise_px, uv.shape)
    frame = Frame(rgb=np.zeros(CAM.shape + (3,)), depth=np.full(CAM.shape, np.nan), color_camera=CAM,
                  depth_camera=CAM, landmarks=uv, landmark_scheme="inner49_contour17", landmark_contour="fixed",
                  max_missing_landmarks=1.0)
    return frame, Vc


def track(contour=None):
    return LandmarkTrack(frames=np.array([0, 1]), points=np.arange(2 * 68 * 2, dtype=float).reshape(2, 68, 2) + 10,
                         scheme="ibug68", contour=contour)


# ------------------------------------------------------------------------------------ the file field
@pytest.mark.parametrize("suffix", [".csv", ".json"])
@pytest.mark.parametrize("kind", ["silhouette", "fixed", None])
def test_contour_field_round_trips(tmp_path, suffix, kind):
    p = write_landmarks2d(tmp_path / f"lm{suffix}", track(kind))
    back = read_landmarks2d(p)
    assert back.contour == kind
    np.testing.assert_allclose(back.points, track().points)
    text = p.read_text()
    assert ("contour" in text) == (kind is not None)


def test_old_files_without_the_field_read_and_fit_as_silhouette(tmp_path):
    csv = tmp_path / "old.csv"
    csv.write_text("# scheme: ibug68\nframe," + ",".join(f"{c}{i}" for i in range(68) for c in "xy") + "\n"
                   + "0," + ",".join(["5.0"] * 136) + "\n")
    js = tmp_path / "old.json"
    js.write_text(json.dumps({"schema": "femtools.landmarks2d", "version": 1, "scheme": "ibug68",
                              "frames": [{"frame": 0, "points": [[5.0, 5.0]] * 68}]}))
    pts = write_pts(tmp_path / "000000.pts", np.full((68, 2), 5.0))
    for p in (csv, js, pts):
        t = read_landmarks2d(p)
        assert t.contour is None
        fr = Frame(rgb=np.zeros(CAM.shape + (3,)), depth=np.full(CAM.shape, np.nan), color_camera=CAM,
                   depth_camera=CAM, landmarks=t.points[0], landmark_scheme=t.scheme, landmark_contour=t.contour)
        assert resolve_contour_mode("auto", fr) == "silhouette"


def test_bad_contour_field_is_refused_naming_the_file(tmp_path):
    p = tmp_path / "bad.csv"
    write_landmarks_csv(p, track("fixed"))
    p.write_text(p.read_text().replace("# contour: fixed", "# contour: outline"))
    with pytest.raises(InputError, match=r"bad\.csv.*contour must be silhouette or fixed, got 'outline'"):
        read_landmarks2d(p)
    j = write_landmarks2d(tmp_path / "bad.json", track("fixed"))
    j.write_text(j.read_text().replace('"fixed"', '"3d"'))
    with pytest.raises(InputError, match="bad.json.*contour must be"):
        read_landmarks2d(j)


def test_detector_file_says_silhouette(tmp_path):
    from femtools.rgbd.detect import landmark_comments

    info = {"detector": "dlib frontal", "dlib": "20", "predictor": "68", "face_recognition_models": "0.3",
            "licence": "x"}
    p = write_landmarks_csv(tmp_path / "landmarks.csv", track(), comments=landmark_comments(info))
    assert read_landmarks2d(p).contour == "silhouette"
    assert p.read_text().count("# contour:") == 1


def test_auto_takes_the_frame_s_field_and_explicit_modes_win(tmp_path):
    write_landmarks2d(tmp_path / "lm.json", track("fixed"))
    from femtools.rgbd.open import with_landmarks

    class Seq:
        numbers = [0, 1]
        source = "seq"

        def frame(self, n):
            return Frame(rgb=np.zeros(CAM.shape + (3,)), depth=np.full(CAM.shape, np.nan), color_camera=CAM,
                         depth_camera=CAM, index=n)

    fr = with_landmarks(Seq(), read_landmarks2d(tmp_path / "lm.json")).frame(1)
    assert fr.landmark_contour == "fixed"
    assert resolve_contour_mode("auto", fr) == "fixed"
    assert resolve_contour_mode("silhouette", fr) == "silhouette"
    assert with_contour_mode(FitTermsOptions(), fr).contour_mode == "fixed"
    assert fr.with_landmarks(fr.landmarks, "ibug68").landmark_contour is None  # new landmarks: their own kind
    with pytest.raises(OptionsError, match="contour_mode"):
        FitTermsOptions(contour_mode="outline")


# ------------------------------------------------------------------------------------ fixed vertices
def test_fixed_vertices_are_deterministic_and_on_their_lines(face):
    m, sem = face["model"], face["sem"]
    V = m.synthesize(m.mu_alpha, m.mu_beta)
    a = frontal_contour_vertices(V, m.faces, sem.contours)
    b = frontal_contour_vertices(V.copy(), m.faces.copy(), [np.array(c) for c in sem.contours])
    np.testing.assert_array_equal(a, b)
    assert all(v in c for v, c in zip(a, sem.contours))
    # a nested level holding the vertices keeps them; the full mesh maps to itself
    levels = pyramid_fixed_contours(V, m.faces, sem.contours, {})
    np.testing.assert_array_equal(levels["full"], a)
    np.testing.assert_array_equal(carry_line_vertices(V, a, np.arange(m.n_vertices)), a)


def test_fixed_problem_is_point_to_point(face):
    """In fixed mode the contour block has two residuals per point, the projection minus the point,
    and the fused path (no depth) agrees with the generic blocks."""
    from femtools.solvers.lm import normal_equations

    m, sem = face["model"], face["sem"]
    pose = head_pose(face, 20.0)
    frame, _ = render_fixed(face, m.mu_alpha, m.mu_beta, pose, noise_px=1.0, rng=np.random.default_rng(0))
    U = frame.landmarks[49:]
    fixed = fixed_contours(m, sem)
    P = FrameProblem(m, CAM, sem.landmarks, inner_landmarks(frame), None, FitTermsOptions(contour_mode="fixed"),
                     contour_vertices=fixed, contour_landmarks=U)
    x = pack(pose.R, pose.t, m.mu_alpha, m.mu_beta)
    blk = {b.name: b for b in P.blocks(x)}
    ok = np.isfinite(U).all(axis=1) & (fixed >= 0)
    assert blk["contours"].r.size == 2 * ok.sum()
    truth = CAM.project(pose.apply(m.synthesize(m.mu_alpha, m.mu_beta))[fixed[ok]])
    np.testing.assert_allclose(blk["contours"].r, (truth - U[ok]).ravel(), atol=1e-3)  # float32 core
    fused, generic = P(x), normal_equations(P.blocks(x), P.n_params)
    np.testing.assert_allclose(fused.g, generic.g, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(fused.H, generic.H, rtol=1e-8, atol=1e-6)
    assert fused.cost == pytest.approx(generic.cost, rel=1e-10)


@pytest.fixture(scope="module")
def yawed_fits(face):
    """Landmark-only fits of frames at yaw 35 whose jaw points are fixed vertices (1.5 px noise),
    in each mode."""
    m = face["model"]
    rng = np.random.default_rng(5)
    rows = []
    for yaw in (35.0, -35.0):
        a = m.mu_alpha + m.sigma_alpha * rng.normal(size=m.id_dims)
        b = m.mu_beta + 0.5 * m.sigma_beta * rng.normal(size=m.exp_dims)
        frame, Vc = render_fixed(face, a, b, head_pose(face, yaw), noise_px=1.5, rng=rng)
        fits = {mode: fit_landmarks_depth(m, frame, face["sem"], LandmarksDepthOptions(
            use_depth=False, terms=FitTermsOptions(contour_mode=mode))) for mode in ("silhouette", "fixed", "auto")}
        rows.append((fits, Vc))
    return rows


def test_fixed_mode_fits_fixed_landmarks_silhouette_mode_does_not(face, yawed_fits):
    """Fixed mode on fixed-vertex jaw points: the contour RMS is near the 1.5 px noise; silhouette
    mode on them is not (the picks slide to the outline the points are not on). Measured here:
    fixed 1.2-1.4 px, silhouette 4-6 px; auto follows the frame's ``contour: fixed``."""
    for fits, Vc in yawed_fits:
        fx, sil, auto = fits["fixed"], fits["silhouette"], fits["auto"]
        assert "contours" in fx.active_terms and "contours" in sil.active_terms
        assert fx.contour_rms_px < 2.0, fx.contour_rms_px
        assert sil.contour_rms_px > 2.0 * fx.contour_rms_px, (sil.contour_rms_px, fx.contour_rms_px)
        np.testing.assert_allclose(auto.vertices(face["model"]), fx.vertices(face["model"]), atol=1e-9)
        np.testing.assert_array_equal(fx.contour_vertices, fixed_contours(face["model"], face["sem"]))


# ------------------------------------------------------------------------------------ synth-frames and the CLI
@pytest.fixture(scope="module")
def fixed_frames(small_build, tmp_path_factory):
    """``synth-frames`` of the small build with ``landmarks.contour = fixed``, faces turned 30-45 degrees."""
    from dataclasses import replace

    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage

    o = preset_options("small", qa=False)
    o = replace(o, n_frames=2, motion="independent", landmarks=replace(o.landmarks, contour="fixed", noise_px=0.5),
                pose=replace(o.pose, yaw_deg=45.0, pitch_deg=5.0, roll_deg=2.0))
    out = tmp_path_factory.mktemp("fixed_frames") / "frames"
    synth_frames_stage(small_build, out, o)
    return out


def test_synth_frames_writes_fixed_vertex_landmarks_and_says_so(small_build, fixed_frames):
    from femtools.fitting.build import load_fit_build
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    seq = read_synth_frames(fixed_frames).sequences[0]
    assert "# contour: fixed" in (seq.frames_dir / "landmarks.csv").read_text()
    frame = next(iter(seq.frames()))
    assert frame.landmark_contour == "fixed"
    truth = np.load(seq.truth_dir / "parameters.npz")["landmark_vertices"][0]
    fixed = load_fit_build(small_build, albedo=False).full
    want = fixed_contours(fixed.model, fixed.semantics)
    seen = truth[49:] >= 0
    np.testing.assert_array_equal(truth[49:][seen], want[seen])  # the fitter's fixed vertices, every one in view


def test_cli_contour_mode(small_build, fixed_frames, tmp_path):
    """``femtools fit --contour-mode ...`` (and ``--set terms_contour_mode=...``; track has the same
    flag): auto takes the file's ``contour: fixed``; silhouette on those points
    leaves a larger contour RMS (measured at 160x120 with depth: 0.16 against 0.84 px; the margin
    asked: 0.5x); fit.json records the mode fitted; a bad value exits 2 naming the option."""
    from click.testing import CliRunner

    from femtools.rgbd.synth_frames_artifacts import read_synth_frames
    from femtools_cli.main import main

    seq = read_synth_frames(fixed_frames).sequences[0]
    rms = {}
    for mode in ("auto", "silhouette"):
        out = tmp_path / mode
        args = ["fit", str(small_build), str(seq.frames_dir), str(out), "--appearance-levels", "",
                "--photometric-levels", "", "--contour-mode", mode]
        res = CliRunner().invoke(main, args)
        assert res.exit_code in (0, 5), res.output
        rec = json.loads((out / "fit.json").read_text())
        assert json.loads((out / "options.json").read_text())["options"]["terms_contour_mode"] == mode
        rms[mode] = rec["levels"][-1]["stage1"]["contour_rms_px"]
        assert rec["levels"][-1]["stage1"]["contour_mode"] == ("fixed" if mode == "auto" else mode)
    assert rms["auto"] < 0.5 * rms["silhouette"], rms
    bad = CliRunner().invoke(main, args[:-2] + ["--set", "terms_contour_mode=outline"])
    assert bad.exit_code == 2 and "terms_contour_mode" in bad.output, bad.output
    bad = CliRunner().invoke(main, args[:-1] + ["outline"])
    assert bad.exit_code == 2 and "--contour-mode" in bad.output, bad.output
    for command in ("fit", "track"):
        shown = CliRunner().invoke(main, [command, "--help"])
        assert "--contour-mode [auto|silhouette|fixed]" in " ".join(shown.output.split()), command
