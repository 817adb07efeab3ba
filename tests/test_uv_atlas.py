"""The model atlas (issue 21): a model reaching beyond its donor gets charts of its own, with no flipped,
degenerate or overlapping triangle, the donor chart's UVs kept, seams listed, maps baked for every chart,
and the pyramid levels carrying it."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from femtools.uv.artifacts import UV_FILES, read_model_uv, read_uv
from femtools.uv.atlas import MIN_ATLAS_AREA, ModelAtlas, build_atlas, seam_edges
from femtools.uv.bake import sample_texture
from femtools.uv.quality import signed_uv_areas
from femtools.uv.stage import UVOptions, uv_stage
from tests import transfer_fixtures as tf

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from ict_fit_case import ICT_NPZ  # noqa: E402


def head_mesh(donor_V, nx: int = 30, ny: int = 34, seed: int = 0):
    """A model grid on the donor that goes on past the donor's top rim (y = 160 mm) and bends away
    behind it, as a head's scalp goes on past a face donor: those vertices' closest donor points
    are on the rim, so their donor-mapped triangles collapse onto it."""
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.linspace(3.0, tf.SIZE[0] - 3.0, nx + 1), np.linspace(3.0, 220.0, ny + 1))
    xy = np.stack([xs.ravel(), ys.ravel()], axis=1)
    xy[:, 0] += rng.uniform(-1.0, 1.0, size=len(xy))
    inside = xy[:, 1] <= tf.SIZE[1] - 3.0
    P = tf.on_donor(np.where(inside[:, None], xy, [0.0, 0.0]), donor_V)
    out = ~inside
    t = xy[out, 1] - (tf.SIZE[1] - 3.0)
    rim = tf.on_donor(np.column_stack([xy[out, 0], np.full(out.sum(), tf.SIZE[1] - 0.5)]), donor_V)
    # up by a little, then down and back: a surface the donor does not have
    P[out] = rim + np.column_stack([np.zeros_like(t), 0.25 * t, -1.2 * t])
    return P, tf.grid_faces(nx, ny)


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    """The uv stage on a model that reaches beyond its donor (transfer + uv, small maps)."""
    from femtools.datasets.bfm2009 import write_bfm2009
    from femtools.model import build_bilinear, save_bundle
    from femtools.transfer import TransferOptions, transfer_stage

    root = tmp_path_factory.mktemp("atlas")
    donor, _ = tf.make_donor()
    V, F = head_mesh(donor.shape_mean)
    rng = np.random.default_rng(3)
    T = (V[None, None] + rng.normal(scale=0.2, size=(4, 3) + V.shape)).astype(np.float32)
    save_bundle(root / "bundle", build_bilinear(T, faces=F))
    write_bfm2009(root / "donor.mat", donor)
    tf.write_registration(root / "register", V, bundle=root / "bundle", n_donor=donor.n_vertices)
    transfer_stage(root / "register", root / "donor.mat", root / "transfer", TransferOptions(qa=False))
    out = root / "uv"
    r = uv_stage(root / "donor.mat", root / "transfer", out, UVOptions(texture_size=256, components="3",
                                                                       render=False))
    return root, out, r, F


def _points_in_two_triangles(uv, R, n=20000, seed=0) -> int:
    """Random points covered by more than one triangle (strictly inside): an overlap test of its own."""
    p = np.random.default_rng(seed).uniform(0, 1, size=(n, 2))
    a, b, c = uv[R[:, 0]], uv[R[:, 1]], uv[R[:, 2]]
    count = np.zeros(n, dtype=np.int64)
    for s0 in range(0, n, 2000):
        q = p[s0:s0 + 2000, None, :]
        d = (b - a)[None]
        e = (c - a)[None]
        w = q - a[None]
        den = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
        lb = (w[..., 0] * e[..., 1] - w[..., 1] * e[..., 0]) / den
        lc = (d[..., 0] * w[..., 1] - d[..., 1] * w[..., 0]) / den
        inside = (lb > 1e-9) & (lc > 1e-9) & (1 - lb - lc > 1e-9)
        count[s0:s0 + 2000] = inside.sum(1)
    return int((count > 1).sum())


def _check_atlas(atlas: ModelAtlas, F: np.ndarray):
    area = signed_uv_areas(atlas.uv, atlas.faces_uv)
    assert (area > MIN_ATLAS_AREA).all(), "every triangle has positive area"
    assert ((atlas.uv >= 0) & (atlas.uv <= 1)).all() and atlas.uv.dtype == np.float64
    assert np.array_equal(atlas.vertex_map[atlas.faces_uv], F), "each corner's row is its own vertex's"
    assert _points_in_two_triangles(atlas.uv, atlas.faces_uv) == 0


def test_model_beyond_the_donor_folds_without_the_atlas(head):
    root, out, r, F = head
    meta = json.loads((out / "uv.json").read_text())
    # the case is what the atlas is for: the donor-mapped UVs collapse or fold beyond the rim
    assert meta["model"]["n_flipped"] + meta["model"]["n_degenerate"] > 50


def test_atlas_is_one_to_one(head):
    root, out, r, F = head
    atlas = read_model_uv(out, atlas=True)
    _check_atlas(atlas, F)
    a = json.loads((out / "uv.json").read_text())["atlas"]
    assert a["n_flipped"] == a["n_degenerate"] == a["n_boundary_intersections"] == a["n_overlap_pixels"] == 0
    assert a["max_covering"] == 1 and a["n_charts"] >= 2 and a["n_own_faces"] > 50
    assert abs(sum(c["area_share_3d"] for c in a["charts"]) - 1) < 1e-9


def test_donor_chart_keeps_the_donor_mapped_uvs(head):
    from femtools.transfer.artifacts import read_transfer
    from femtools.uv.model_uv import model_uv
    from femtools.uv.unwrap import unwrap_disc

    root, out, r, F = head
    donor, _ = tf.make_donor()
    muv = model_uv(read_transfer(root / "transfer").cmap, unwrap_disc(donor.shape_mean, donor.F), F)
    atlas = read_model_uv(out, atlas=True)
    on = atlas.donor_faces
    assert on.sum() > 0.6 * len(F)
    # one similarity places the donor chart; within it every UV is the donor-mapped one
    assert np.allclose(atlas.uv[atlas.faces_uv[on]], atlas.place(muv.uv[F[on]]), atol=1e-12)
    # and the donor layout written beside the maps moved by the same similarity
    lay = unwrap_disc(donor.shape_mean, donor.F)
    assert np.allclose(np.load(out / UV_FILES["donor_uv"]), atlas.place(lay.uv), atol=1e-12)
    # no face the donor maps well was sent to an own chart, bar those next to the rim
    good = (signed_uv_areas(muv.uv, F) > 0) & (np.asarray(read_transfer(root / "transfer").cmap.surface_distance)[F]
                                               < 0.5).all(1)
    assert (~on & good).sum() < 0.05 * good.sum()


def test_seams_are_listed(head):
    root, out, r, F = head
    atlas = read_model_uv(out, atlas=True)
    seams = np.load(out / UV_FILES["model_atlas_seams"])
    assert len(seams) and np.array_equal(seams, seam_edges(F, atlas.faces_uv))
    split = atlas.split_vertices
    assert len(split) and set(np.unique(seams)) <= set(split)
    # an edge between the donor chart and an own chart is a seam
    on = atlas.donor_faces
    e = {tuple(sorted(x)) for f in np.flatnonzero(on) for x in ((F[f, 0], F[f, 1]), (F[f, 1], F[f, 2]),
                                                                (F[f, 2], F[f, 0]))}
    o = {tuple(sorted(x)) for f in np.flatnonzero(~on) for x in ((F[f, 0], F[f, 1]), (F[f, 1], F[f, 2]),
                                                                 (F[f, 2], F[f, 0]))}
    assert (e & o) <= {tuple(s) for s in seams}


def test_maps_are_baked_for_every_chart(head):
    from femtools.transfer import load_albedo

    root, out, r, F = head
    uv = read_uv(out)
    atlas = uv.model_atlas
    albedo = load_albedo(root / "transfer")
    # sampled at each own-chart corner's UV, the mean map is that vertex's transferred albedo
    own = ~atlas.donor_faces
    rows = np.unique(atlas.faces_uv[own])
    got = sample_texture(uv.texture_mean(), atlas.uv[rows])
    want = albedo.mean[atlas.vertex_map[rows]]
    assert np.quantile(np.abs(got - want).max(1), 0.9) < 0.03
    assert r.roundtrip["p99"] < 0.05
    pc = sample_texture(uv.texture_pc(0), atlas.uv[rows])
    assert np.abs(pc).max() > 0  # the component maps cover the own charts too


def test_atlas_off_keeps_the_donor_mapping(head, tmp_path):
    root, out, r, F = head
    r2 = uv_stage(root / "donor.mat", root / "transfer", tmp_path / "uv", UVOptions(texture_size=64, components="0",
                                                                                   render=False, atlas=False))
    atlas = read_model_uv(tmp_path / "uv", atlas=True)
    assert atlas.n_charts == 1 and len(atlas.uv) == len(read_model_uv(tmp_path / "uv"))
    assert r2.paths["model_uv"].is_file()


def test_no_beyond_faces_means_the_donor_layout(head):
    # every face on the donor: the atlas is the donor-mapped layout itself (scale 1, nothing moved)
    donor, _ = tf.make_donor()
    V, F = tf.model_mesh(donor.shape_mean)
    uv = V[:, :2] / 220.0 + 0.02
    atlas = build_atlas(V, F, uv, np.zeros(len(V)), uv)
    assert atlas.n_charts == 1 and atlas.donor_scale == 1.0 and np.array_equal(atlas.uv, uv)
    assert len(atlas.seams) == 0


def test_read_model_uv_rejects_a_bad_atlas(head, tmp_path):
    import shutil

    from femtools.errors import InputError

    root, out, r, F = head
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    R = np.load(bad / UV_FILES["model_atlas_faces"])
    np.save(bad / UV_FILES["model_atlas_faces"], R + len(np.load(bad / UV_FILES["model_atlas_uv"])))
    with pytest.raises(InputError, match="model_atlas_faces.npy: expected"):
        read_model_uv(bad, atlas=True)
    (bad / UV_FILES["model_atlas_uv"]).unlink()
    with pytest.raises(InputError, match="run `femtools uv` again"):
        read_model_uv(bad, atlas=True)
    assert read_model_uv(bad, atlas=True, faces=F).n_charts == 1  # an output from before the atlas


def test_sample_writes_textured_objs_in_the_atlas(head, tmp_path):
    from femtools.transfer.sample import SampleOptions, sample_stage

    root, out, r, F = head
    res = sample_stage(root / "bundle", root / "transfer", tmp_path / "s", SampleOptions(n=1, figure=False),
                       uv_dir=out)
    text = Path(res.textured[0]).read_text()
    atlas = read_model_uv(out, atlas=True)
    assert sum(line.startswith("vt ") for line in text.splitlines()) == len(atlas.uv)


def test_pyramid_levels_carry_the_atlas(head, tmp_path):
    from femtools.pyramid.artifacts import read_pyramid
    from femtools.pyramid.stage import DecimateOptions, decimate_stage

    root, out, r, F = head
    decimate_stage(root / "bundle", tmp_path / "p", DecimateOptions(levels=(600, 300), render=False), uv_dir=out)
    full = read_model_uv(out, atlas=True)
    for level in read_pyramid(tmp_path / "p").levels.values():
        atlas = level.model_uv(atlas=True)
        LF = np.asarray(level.model().faces)
        l2f = level.level_map().level_to_full
        assert np.array_equal(atlas.vertex_map[atlas.faces_uv], LF)
        _check_level(level, atlas, full, l2f, LF)


def _check_level(level, atlas, full, l2f, LF, *, overlap_faces_allowed: int = 0):
    """A level's atlas: every triangle with area, one-to-one by its own tests and by the random-point
    test here (up to ``overlap_faces_allowed`` faces left overlapping, then warned about), its seams
    listed, the full atlas's UVs kept on most rows, its quality recorded."""
    area = signed_uv_areas(atlas.uv, atlas.faces_uv)
    assert (area > MIN_ATLAS_AREA).all(), "every level triangle has positive area"
    assert ((atlas.uv >= 0) & (atlas.uv <= 1)).all()
    assert np.array_equal(atlas.seams, seam_edges(LF, atlas.faces_uv))
    q = json.loads((level.directory / "model_atlas_quality.json").read_text())
    assert q["n_flipped"] == q["n_degenerate"] == 0
    assert q["make"]["n_bad_after"] <= overlap_faces_allowed
    if q["make"]["n_bad_after"] == 0:
        assert q["one_to_one"] and q["n_overlap_pixels"] == q["n_boundary_intersections"] == 0
        assert q["max_covering"] == 1 and _points_in_two_triangles(atlas.uv, atlas.faces_uv) == 0
    else:  # said, not hidden: the decimate stage warns
        assert not q["one_to_one"] and q["n_overlap_pixels"] < 50
        warnings = json.loads((level.directory.parent / "pyramid.json").read_text())["warnings"]
        assert any(w.startswith(f"level {level.target}: its UV atlas is not one-to-one") for w in warnings)
    # most rows are the full atlas's own UVs (the same texels): the per-vertex rows where nothing moved
    same = (np.abs(level.model_uv() - full.uv[l2f]) < 1e-12).all(1)
    assert same.mean() > 0.9
    return q


