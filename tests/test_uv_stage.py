"""The uv stage end to end on the analytic donor: artifacts, model UVs, texture round trip,
atomic failure, options and CLI."""

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner

from femtools.errors import InputError, OptionsError
from femtools.uv.bake import sample_texture
from femtools.uv.model_uv import model_uv
from femtools.uv.stage import UV_FILES, UVOptions, pc_file, uv_stage
from femtools.uv.unwrap import unwrap_disc
from tests import transfer_fixtures as tf


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    from femtools.transfer import TransferOptions, transfer_stage

    root, donor, V, F = tf.write_stage_inputs(tmp_path_factory.mktemp("uv"))
    transfer_stage(root / "register", root / "donor.mat", root / "transfer", TransferOptions(qa=False))
    return root, donor, V, F


@pytest.fixture(scope="module")
def done(inputs):
    root, *_ = inputs
    out = root / "uv"
    return out, uv_stage(root / "donor.mat", root / "transfer", out, UVOptions(texture_size=256, components="3",
                                                                              image_size=(160, 160)))


def test_stage_writes_everything(inputs, done):
    root, donor, V, F = inputs
    out, r = done
    for key in ("donor_uv", "model_uv", "texture_mean_png", "texture_mean", "texture_std", "texture_mask", "uv",
                "options", "report"):
        assert (out / UV_FILES[key]).is_file(), key
    assert [p.name for p in sorted(out.glob("texture_pc_*.npy"))] == [pc_file(k) for k in range(3)]
    assert np.load(out / "texture_mean.npy").shape == (256, 256, 3)
    assert np.load(out / pc_file(2)).dtype == np.float32
    assert np.allclose(np.load(out / "texture_std.npy"), donor.tex_std[:3])
    assert np.load(out / "donor_uv.npy").shape == (donor.n_vertices, 2)
    meta = json.loads((out / "uv.json").read_text())
    assert meta["layout"]["bijective"] and meta["model"]["n_flipped"] == 0 and meta["model"]["n_seam_faces"] == 0
    assert r.layout.bijective and r.n_components == 3
    assert (out / "qa" / "figures" / "texture_maps.png").is_file()
    assert (out / "qa" / "figures" / "uv_layout.png").is_file()


def test_texture_at_model_uvs_is_the_albedo(inputs, done):
    from femtools.transfer import load_albedo

    root, donor, V, F = inputs
    out, r = done
    tex = np.load(out / "texture_mean.npy")
    muv = np.load(out / "model_uv.npy")
    albedo = load_albedo(root / "transfer")
    diff = np.abs(sample_texture(tex, muv) - albedo.mean)
    assert diff.mean() < 2e-3 and diff.max() < 0.03
    assert r.roundtrip["p99"] < 0.02
    # component maps read back the transferred (unscaled) basis as well
    pc = np.load(out / pc_file(0))
    b0 = np.asarray(albedo.basis[:, 0], dtype=np.float64).reshape(-1, 3)
    err = np.abs(sample_texture(pc, muv) - b0)
    assert err.mean() < 0.02 * np.abs(b0).max()


def test_model_uv_is_barycentric_on_donor_layout(inputs):
    from femtools.transfer import load_map

    root, donor, V, F = inputs
    cmap = load_map(root / "transfer" / "correspondence.npz")
    lay = unwrap_disc(donor.shape_mean, donor.F)
    m = model_uv(cmap, lay, F)
    expect = (cmap.bary[..., None] * lay.uv[cmap.corners]).sum(1)
    assert np.allclose(m.uv, expect)
    assert m.n_flipped == 0 and (m.chart == 0).all()
    # reversing the model's faces flips every triangle, and the count says so
    assert model_uv(cmap, lay, F[:, ::-1]).n_flipped == len(F)


def test_model_uv_rejects_other_donor(inputs):
    from femtools.transfer import load_map

    root, donor, V, F = inputs
    cmap = load_map(root / "transfer" / "correspondence.npz")
    Vd, Fd = tf.donor_mesh()
    small = unwrap_disc(Vd[: 21 * 21], tf.grid_faces(20, 20))
    with pytest.raises(InputError, match="different donor"):
        model_uv(cmap, small, F)


