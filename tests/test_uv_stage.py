"""The uv stage end to end on the analytic donor: artifacts, model UVs, texture round trip,
atomic failure, options and CLI."""

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner

from femtools.errors import InputError, OptionsError
from femtools.uv.artifacts import UV_FILES, pc_file
from femtools.uv.bake import sample_texture
from femtools.uv.model_uv import model_uv
from femtools.uv.stage import UVOptions, uv_stage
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


def cut_donor(donor, drop_faces):
    """``donor`` with faces removed and the vertices no face uses any more dropped (order kept).

    The bases keep their columns unit-norm with the standard deviations rescaled, so the model
    on the kept vertices is unchanged. Returns ``(DonorModel, old_to_new (n,) int64, -1 dropped)``.
    """
    keep_f = np.ones(len(donor.F), bool)
    keep_f[drop_faces] = False
    F = np.asarray(donor.F)[keep_f]
    used = np.unique(F)
    old_to_new = np.full(donor.n_vertices, -1, dtype=np.int64)
    old_to_new[used] = np.arange(len(used))

    def rows(basis, std):
        b = np.asarray(basis, dtype=np.float64).reshape(donor.n_vertices, 3, -1)[used].reshape(3 * len(used), -1)
        norm = np.linalg.norm(b, axis=0)
        return b / norm, np.asarray(std) * norm

    sb, ss = rows(donor.shape_basis, donor.shape_std)
    tb, ts = rows(donor.tex_basis, donor.tex_std)
    cut = dataclasses.replace(donor, shape_mean=donor.shape_mean[used], shape_basis=sb, shape_std=ss,
                              tex_mean=donor.tex_mean[used], tex_basis=tb, tex_std=ts, F=old_to_new[F],
                              segments=None if donor.segments is None else donor.segments[used])
    return cut, old_to_new


#: the hole cut into the analytic donor: centre and semi-axes (mm) of an ellipse in x, y
HOLE = (100.0, 80.0, 16.0, 10.0)


@pytest.fixture(scope="module")
def holey(inputs, tmp_path_factory):
    """The analytic donor with an elliptic hole where the model is closed, transferred and unwrapped."""
    from femtools.datasets.bfm2009 import write_bfm2009
    from femtools.transfer import TransferOptions, transfer_stage

    root, donor, V, F = inputs
    cx, cy, a, b = HOLE
    c = donor.shape_mean[donor.F].mean(1)
    cut, _ = cut_donor(donor, np.flatnonzero(((c[:, 0] - cx) / a) ** 2 + ((c[:, 1] - cy) / b) ** 2 < 1))
    d = tmp_path_factory.mktemp("holey")
    write_bfm2009(d / "holey.mat", cut)
    tf.write_registration(d / "register", V, bundle=root / "bundle", n_donor=cut.n_vertices)
    transfer_stage(d / "register", d / "holey.mat", d / "transfer", TransferOptions(qa=False))
    r = uv_stage(d / "holey.mat", d / "transfer", d / "uv", UVOptions(texture_size=128, components="2", dilation_px=2,
                                                                      image_size=(120, 120)))
    return d, cut, V, F, r


def test_donor_with_a_hole_is_unwrapped_and_the_hole_stays_empty(holey):
    from PIL import Image

    d, cut, V, F, r = holey
    meta = json.loads((d / "uv" / "uv.json").read_text())
    lay = meta["layout"]
    assert lay["method"] == "lscm" and lay["bijective"] and lay["n_holes"] == 1 and lay["max_covering"] == 1
    assert np.load(d / "uv" / "donor_uv.npy").shape == (cut.n_vertices, 2)  # donor vertex order, no fill vertex
    # the hole in the texture: no value at its centre, the dilation margin along its rim
    mask = np.asarray(Image.open(d / "uv" / "texture_mask.png"))[..., 0]
    u, v = meta["holes"][0]["uv_centre"]
    assert mask[int((1 - v) * 128), int(u * 128)] == 0
    hp = meta["texture"]["hole_pixels"]
    assert hp["empty"] > 0 and hp["margin"] > 0 and hp["empty"] + hp["margin"] == hp["total"]
    assert (mask == 128).sum() >= hp["margin"] and (mask == 0).sum() >= hp["empty"]
    html = (d / "uv" / "qa" / "index.html").read_text()
    assert "dilation margin" in html and "Donor holes" in html
    assert (d / "uv" / "qa" / "figures" / "uv_layout.png").is_file()