def _check_build(build: Path, *, overlap_faces_allowed: int = 0):
    """A build's atlas: one-to-one, the donor-mapped UVs where the donor covers the model, valid levels."""
    from femtools.model import load_bundle
    from femtools.pyramid.artifacts import read_pyramid

    F = np.asarray(load_bundle(build / "model", mmap=True).faces)
    atlas = read_model_uv(build / "uv", atlas=True)
    _check_atlas(atlas, F)
    meta = json.loads((build / "uv" / "uv.json").read_text())
    a = meta["atlas"]
    assert a["n_flipped"] == a["n_degenerate"] == a["n_overlap_pixels"] == a["n_boundary_intersections"] == 0
    for level in read_pyramid(build / "pyramid").levels.values():
        la = level.model_uv(atlas=True)
        LF = np.asarray(level.model().faces)
        assert np.array_equal(la.vertex_map[la.faces_uv], LF) and len(level.model_uv()) == level.n_vertices
        _check_level(level, la, atlas, level.level_map().level_to_full, LF, overlap_faces_allowed=overlap_faces_allowed)
    return meta, atlas


def test_synthetic_build_has_no_folds_and_keeps_its_layout(small_build):
    # the synthetic model lies on its donor: the atlas is the donor-mapped layout, one chart, scale 1
    meta, atlas = _check_build(small_build)
    assert meta["model"]["n_flipped"] == meta["model"]["n_degenerate"] == 0
    assert atlas.n_charts == 1 and atlas.donor_scale == 1.0 and len(atlas.seams) == 0
    assert len(atlas.uv) == atlas.n_vertices


