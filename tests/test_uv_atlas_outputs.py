"""The model atlas in the outputs beyond fit.obj / fit.glb (issue 21): ``track.glb`` and the multi-photo
fit's ``identity.obj`` carry the atlas's UVs per face corner (split at its seams) and the fused texture
where one was made, the PCA albedo texture otherwise."""

from types import SimpleNamespace

import numpy as np

from femtools.uv.artifacts import read_model_uv
from tests.test_gltf import Glb, validate
from tests.test_uv_atlas import head  # noqa: F401  (the fixture: the uv stage on a model past the donor)


def _image_bytes(g: Glb) -> bytes:
    v = g.g.bufferViews[g.g.images[0].bufferView]
    return bytes(g.blob[(v.byteOffset or 0):(v.byteOffset or 0) + v.byteLength])


def _corner_uv(g: Glb) -> np.ndarray:
    st = g.attr("TEXCOORD_0").astype(np.float64)
    return np.column_stack([st[:, 0], 1.0 - st[:, 1]])[g.faces()]


def _fake_track(model, n_frames=3):
    rng = np.random.default_rng(0)
    frames = [SimpleNamespace(frame=i, fitted=True, status="tracked", beta=model.mu_beta + 0.1 * rng.normal(
        size=model.exp_dims) * model.sigma_beta, R=np.eye(3), t=np.array([0.0, 0.0, 600.0])) for i in range(n_frames)]
    return SimpleNamespace(frames=frames, identity=SimpleNamespace(alpha=model.mu_alpha, albedo_coeffs=np.zeros(3)),
                           level="full")


def test_track_glb_has_the_atlas_corners_and_the_fused_texture(head, tmp_path):  # noqa: F811
    from femtools.model.bundle import load_bundle
    from femtools.tracking.track_glb import write_track_glb
    from femtools.uv.bake import write_png

    root, out, _, F = head
    build = tmp_path / "build"
    build.mkdir()
    (build / "model").symlink_to(root / "bundle", target_is_directory=True)
    (build / "uv").symlink_to(out, target_is_directory=True)
    model = load_bundle(root / "bundle")
    atlas = read_model_uv(out, atlas=True)
    assert len(atlas.seams) > 10  # the case: per-vertex UVs would cross the charts
    fused = write_png(tmp_path / "texture.png", np.random.default_rng(1).uniform(size=(64, 64, 3)))
    stamps = {0: 0.0, 1: 0.1, 2: 0.2}
    for tex in (fused, None):
        path = tmp_path / f"track_{tex is None}.glb"
        write_track_glb(path, build, _fake_track(model), stamps, texture=tex)
        g = Glb(path)
        np.testing.assert_array_equal(g.model_vertex()[g.faces()], F)
        np.testing.assert_allclose(_corner_uv(g), atlas.uv[atlas.faces_uv], atol=1e-6)
        assert len(g.model_vertex()) == len(atlas.uv)  # one glTF vertex per atlas row
        if tex is not None:
            assert _image_bytes(g) == fused.read_bytes()  # the fused texture itself
        else:
            assert g.g.images[0].mimeType == "image/png" and len(_image_bytes(g)) > 100  # the PCA albedo
    validate(tmp_path / "track_False.glb", tmp_path / "track_True.glb")


def test_track_stage_writes_its_fused_texture_into_track_glb(small_build, small_frames, tmp_path):
    from femtools.tracking.stage import track_stage

    res = track_stage(small_build, small_frames / "seq_000", tmp_path / "track")
    assert "texture" in res.paths  # the default track fuses a texture
    g = Glb(res.paths["glb"])
    assert _image_bytes(g) == res.paths["texture"].read_bytes()
    atlas = read_model_uv(small_build / "uv", atlas=True)
    np.testing.assert_allclose(_corner_uv(g), atlas.uv[atlas.faces_uv], atol=1e-6)


def test_photos_identity_obj_has_the_atlas_corners_and_the_fused_texture(small_build, tmp_path):
    import sys
    from pathlib import Path

    from femtools.fitting.build import load_fit_build
    from femtools.mesh.obj import read_obj
    from femtools.rgbd.folder import write_folder
    from femtools.tracking.photos_stage import fit_photos_stage

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_photos_identity import synthetic_photos

    fb = load_fit_build(small_build)
    frames, _ = synthetic_photos(small_build, 2, 0, scales=(1.0,))
    r = fit_photos_stage(fb, write_folder(tmp_path / "photos", frames), tmp_path / "out")
    assert "texture" in r.paths  # the fused texture was made
    assert (tmp_path / "out" / "identity.png").read_bytes() == Path(r.paths["texture"]).read_bytes()
    obj = read_obj(tmp_path / "out" / "identity.obj")
    a = fb.full.atlas
    np.testing.assert_allclose(np.asarray(obj.uv)[np.asarray(obj.faces_uv)], a.uv[a.faces_uv], atol=1e-6)
    np.testing.assert_array_equal(np.asarray(obj.faces), np.asarray(fb.full.faces))
