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
from femtools.transfer.sample import read_sample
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
    # face k does not depend on how many are drawn; zero scales give the mean
    np.testing.assert_array_equal(sample_faces(m, alb, 1, seed=7)[0][0], a[0][0])
    V0, C0 = sample_faces(m, alb, 1, seed=7, id_scale=0, exp_scale=0, tex_scale=0)[0]
    np.testing.assert_allclose(V0, m.synthesize(m.mu_alpha, m.mu_beta))
    np.testing.assert_allclose(C0, np.clip(alb.mean, 0, 1))


def test_sample_stage_and_cli(inputs, transferred, tmp_path):
    from femtools_cli.main import main

    root, *_ = inputs
    out, _ = transferred
    r = sample_stage(root / "bundle", out, tmp_path / "s", SampleOptions(n=4, image_size=(120, 120)))
    assert len(r.objs) == 4 and all(p.is_file() for p in r.objs + r.colors) and r.grid_png.is_file()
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
    with pytest.raises(InputError, match=r"not a sample output \(no parameters.npz\)"):
        read_sample(out)
    (tmp_path / "s" / "face_003.obj").unlink()
    with pytest.raises(InputError, match="face_003.obj: missing"):
        read_sample(tmp_path / "s")
    with pytest.raises(InputError, match=r"not a sample output \(no parameters.npz\)"):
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
