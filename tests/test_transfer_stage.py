"""The transfer and sample stages end to end on the analytic donor: every artifact written,
atomically, and nothing (or the earlier output intact) on failure; sampling is seeded."""

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner

from femtools.errors import InputError
from femtools.transfer import (
    TRANSFER_FILES,
    SampleOptions,
    TransferOptions,
    load_albedo,
    load_map,
    sample_faces,
    sample_stage,
    transfer_albedo,
    transfer_stage,
)
from femtools.transfer.sample import read_sample, sample_parameters
from tests import transfer_fixtures as tf


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A bundle on the model grid, a registration dir (model lies on the donor), the donor .mat."""
    return tf.write_stage_inputs(tmp_path_factory.mktemp("transfer"))


@pytest.fixture(scope="module")
def transferred(inputs):
    root, *_ = inputs
    out = root / "out"
    return out, transfer_stage(root / "register", root / "donor.mat", out, TransferOptions(image_size=(200, 200)))


def test_stage_writes_everything(inputs, transferred):
    root, donor, V, F = inputs
    out, r = transferred
    for key, fname in TRANSFER_FILES.items():
        assert (out / fname).is_file(), fname
        assert r.paths[key] == out / fname
    assert not [p for p in out.parent.iterdir() if "femtools-tmp" in p.name]
    cmap = load_map(out / "correspondence.npz")
    assert cmap.mode == "barycentric" and cmap.n_vertices == len(V)
    alb = load_albedo(out)
    from femtools.datasets.bfm2009 import read_bfm2009

    expect = transfer_albedo(cmap, read_bfm2009(root / "donor.mat"))
    np.testing.assert_allclose(alb.mean, expect.mean)
    assert np.abs(alb.mean - tf.albedo(V)).max() < 0.01  # the analytic truth, through the .mat round trip
    labels = np.load(out / "segments_labels.npy")
    W = np.load(out / "segments_weights.npy")
    assert labels.shape == (len(V),) and W.shape == (len(V), 3)
    np.testing.assert_allclose(W.sum(axis=1), 1.0)
    seg = json.loads((out / "segments.json").read_text())
    names = list(read_bfm2009(root / "donor.mat").segment_names)  # the BFM 2009 layout names them
    assert seg["names"] == names and len(names) == 3 and sum(seg["label_counts"].values()) == len(V)
    summary = json.loads((out / "transfer.json").read_text())
    assert summary["distance_mm"]["max"] < 1e-2 and summary["orthonormalised"] is False
    assert 0 < summary["gram"]["max_offdiag_cosine"] < 1 and summary["warnings"] == []
    assert json.loads((out / "options.json").read_text())["stage"] == "transfer"
    html = (out / "qa" / "index.html").read_text()
    for fig in ("albedo_compare", "albedo_mean_face", "segments", "distance_heat", "distance_hist"):
        assert (out / "qa" / "figures" / f"{fig}.png").is_file() and fig in html
    assert r.far_fraction == 0.0 and list(r.segment_names) == names


def test_nearest_mode_and_reused_map(inputs, transferred, tmp_path):
    root, _, V, _ = inputs
    out, _ = transferred
    r = transfer_stage(root / "register", root / "donor.mat", tmp_path / "n", TransferOptions(mode="nearest", qa=False),
                       correspondence=out / "correspondence.npz")
    assert r.mode == "nearest" and "report" not in r.paths
    nearest = load_albedo(tmp_path / "n").mean
    bary = load_albedo(out).mean
    truth = tf.albedo(V)
    assert np.abs(nearest - truth).mean() > 5 * np.abs(bary - truth).mean()


def _snapshot(d):
    return {p.relative_to(d): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_failures_write_nothing(inputs, transferred, tmp_path, donor):
    from femtools.datasets.bfm2009 import write_bfm2009

    root, big, V, _ = inputs
    out, _ = transferred
    write_bfm2009(tmp_path / "other.mat", donor)  # 6 vertices: not the donor the map was made for
    before = _snapshot(out)
    opts = TransferOptions(qa=False)
    with pytest.raises(InputError, match="6 vertices but the registration"):
        transfer_stage(root / "register", tmp_path / "other.mat", out, opts)
    # without the registration record, the map itself disagrees with the donor
    bare_reg = tf.write_registration(tmp_path / "reg_only_vertices", V)
    with pytest.raises(InputError, match=r"correspondence.npz: map refers to \d+ donor vertices"):
        transfer_stage(bare_reg, tmp_path / "other.mat", tmp_path / "x", opts, bundle_dir=root / "bundle",
                       correspondence=out / "correspondence.npz")
    assert _snapshot(out) == before and not (tmp_path / "x").exists()
    bad = tf.write_registration(tmp_path / "reg_bad", V[:-3])
    with pytest.raises(InputError, match="registered vertices but the model bundle has"):
        transfer_stage(bad, root / "donor.mat", tmp_path / "y", opts, bundle_dir=root / "bundle")
    with pytest.raises(InputError, match="does not record the model bundle"):
        transfer_stage(bad, root / "donor.mat", tmp_path / "y", opts)
    bare = dataclasses.replace(big, segments=None, segment_names=())
    write_bfm2009(tmp_path / "bare.mat", bare)
    with pytest.raises(InputError, match="no segmentation"):
        transfer_stage(root / "register", tmp_path / "bare.mat", tmp_path / "y",
                       TransferOptions(segments="require", qa=False))
    assert not (tmp_path / "y").exists()
    r = transfer_stage(root / "register", tmp_path / "bare.mat", tmp_path / "z", opts)  # auto: skipped, noted
    assert r.segment_names == () and "segments_labels" not in r.paths and any("segment" in w for w in r.warnings)
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="not a transfer output"):
        transfer_stage(root / "register", root / "donor.mat", tmp_path / "data", opts)
    assert (tmp_path / "data" / "keep.txt").read_text() == "mine"
    with pytest.raises(InputError, match="donor.obj"):
        transfer_stage(root / "register", tmp_path / "donor.obj", tmp_path / "w", opts)


def test_far_registration_warns(inputs, tmp_path):
    root, _, V, _ = inputs
    reg = tf.write_registration(tmp_path / "reg", V + [0.0, 0.0, 5.0])  # 5 mm off the surface
    r = transfer_stage(reg, root / "donor.mat", tmp_path / "o", TransferOptions(qa=False), bundle_dir=root / "bundle")
    assert r.far_fraction > 0.9 and any("more than 3.0 mm" in w for w in r.warnings)


def test_sample_faces_deterministic(inputs, transferred):
    from femtools.model import load_bundle

    root, *_ = inputs
    out, _ = transferred
    m, alb = load_bundle(root / "bundle"), load_albedo(out)
    a = sample_faces(m, alb, 3, seed=7)
    b = sample_faces(m, alb, 3, seed=7)
    c = sample_faces(m, alb, 3, seed=8)
    assert len(a) == 3
    for (Va, Ca), (Vb, Cb) in zip(a, b):
        assert Va.shape == (m.n_vertices, 3) and Ca.shape == (m.n_vertices, 3)
        assert Ca.min() >= 0 and Ca.max() <= 1
        np.testing.assert_array_equal(Va, Vb)
        np.testing.assert_array_equal(Ca, Cb)
    assert not np.allclose(a[0][1], c[0][1]) and not np.allclose(a[0][0], c[0][0])
    assert not np.allclose(a[0][1], a[1][1])  # the albedo varies between faces
    # face k does not depend on how many are drawn (its draw is the same, and it is synthesised
    # alone: a batched product may round differently by CPU and batch shape); zero scales give
    # the mean
    (V1, C1), = sample_faces(m, alb, 1, seed=7)
    np.testing.assert_array_equal(V1, a[0][0])
    np.testing.assert_array_equal(C1, a[0][1])
    p1, p3 = sample_parameters(m, alb, 1, seed=7), sample_parameters(m, alb, 3, seed=7)
    for key in p1:
        np.testing.assert_array_equal(p1[key][0], p3[key][0])
    V0, C0 = sample_faces(m, alb, 1, seed=7, id_scale=0, exp_scale=0, tex_scale=0)[0]
    np.testing.assert_allclose(V0, m.synthesize(m.mu_alpha, m.mu_beta))
    np.testing.assert_allclose(C0, np.clip(alb.mean, 0, 1))


def test_sample_stage_and_cli(inputs, transferred, tmp_path):
    from femtools_cli.main import main

    root, *_ = inputs
    out, _ = transferred
    r = sample_stage(root / "bundle", out, tmp_path / "s", SampleOptions(n=4, image_size=(120, 120)))
    assert len(r.objs) == 4 and all(p.is_file() for p in r.objs + r.colors + r.plys) and r.grid_png.is_file()
    assert r.textured == () and not list((tmp_path / "s").glob("*_textured*"))  # no uv output given
    p = np.load(r.parameters)
    assert p["alpha"].shape[0] == 4 and p["albedo_coeffs"].shape == (4, 5)
    assert r.summary() == {"faces": 4, "grid": str(tmp_path / "s" / "faces.png")}
    assert json.loads((tmp_path / "s" / "options.json").read_text())["stage"] == "sample"
    # read back: the same faces sample_faces draws for these options
    from femtools.mesh import read_mesh
    from femtools.model import load_bundle

    back = read_sample(tmp_path / "s")
    assert back.n_faces == 4 and back.objs == r.objs and back.grid_png == r.grid_png
    np.testing.assert_array_equal(back.parameters["alpha"], p["alpha"])
    V2, C2 = sample_faces(load_bundle(root / "bundle"), load_albedo(out), 4, seed=0)[2]
    np.testing.assert_allclose(read_mesh(back.objs[2]).V, V2, atol=1e-5)  # OBJ text precision
    np.testing.assert_array_equal(np.load(back.colors[2]), C2)
    # the PLY holds the same face with its albedo as 8-bit vertex colours
    from femtools.mesh.ply import read_ply_colors

    assert back.plys == r.plys and back.textured == ()
    mesh, colors = read_ply_colors(back.plys[2])
    np.testing.assert_array_equal(mesh.V, V2)
    np.testing.assert_array_equal(mesh.F, load_bundle(root / "bundle").faces)
    np.testing.assert_array_equal(colors, np.round(C2 * 255) / 255)
    with pytest.raises(InputError, match=r"not a sample output \(no parameters.npz\)"):
        read_sample(out)
    (tmp_path / "s" / "face_003.obj").unlink()
    with pytest.raises(InputError, match="face_003.obj: missing"):
        read_sample(tmp_path / "s")
    (tmp_path / "s" / "face_001.ply").unlink()
    with pytest.raises(InputError, match="face_001.ply: missing"):
        read_sample(tmp_path / "s")
    with pytest.raises(InputError, match=r"a femtools transfer output, not a sample output"):
        sample_stage(root / "bundle", out, out, SampleOptions(n=1, figure=False))  # would replace the transfer
    with pytest.raises(InputError, match="not a model bundle"):
        sample_stage(out, out, tmp_path / "s2", SampleOptions(n=1, figure=False))
    assert not (tmp_path / "s2").exists()
    res = CliRunner().invoke(main, ["sample", str(root / "bundle"), str(out), str(tmp_path / "c"), "--n", "2",
                                    "--seed", "1", "--no-figure"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert (tmp_path / "c" / "face_001.obj").is_file() and not (tmp_path / "c" / "faces.png").exists()
    res = CliRunner().invoke(main, ["transfer", str(root / "register"), str(root / "donor.mat"), str(tmp_path / "t"),
                                    "--mode", "nearest", "--no-qa"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert "nearest" in res.output and (tmp_path / "t" / "albedo_basis.npy").is_file()
    res = CliRunner().invoke(main, ["transfer", str(tmp_path / "nowhere"), str(root / "donor.mat"),
                                    str(tmp_path / "t2")], catch_exceptions=False)
    assert res.exit_code == 2 and "nowhere" in res.output and not (tmp_path / "t2").exists()


@pytest.fixture(scope="module")
def uv_out(inputs, transferred):
    """A uv output (all 5 components, 128 px) of the transferred albedo."""
    from femtools.uv.stage import UVOptions, uv_stage

    root, *_ = inputs
    out, _ = transferred
    uv_stage(root / "donor.mat", out, root / "uv", UVOptions(texture_size=128, render=False))
    return root / "uv"


def test_sample_textured_objs(inputs, transferred, uv_out, tmp_path):
    from PIL import Image

    from femtools.mesh import read_obj
    from femtools.model import load_bundle
    from femtools.uv.bake import sample_texture
    from femtools_cli.main import main

    root, *_ = inputs
    out, _ = transferred
    model = load_bundle(root / "bundle")
    # tex_scale: the analytic donor's components are faint (std <= 0.08 over unit columns of 3n entries);
    # scaled up, each face's texture differs visibly and a texture ignoring the coefficients fails
    r = sample_stage(root / "bundle", out, tmp_path / "s", SampleOptions(n=3, figure=False, tex_scale=150.0),
                     uv_dir=uv_out)
    assert len(r.textured) == 3 and r.warnings == ()
    back = read_sample(tmp_path / "s")
    assert back.textured == r.textured
    coeffs = back.parameters["albedo_coeffs"]
    muv = np.load(uv_out / "model_uv.npy")
    std = np.load(uv_out / "texture_std.npy")
    pcs = [np.load(uv_out / f"texture_pc_{j:03d}.npy").astype(np.float64) for j in range(5)]
    for k, obj in enumerate(r.textured):
        lines = obj.read_text().splitlines()
        assert lines[:2] == [f"mtllib face_{k:03d}_textured.mtl", f"usemtl face_{k:03d}_textured"]
        assert f"map_Kd face_{k:03d}_textured.png" in obj.with_suffix(".mtl").read_text()
        mesh = read_obj(obj)
        np.testing.assert_allclose(mesh.V, read_obj(back.objs[k]).V)
        np.testing.assert_array_equal(mesh.faces, model.faces)
        np.testing.assert_array_equal(mesh.faces_uv, model.faces)
        np.testing.assert_allclose(mesh.uv, muv, atol=1e-8)
        # the texture is the generative texture at the face's coefficients ...
        tex = np.load(uv_out / "texture_mean.npy").astype(np.float64) + sum(
            coeffs[k, j] * std[j] * pcs[j] for j in range(5))
        with Image.open(obj.with_suffix(".png")) as im:
            png = np.asarray(im, dtype=np.float64) / 255
        assert np.abs(png - np.clip(tex, 0, 1)).max() <= 0.5 / 255 + 1e-4  # float32 sum, 8-bit rounding
        # ... so read at the model UVs it is the face's per-vertex albedo
        diff = np.abs(sample_texture(png, muv) - np.load(back.colors[k]))
        assert diff.mean() < 0.01 and np.percentile(diff, 99) < 0.05
    # the first faces' textures differ (each face has its own albedo)
    with Image.open(r.textured[0].with_suffix(".png")) as a, Image.open(r.textured[1].with_suffix(".png")) as b:
        assert np.abs(np.asarray(a, float) - np.asarray(b, float)).mean() > 1
    r.textured[2].with_suffix(".png").unlink()
    with pytest.raises(InputError, match="face_002_textured.png: missing"):
        read_sample(tmp_path / "s")
    res = CliRunner().invoke(main, ["sample", str(root / "bundle"), str(out), str(tmp_path / "c"), "--n", "1",
                                    "--no-figure", "--uv-dir", str(uv_out)], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert (tmp_path / "c" / "face_000_textured.png").is_file() and (tmp_path / "c" / "face_000.ply").is_file()


def test_sample_textures_with_fewer_components_and_bad_uv(inputs, transferred, uv_out, tmp_path):
    import shutil

    root, *_ = inputs
    out, _ = transferred
    few = tmp_path / "uv2"
    shutil.copytree(uv_out, few)
    meta = json.loads((few / "uv.json").read_text())
    meta["texture"]["n_components"] = 2
    (few / "uv.json").write_text(json.dumps(meta))
    np.save(few / "texture_std.npy", np.load(uv_out / "texture_std.npy")[:2])
    r = sample_stage(root / "bundle", out, tmp_path / "s", SampleOptions(n=1, figure=False), uv_dir=few)
    assert any("first 2 of the 5 albedo components" in w for w in r.warnings)
    from femtools.transfer.sample import albedo_textures
    from femtools.uv.artifacts import read_uv

    c = read_sample(tmp_path / "s").parameters["albedo_coeffs"]
    np.testing.assert_allclose(albedo_textures(read_uv(few), c), albedo_textures(read_uv(uv_out), c[:, :2]))
    assert not np.allclose(albedo_textures(read_uv(uv_out), c), albedo_textures(read_uv(uv_out), c[:, :2]))
    # a uv output of another model, or of another donor, or no uv output: refused, nothing written
    np.save(few / "model_uv.npy", np.load(uv_out / "model_uv.npy")[:-1])
    with pytest.raises(InputError, match="model_uv.npy: .* model UVs but the model has"):
        sample_stage(root / "bundle", out, tmp_path / "x", SampleOptions(n=1, figure=False), uv_dir=few)
    np.save(few / "model_uv.npy", np.load(uv_out / "model_uv.npy"))
    np.save(few / "texture_std.npy", np.load(uv_out / "texture_std.npy")[:2] * 1.1)
    with pytest.raises(InputError, match="texture_std.npy: .*another donor"):
        sample_stage(root / "bundle", out, tmp_path / "x", SampleOptions(n=1, figure=False), uv_dir=few)
    with pytest.raises(InputError, match="not a uv output"):
        sample_stage(root / "bundle", out, tmp_path / "x", SampleOptions(n=1, figure=False), uv_dir=out)
    assert not (tmp_path / "x").exists()