def test_model_vertices_over_the_hole_take_the_rim_uv_and_are_counted(holey):
    d, cut, V, F, r = holey
    meta = json.loads((d / "uv" / "uv.json").read_text())
    cx, cy, a, b = HOLE
    # the model is closed where the donor has the hole; how deep inside the ellipse each vertex is (mm, ~)
    rho = np.sqrt(((V[:, 0] - cx) / a) ** 2 + ((V[:, 1] - cy) / b) ** 2)
    depth = (1 - rho) * min(a, b)
    from femtools.transfer import load_map
    from femtools.uv.model_uv import hole_rim_of

    cmap = load_map(d / "transfer" / "correspondence.npz")
    layout_holes = [np.asarray(h) for h in r.layout.holes]
    on_rim = hole_rim_of(cmap, layout_holes) == 0
    over = on_rim & (cmap.surface_distance > 1.0)
    over_idx = np.flatnonzero(over)
    assert meta["model"]["n_over_hole"] == len(over_idx) == meta["holes"][0]["n_over_hole"] > 5
    # every vertex well inside the hole (> 3 mm) is over it; none outside the hole (the rim has 2 mm
    # triangles, so the cut ellipse is ragged by up to one of them)
    assert over[depth > 3.0].all() and not over[depth < -2.5].any()
    assert meta["model"]["n_on_hole_rim"] >= len(over_idx)
    # their donor-mapped UVs lie on the hole's rim in UV (the closest donor point's UV); in the model
    # atlas those on the donor chart keep them, the surface over the hole has charts of its own
    from femtools.uv.artifacts import read_model_uv

    atlas = read_model_uv(d / "uv", atlas=True)
    on_chart = np.zeros(len(V), dtype=bool)
    on_chart[F[atlas.donor_faces].ravel()] = True
    assert (~on_chart[over_idx]).any() and not on_chart[depth > 3.0].any()
    over_idx = over_idx[on_chart[over_idx]]
    muv = atlas.uv[:len(V)]
    rim = r.layout.uv[layout_holes[0]]  # the layout as placed in the atlas
    seg_a, seg_b = rim, np.roll(rim, -1, axis=0)
    p = muv[over_idx][:, None]
    t = np.clip(((p - seg_a) * (seg_b - seg_a)).sum(-1) / ((seg_b - seg_a) ** 2).sum(-1), 0, 1)
    dist = np.linalg.norm(seg_a + t[..., None] * (seg_b - seg_a) - p, axis=-1).min(1)
    assert dist.max() < 1e-9
    # the texture at those UVs is still the transferred (rim) albedo: the round trip holds
    assert meta["roundtrip"]["p99"] < 0.02
    assert meta["hole_policy"].startswith("UV of the closest donor point on the hole's rim")
    assert any("over donor holes" in w for w in r.warnings) == (meta["model"]["n_flipped_over_hole"] > 0)


def test_non_manifold_donor_is_refused_by_the_stage(inputs, tmp_path):
    from femtools.datasets.bfm2009 import write_bfm2009

    root, donor, V, F = inputs
    # a fan of three faces on one inner edge, the third to a new vertex above it: non-manifold
    e = np.asarray(donor.F[500, :2])
    Vn = np.concatenate([donor.shape_mean, [donor.shape_mean[e].mean(0) + [0, 0, 10.0]]])
    n = len(Vn)
    grow = np.concatenate([np.asarray(donor.tex_basis, dtype=np.float64), np.zeros((3, donor.n_tex))])
    grow[-3:, 0] = 1e-3
    grow /= np.linalg.norm(grow, axis=0)
    sgrow = np.concatenate([np.asarray(donor.shape_basis, dtype=np.float64), np.zeros((3, donor.n_shape))])
    bad = dataclasses.replace(donor, shape_mean=Vn, shape_basis=sgrow, tex_mean=np.concatenate([donor.tex_mean,
                              [[0.5, 0.5, 0.5]]]), tex_basis=grow, F=np.concatenate([donor.F, [[e[1], e[0], n - 1]]]),
                              segments=np.concatenate([donor.segments, [-1]]).astype(np.int8))
    p = tmp_path / "bad.mat"
    write_bfm2009(p, bad)
    from femtools.transfer import TransferOptions, transfer_stage

    tf.write_registration(tmp_path / "register", V, bundle=root / "bundle", n_donor=n)
    transfer_stage(tmp_path / "register", p, tmp_path / "transfer", TransferOptions(qa=False))
    with pytest.raises(InputError, match=r"bad.mat: donor with no UV-able surface: 1 non-manifold edges"):
        uv_stage(p, tmp_path / "transfer", tmp_path / "o", UVOptions(render=False))
    assert not (tmp_path / "o").exists()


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


def test_hole_rim_of_known_points():
    """Rim vertex, rim edge, a chord between two rim vertices and an interior point, by hand."""
    from types import SimpleNamespace

    from femtools.uv.model_uv import hole_rim_of

    rim = np.array([10, 11, 12, 13])  # rim edges 10-11, 11-12, 12-13, 13-10
    corners = np.array([[10, 20, 21], [11, 12, 20], [10, 12, 20], [20, 21, 22], [13, 10, 11]])
    bary = np.array([[1.0, 0, 0], [0.4, 0.6, 0], [0.5, 0.5, 0], [0.2, 0.3, 0.5], [0.3, 0.3, 0.4]])
    cmap = SimpleNamespace(bary=bary, corners=corners, n_donor=30)
    assert hole_rim_of(cmap, [rim]).tolist() == [0, 0, -1, -1, -1]
    assert hole_rim_of(cmap, []).tolist() == [-1] * 5
    # float32 round-off in a stored map still counts as on the rim
    cmap.bary = np.array([[1.0 - 4e-9, 4e-9, 0]] * 5)
    assert hole_rim_of(cmap, [rim])[0] == 0


def test_layout_warnings_say_why():
    """The stage warns about a fallback to xatlas (with its reason) and about a layout that is not one-to-one."""
    from femtools.uv.stage import layout_warnings

    Vd, Fd = tf.donor_mesh()
    V2 = np.concatenate([Vd, Vd + [400.0, 0, 0]])
    lay = unwrap_disc(V2, np.concatenate([Fd, Fd + len(Vd)]))
    w = layout_warnings(lay)
    assert len(w) == 1 and "2 connected components" in w[0] and "xatlas charts" in w[0]
    assert layout_warnings(unwrap_disc(Vd, Fd)) == []
    folded = dataclasses.replace(unwrap_disc(Vd, Fd), n_flipped=3)
    assert any("not bijective: 3 flipped" in x for x in layout_warnings(folded))
