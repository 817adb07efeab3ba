"""Several photos of one person, one identity and albedo from all of them (issue 19):
:func:`femtools.tracking.photos.fit_photos` and its stage (``femtools fit BUILD PHOTOS_DIR OUT``)."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from bench_photos_identity import identity_error_mm, synthetic_photos  # noqa: E402


@pytest.fixture(scope="module")
def fb(small_build):
    from femtools.fitting.build import load_fit_build

    return load_fit_build(small_build)


def _folder(tmp_path, small_build, n=3, seed=0, *, landmarks=True, name="photos"):
    """``n`` synthetic photos (one camera: the generic folder holds one) written as a frame folder, no depth."""
    from femtools.rgbd.folder import write_folder

    frames, truth = synthetic_photos(small_build, n, seed, scales=(1.0,))
    if not landmarks:
        frames = [replace(f, landmarks=None, landmark_scheme=None) for f in frames]
    return write_folder(tmp_path / name, frames), truth


def test_more_photos_give_a_lower_identity_error(fb, small_build):
    """Mean over 4 people of the identity error (neutral mesh vs truth, face region): 1 photo
    2.32 mm, 3 photos 1.50 mm, 7 photos 1.41 mm measured on the small build (ratios 0.65 and 0.61);
    a single person can gain little (one of the four: 1.66 -> 1.65 mm), so only the mean is held
    to a margin, 0.8."""
    from femtools.tracking.photos import PhotosOptions, fit_photos

    err = {n: [] for n in (1, 3, 7)}
    for seed in range(4):
        for n in err:
            frames, truth = synthetic_photos(small_build, n, seed)
            r = fit_photos(fb, frames, PhotosOptions(level="full"))
            assert len(r.photos) == n and r.landmark_rms_px < 4.0
            err[n].append(identity_error_mm(fb, r.alpha, truth["alpha"]))
    m = {n: float(np.mean(v)) for n, v in err.items()}
    assert m[3] < 0.8 * m[1] and m[7] < 0.8 * m[1], m


def test_photos_differ_in_size_each_keeps_its_camera(fb, small_build):
    from femtools.tracking.photos import fit_photos

    frames, _ = synthetic_photos(small_build, 3, 1)
    r = fit_photos(fb, frames)
    assert [p.camera.width for p in r.photos] == [640, 480, 640]
    assert r.albedo_coeffs is not None and all(p.sh is not None for p in r.photos)
    assert all(np.isfinite(p.landmark_rms_px) and p.landmark_rms_px < 4.0 for p in r.photos)
    assert r.convergence["lm_steps"] > 0 and r.convergence["cost_end"] <= r.convergence["cost_start"]


def test_outputs_exist_and_round_trip(fb, small_build, tmp_path):
    from femtools.mesh import read_obj
    from femtools.tracking.photos_stage import PHOTOS_FILES, fit_photos_stage, read_photos

    folder, _ = _folder(tmp_path, small_build)
    r = fit_photos_stage(fb, folder, tmp_path / "out")
    out = read_photos(tmp_path / "out")
    assert out.record["status"] in ("converged", "not_converged") and len(out.record["photos"]) == 3
    assert out.record["status"] == ("converged" if r.result.convergence["converged"] else "not_converged")
    np.testing.assert_allclose(out.parameters["alpha"], r.result.alpha)
    np.testing.assert_allclose(out.parameters["beta"], np.stack([p.beta for p in r.result.photos]))
    assert out.parameters["R"].shape == (3, 3, 3) and out.parameters["sh"].shape[0] == 3
    mesh = read_obj(out.identity)
    np.testing.assert_allclose(mesh.V, r.result.neutral_vertices(fb.full.model), atol=1e-4)
    assert out.albedo.shape == (fb.full.n_vertices, 3) and np.isfinite(out.albedo).all()
    assert len(out.meshes) == 3 and all(m.is_file() for m in out.meshes)
    for key in ("options", "report"):
        assert (tmp_path / "out" / PHOTOS_FILES[key]).is_file()
    # rerun into the same output: replaced, as a stage output is
    fit_photos_stage(fb, folder, tmp_path / "out")
    assert read_photos(tmp_path / "out").record["status"] == out.record["status"]


def test_a_landmark_rms_above_the_limit_is_diverged_not_a_success(fb, small_build, tmp_path):
    """The photos' fit is judged as ``femtools fit``'s: a photo whose final landmark RMS (640 wide)
    exceeds ``max_landmark_rms_px`` makes the joint fit diverged, written but marked, exit status 4."""
    from femtools.tracking.photos import PhotosOptions
    from femtools.tracking.photos_stage import fit_photos_stage, photos_status, read_photos
    from femtools_cli.main import main

    folder, _ = _folder(tmp_path, small_build)
    r = fit_photos_stage(fb, folder, tmp_path / "out", PhotosOptions(max_landmark_rms_px=1e-3))
    assert r.status == "diverged" and read_photos(tmp_path / "out").record["status"] == "diverged"
    assert any("landmark RMS" in w for w in r.warnings), r.warnings
    status, why = photos_status(r.result, PhotosOptions())
    assert status in ("converged", "not_converged"), why
    images, camera = _photo_folder(tmp_path, small_build)
    res = CliRunner().invoke(main, ["fit", str(small_build), str(images), str(tmp_path / "cli"), "--intrinsics",
                                    str(camera), "--max-landmark-rms-px", "0.001"])
    assert res.exit_code == 4 and "diverged" in res.output, res.output
    assert read_photos(tmp_path / "cli").record["status"] == "diverged"


def _photo_folder(tmp_path, small_build, n=3, seed=0, *, name="images"):
    """``n`` synthetic photos as a folder of PNGs with their ``landmarks.csv`` (by frame number, in
    name order) and the camera file they were rendered with: what a user's folder of photos holds."""
    from femtools.rgbd.images import write_color
    from femtools.rgbd.landmarks2d import LandmarkTrack, write_landmarks2d

    frames, truth = synthetic_photos(small_build, n, seed, scales=(1.0,))
    folder = tmp_path / name
    folder.mkdir()
    for k, f in enumerate(frames):
        write_color(folder / f"photo_{k + 1}.png", f.rgb)
    write_landmarks2d(folder / "landmarks.csv", LandmarkTrack(frames=np.arange(n), scheme=frames[0].landmark_scheme,
                                                              points=np.stack([f.landmarks for f in frames]),
                                                              source="landmarks.csv"))
    camera = tmp_path / f"{name}_camera.json"
    frames[0].color_camera.write(camera)
    return folder, camera