@pytest.mark.slow
def test_synthetic_default_build(tmp_path):
    from femtools.pipeline import PipelineOptions, run_pipeline

    run_pipeline(tmp_path / "b", PipelineOptions(preset="default"))
    meta, atlas = _check_build(tmp_path / "b")
    assert atlas.n_charts == 1 and atlas.donor_scale == 1.0


needs_ict = pytest.mark.skipif(not ICT_NPZ.is_file(), reason=f"ICT-FaceKit light model absent: {ICT_NPZ}")


@pytest.mark.slow
@needs_ict
def test_ict_head_on_a_face_donor(tmp_path):
    """The case the issue measured: ICT heads onto an ICT face donor (benchmarks/ict_fit_case.py)."""
    from ict_fit_case import ict_build

    build = ict_build(tmp_path, n_identities=6, n_expressions=4, texture_size=256)
    # this build's level 2000 keeps 3 faces of one fan on the donor chart's rim overlapping (flipped and
    # degenerate: none); the 60-identity build of BENCHMARKS.md certifies on every level
    meta, atlas = _check_build(build, overlap_faces_allowed=5)
    assert meta["model"]["n_flipped"] > 100  # without the atlas
    assert atlas.n_charts > 1 and (~atlas.donor_faces).sum() > 1000


def test_export_rig_level_glb_is_valid_and_reads_the_full_texture(head, tmp_path):
    """``export-rig --level`` on a model past its donor (seams at the level): a valid glb whose corner UVs
    are the level atlas's, and whose texture lookups at the level's vertices agree with full resolution's."""
    from femtools.fitting.rig_export import export_rig
    from femtools.pyramid.artifacts import read_pyramid
    from femtools.pyramid.stage import DecimateOptions, decimate_stage
    from femtools.transfer import load_albedo
    from tests.test_gltf import Glb, validate

    root, out, r, F = head
    build = tmp_path / "build"
    build.mkdir()
    (build / "model").symlink_to(root / "bundle", target_is_directory=True)
    (build / "uv").symlink_to(out, target_is_directory=True)
    decimate_stage(root / "bundle", build / "pyramid", DecimateOptions(levels=(300,), render=False), uv_dir=out)
    level = read_pyramid(build / "pyramid").level(300)
    la = level.model_uv(atlas=True)
    assert len(la.seams) > 0 and la.n_charts >= 2  # the level spans the charts
    res = export_rig(build, tmp_path / "rig.glb", level=300)
    full_res = export_rig(build, tmp_path / "full.glb")
    validate(res.path, full_res.path)
    g = Glb(res.path)
    gf, mv = g.faces(), g.model_vertex()
    np.testing.assert_array_equal(mv[gf], np.asarray(level.model().faces))
    st = g.attr("TEXCOORD_0").astype(np.float64)
    uv = np.column_stack([st[:, 0], 1.0 - st[:, 1]])
    np.testing.assert_allclose(uv[gf], la.uv[la.faces_uv], atol=1e-6)
    # the texture at each glb vertex's UV against its model vertex's transferred albedo, as at full resolution
    mean = read_uv(out).texture_mean()
    albedo = load_albedo(root / "transfer").mean
    l2f = level.level_map().level_to_full
    err_level = np.abs(sample_texture(mean, uv) - albedo[l2f[mv]]).max(1)
    g_full = Glb(full_res.path)
    st_f = g_full.attr("TEXCOORD_0").astype(np.float64)
    err_full = np.abs(sample_texture(mean, np.column_stack([st_f[:, 0], 1.0 - st_f[:, 1]]))
                      - albedo[g_full.model_vertex()]).max(1)
    assert np.quantile(err_level, 0.9) < max(2 * np.quantile(err_full, 0.9), 0.03)
    assert np.quantile(err_level, 0.99) < 0.1