def test_failure_writes_nothing_and_keeps_earlier_output(inputs, done, tmp_path):
    from femtools.datasets.bfm2009 import write_bfm2009

    root, donor, V, F = inputs
    out, _ = done
    # a donor that is not a disc: one face duplicated (an edge shared by three faces)
    bad_path = tmp_path / "bad.mat"
    Fdup = donor.F.copy()
    Fdup[0] = Fdup[1]
    write_bfm2009(bad_path, dataclasses.replace(donor, F=Fdup))
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    with pytest.raises(InputError):
        uv_stage(bad_path, root / "transfer", out, UVOptions(texture_size=64, render=False))
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before
    fresh = tmp_path / "fresh"
    with pytest.raises(InputError):
        uv_stage(bad_path, root / "transfer", fresh, UVOptions(texture_size=64, render=False))
    assert not fresh.exists() and not list(tmp_path.glob(".fresh*"))
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    with pytest.raises(InputError, match="not a uv output"):
        uv_stage(root / "donor.mat", root / "transfer", other, UVOptions(texture_size=64, render=False))
    with pytest.raises(InputError, match="not a transfer output"):
        uv_stage(root / "donor.mat", root / "register", tmp_path / "x", UVOptions(render=False))


def test_non_disc_donor_message(inputs, tmp_path):
    from femtools.datasets.bfm2009 import write_bfm2009

    root, donor, V, F = inputs
    # drop a block of faces in the middle: a hole -> two boundary loops
    c = donor.shape_mean[donor.F].mean(1)
    keep = ~((np.abs(c[:, 0] - 100) < 10) & (np.abs(c[:, 1] - 80) < 10))
    p = tmp_path / "holey.mat"
    write_bfm2009(p, dataclasses.replace(donor, F=donor.F[keep]))
    with pytest.raises(InputError, match=r"holey.mat.*donor with no UV-able disc"):
        uv_stage(p, root / "transfer", tmp_path / "o", UVOptions(render=False))


def test_options_help_and_validation():
    for f in dataclasses.fields(UVOptions):
        assert f.metadata.get("help"), f.name
    with pytest.raises(OptionsError):
        UVOptions(components="some")
    with pytest.raises(OptionsError):
        UVOptions(texture_size=4)
    with pytest.raises(OptionsError):
        UVOptions(method="abf")
    assert UVOptions(components="5").n_components(3) == 3 and UVOptions().n_components(7) == 7


def test_cli(inputs, tmp_path):
    from femtools_cli.main import main

    root, *_ = inputs
    res = CliRunner().invoke(main, ["uv", "--help"])
    assert res.exit_code == 0 and "--texture-size" in res.output and "--dilation-px" in res.output
    out = tmp_path / "cli_uv"
    res = CliRunner().invoke(main, ["uv", str(root / "donor.mat"), str(root / "transfer"), str(out),
                                    "--texture-size", "64", "--components", "1", "--no-render"])
    assert res.exit_code == 0, res.output
    assert "bijective" in res.output and (out / pc_file(0)).is_file() and not (out / pc_file(1)).exists()
    res = CliRunner().invoke(main, ["uv", str(root / "donor.mat"), str(tmp_path), str(tmp_path / "o2")])
    assert res.exit_code != 0 and "not a transfer output" in res.output


def test_recorded_paths_work_from_another_working_directory(inputs, tmp_path, monkeypatch):
    """Issue: transfer.json recorded "bundle_dir": "out/model" and `femtools uv` failed elsewhere."""
    import shutil

    from femtools.transfer import TransferOptions, read_transfer, transfer_stage
    from femtools_cli.main import main

    root, *_ = inputs
    build = tmp_path / "work" / "out"
    build.mkdir(parents=True)
    for name in ("bundle", "register"):
        shutil.copytree(root / name, build / name)
    shutil.copy(root / "donor.mat", build / "donor.mat")
    tf.write_registration(build / "register", np.load(build / "register" / "step3_vertices.npy"),
                          bundle="out/bundle")  # as `femtools register out/bundle ...` records it, from work/
    monkeypatch.chdir(tmp_path / "work")
    transfer_stage("out/register", "out/donor.mat", "out/transfer", TransferOptions(qa=False))
    recorded = json.loads((build / "transfer" / "transfer.json").read_text())["bundle_dir"]
    assert not recorded.startswith("/") and recorded == "../bundle"  # relative to the transfer folder
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert read_transfer(build / "transfer").bundle_dir.resolve() == (build / "bundle").resolve()
    res = CliRunner().invoke(main, ["uv", str(build / "donor.mat"), str(build / "transfer"), str(build / "uv"),
                                    "--texture-size", "64", "--components", "1", "--no-render"])
    assert res.exit_code == 0, res.output