def _cli(*args):
    from femtools_cli.main import main

    return CliRunner().invoke(main, ["fit", *[str(a) for a in args]])


def test_cli_fits_all_photos(small_build, tmp_path):
    from femtools.rgbd.photos import is_image_folder
    from femtools.tracking.photos_stage import read_photos

    folder, camera = _photo_folder(tmp_path, small_build)
    assert is_image_folder(folder)
    res = _cli(small_build, folder, tmp_path / "out", "--intrinsics", camera)
    assert res.exit_code == 0, res.output
    assert len(read_photos(tmp_path / "out").meshes) == 3
    # --frame-index fits one photo of the folder, as for any sequence
    res = _cli(small_build, folder, tmp_path / "one", "--intrinsics", camera, "--frame-index", 1)
    assert res.exit_code == 0 and (tmp_path / "one" / "fit.json").is_file(), res.output


def test_bad_input(monkeypatch, small_build, tmp_path):
    from femtools.errors import InputError
    from femtools.tracking.photos import fit_photos

    with pytest.raises(InputError, match="no photos"):
        fit_photos(None, [])
    # a folder with no images
    empty = tmp_path / "empty"
    empty.mkdir()
    res = _cli(small_build, empty, tmp_path / "o1")
    assert res.exit_code == 2 and str(empty) in res.output and len(res.output.strip().splitlines()) == 1
    # an unreadable image: one line naming it, nothing written
    folder, camera = _photo_folder(tmp_path, small_build, name="broken")
    bad = sorted(folder.glob("*.png"))[1]
    bad.write_bytes(b"not an image")
    res = _cli(small_build, folder, tmp_path / "o2", "--intrinsics", camera)
    assert res.exit_code == 2 and bad.name in res.output and len(res.output.strip().splitlines()) == 1, res.output
    assert not (tmp_path / "o2").exists()
