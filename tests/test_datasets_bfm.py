import numpy as np
import pytest

from femtools.datasets.bfm import DonorModel
from femtools.datasets.bfm2009 import read_bfm2009, write_bfm2009
from femtools.datasets.bfm2017 import read_bfm2017, write_bfm2017
from femtools.errors import DatasetError


def _same(a: DonorModel, b: DonorModel, segments=True):
    np.testing.assert_allclose(a.shape_mean, b.shape_mean, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(a.shape_std, b.shape_std, rtol=1e-6)
    np.testing.assert_allclose(a.tex_mean, b.tex_mean, atol=1e-6)
    np.testing.assert_allclose(a.tex_std, b.tex_std, rtol=1e-6)
    np.testing.assert_array_equal(a.shape_basis, b.shape_basis)
    np.testing.assert_array_equal(a.tex_basis, b.tex_basis)
    np.testing.assert_array_equal(a.F, b.F)
    if segments:
        np.testing.assert_array_equal(a.segments, b.segments)


def test_bfm2009_round_trip_and_real_layout(tmp_path, donor):
    import scipy.io

    p = write_bfm2009(tmp_path / "01_MorphableModel.mat", donor)
    raw = scipy.io.loadmat(p)
    n = donor.n_vertices
    assert raw["shapeMU"].shape == (3 * n, 1) and raw["shapeEV"].shape == (4, 1)
    np.testing.assert_allclose(raw["shapeMU"][:3, 0], donor.shape_mean[0] * 1000, rtol=1e-6)  # micrometres
    np.testing.assert_allclose(raw["texMU"][:3, 0], donor.tex_mean[0] * 255, rtol=1e-6)
    assert raw["tl"].min() == 1  # 1-based
    np.testing.assert_array_equal(raw["tl"][0], donor.F[0, [0, 2, 1]] + 1)  # BFM winding
    assert raw["segbin"].shape == (n, 4)
    back = read_bfm2009(p)
    _same(back, donor)
    assert back.segment_names == ("nose", "eyes", "mouth", "rest")
    assert back.source["shape_unit_factor"] == 1e-3


def test_bfm2009_v73_hdf5_fallback(tmp_path, donor):
    import h5py
    import scipy.io

    raw = scipy.io.loadmat(write_bfm2009(tmp_path / "v5.mat", donor))
    p = tmp_path / "v73.mat"
    with h5py.File(p, "w", userblock_size=512) as f:
        for k in ("shapeMU", "shapePC", "shapeEV", "texMU", "texPC", "texEV", "tl"):
            f[k] = raw[k].T  # MATLAB v7.3 stores column-major: shapes appear transposed
    with open(p, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file".ljust(116) + b"\0" * 8 + b"\x00\x02IM")
    back = read_bfm2009(p)
    assert back.source["format"].endswith("(matlab-v7.3)")
    _same(back, donor, segments=False)


@pytest.mark.parametrize("drop, needle", [("texPC", "missing field(s) texPC"), ("tl", "missing field(s) tl")])
def test_bfm2009_missing_field(tmp_path, donor, drop, needle):
    import scipy.io

    raw = scipy.io.loadmat(write_bfm2009(tmp_path / "m.mat", donor))
    data = {k: v for k, v in raw.items() if not k.startswith("__") and k != drop}
    scipy.io.savemat(tmp_path / "bad_model.mat", data)
    with pytest.raises(DatasetError) as exc:
        read_bfm2009(tmp_path / "bad_model.mat")
    assert "bad_model.mat" in str(exc.value) and needle in str(exc.value)


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("shapePC", lambda r: r["shapePC"][:-3], "field shapePC must be"),
        ("texEV", lambda r: r["texEV"][:-1], "field texEV must be"),
        ("tl", lambda r: r["tl"] + 100, "field tl indices"),
        ("tl", lambda r: r["tl"][:, :2], "field tl must be"),
        ("shapeMU", lambda r: np.where(np.arange(len(r["shapeMU"]))[:, None] == 4, np.nan, r["shapeMU"]), "NaN"),
        ("shapePC", lambda r: r["shapePC"] * 3, "not unit-norm"),
    ],
)
def test_bfm2009_bad_fields(tmp_path, donor, field, value, needle):
    import scipy.io

    raw = scipy.io.loadmat(write_bfm2009(tmp_path / "m.mat", donor))
    data = {k: v for k, v in raw.items() if not k.startswith("__")}
    data[field] = value(raw)
    scipy.io.savemat(tmp_path / "wrong.mat", data)
    with pytest.raises(DatasetError, match=r"wrong\.mat.*" + needle.replace("(", r"\(").replace(")", r"\)")):
        read_bfm2009(tmp_path / "wrong.mat")


def test_bfm2009_not_a_mat(tmp_path):
    (tmp_path / "x.mat").write_bytes(b"hello")
    with pytest.raises(DatasetError, match="x.mat"):
        read_bfm2009(tmp_path / "x.mat")
    with pytest.raises(DatasetError, match="not found"):
        read_bfm2009(tmp_path / "none.mat")


def test_bfm2017_round_trip(tmp_path, donor):
    import h5py

    p = write_bfm2017(tmp_path / "model2017-1_bfm_nomouth.h5", donor)
    with h5py.File(p) as f:
        assert f["shape/representer/points"].shape == (3, donor.n_vertices)
        assert f["shape/representer/cells"].shape == (3, len(donor.F))
        np.testing.assert_allclose(f["shape/model/pcaVariance"][()], donor.shape_std**2, rtol=1e-6)
    back = read_bfm2017(p)
    _same(back, donor)  # femtools' segmentation group carries the segments, by name
    assert back.segment_names == donor.segment_names and back.exp_basis is None
    with h5py.File(p, "a") as f:  # a real release file has no segmentation
        del f["segmentation"]
    assert read_bfm2017(p).segments is None


def test_bfm2017_wrong_shapes(tmp_path, donor):
    import h5py

    p = write_bfm2017(tmp_path / "bad2017.h5", donor)
    with h5py.File(p, "r+") as f:
        del f["color/model/pcaVariance"]
        f["color/model/pcaVariance"] = np.ones(7, dtype=np.float32)
    with pytest.raises(DatasetError, match=r"bad2017\.h5.*/color/model/pcaVariance must be"):
        read_bfm2017(p)
    with h5py.File(p, "r+") as f:
        del f["shape/model/mean"]
    with pytest.raises(DatasetError, match=r"bad2017\.h5.*missing dataset /shape/model/mean"):
        read_bfm2017(p)
    with h5py.File(p, "r+") as f:
        del f["shape/representer/points"]
        f["shape/representer/points"] = np.zeros((donor.n_vertices, 3), dtype=np.float32)
    with pytest.raises(DatasetError, match=r"points must be \(3, N\)"):
        read_bfm2017(p)


def test_donor_synthesize(donor):
    V, alb = donor.synthesize()
    np.testing.assert_allclose(V, donor.shape_mean)
    V1, alb1 = donor.synthesize([1.0, 0, 0, 0], [2.0])
    # One standard deviation along component 0 moves the face by exactly std_0 (unit basis).
    assert np.linalg.norm(V1 - V) == pytest.approx(donor.shape_std[0], rel=1e-6)
    assert np.linalg.norm(alb1 - alb) == pytest.approx(2 * donor.tex_std[0], rel=1e-5)
    assert (alb1 >= 0).all() and (alb1 <= 1).all()
    with pytest.raises(ValueError, match="components"):
        donor.synthesize(np.ones(9))
    assert not donor.shape_basis.flags.writeable


def test_donor_validates_shapes(donor):
    with pytest.raises(DatasetError, match="shape_basis"):
        DonorModel(donor.shape_mean, donor.shape_basis[:-1], donor.shape_std, donor.tex_mean,
                   donor.tex_basis, donor.tex_std, donor.F)
    with pytest.raises(DatasetError, match="F must be"):
        DonorModel(donor.shape_mean, donor.shape_basis, donor.shape_std, donor.tex_mean,
                   donor.tex_basis, donor.tex_std, donor.F + 10)


def test_read_donor_dispatches_by_suffix(tmp_path, donor):
    from femtools.datasets.bfm import read_donor
    from femtools.datasets.bfm2009 import write_bfm2009
    from femtools.errors import DatasetError

    p = write_bfm2009(tmp_path / "d.mat", donor)
    np.testing.assert_allclose(read_donor(p).shape_mean, donor.shape_mean, atol=1e-3)
    with pytest.raises(DatasetError, match="nope.mat: donor file not found"):
        read_donor(tmp_path / "nope.mat")
    with pytest.raises(DatasetError, match="d.obj: unknown donor format"):
        read_donor(tmp_path / "d.obj")


def _face_donor(names):
    """A donor whose vertices sit where their segment is: eyes at eye height, the nose tip forward
    and low, the mouth below, the rest on the cheeks; labels index ``names`` (any order)."""
    from femtools.datasets.bfm import DonorModel

    where = {"eyes": (30.0, 35.0, 70.0), "nose": (0.0, -20.0, 95.0), "mouth": (0.0, -55.0, 75.0),
             "rest": (70.0, -10.0, 30.0)}
    rng = np.random.default_rng(4)
    V, labels = [], []
    for k, nm in enumerate(names):
        V.append(np.asarray(where[nm]) + rng.normal(scale=2.0, size=(5, 3)))
        labels += [k] * 5
    V = np.vstack(V)
    n = len(V)
    F = np.array([[i, i + 1, i + 2] if i % 2 == 0 else [i + 1, i, i + 2] for i in range(n - 2)])  # a coherent strip
    Q, _ = np.linalg.qr(rng.normal(size=(3 * n, 2)))
    return DonorModel(shape_mean=V, shape_basis=Q.astype(np.float32), shape_std=np.array([2.0, 1.0]),
                      tex_mean=np.full((n, 3), 0.5), tex_basis=Q.astype(np.float32), tex_std=np.array([0.1, 0.05]),
                      F=F, segments=np.array(labels, dtype=np.int8), segment_names=tuple(names))


def _where_segments_are(donor):
    return {nm: donor.shape_mean[donor.segments == k].mean(0) for k, nm in enumerate(donor.segment_names)}


@pytest.mark.parametrize("suffix", [".mat", ".h5"])
@pytest.mark.parametrize("names", [("eyes", "nose", "mouth", "rest"), ("nose", "eyes", "mouth", "rest"),
                                   ("rest", "mouth", "nose", "eyes")])
def test_segments_round_trip_by_name(tmp_path, suffix, names):
    """Issue: the synthetic writer laid out (eyes, nose, ...) and the reader named (nose, eyes, ...)."""
    from femtools.datasets.bfm import read_donor
    from femtools.datasets.bfm2009 import write_bfm2009
    from femtools.datasets.bfm2017 import write_bfm2017

    donor = _face_donor(names)
    p = tmp_path / f"d{suffix}"
    (write_bfm2009 if suffix == ".mat" else write_bfm2017)(p, donor)
    back = read_donor(p)
    assert set(back.segment_names) == set(names)
    got, want = _where_segments_are(back), _where_segments_are(donor)
    for nm in names:
        np.testing.assert_allclose(got[nm], want[nm], atol=1e-2)
    assert got["eyes"][1] > 20 and got["nose"][2] > 90 and got["mouth"][1] < -40  # the nose is on the nose


def test_segment_column_names_can_be_given_on_read(tmp_path):
    from femtools.datasets.bfm import read_donor
    from femtools.datasets.bfm2009 import write_bfm2009
    from femtools.errors import DatasetError

    donor = _face_donor(("nose", "eyes", "mouth", "rest"))
    p = write_bfm2009(tmp_path / "d.mat", donor)
    assert read_donor(p).segment_names == ("nose", "eyes", "mouth", "rest")  # the documented order
    swapped = read_donor(p, segment_names=("eyes", "nose", "mouth", "rest"))  # a file laid out otherwise
    assert _where_segments_are(swapped)["eyes"][2] > 90  # what the user asked for: column 0 called eyes
    with pytest.raises(DatasetError, match="4 segment columns but 3"):
        read_donor(p, segment_names=("a", "b", "c"))


def _cap_donor() -> DonorModel:
    """A face-sized dome about +z (a face mask, 12 x 24 triangles), wound outward like femtools' donors."""
    lat = np.linspace(0.0, np.pi / 3, 13)[1:]
    lon = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
    ring = np.stack([np.sin(lat)[:, None] * np.cos(lon), np.sin(lat)[:, None] * np.sin(lon),
                     0.6 * np.cos(lat)[:, None] * np.ones_like(lon)], axis=-1).reshape(-1, 3)
    V = np.vstack([[0.0, 0.0, 0.6], ring]) * 90.0
    idx = 1 + np.arange(len(lat) * len(lon)).reshape(len(lat), len(lon))
    nxt = np.roll(idx, -1, axis=1)
    F = [np.stack([np.zeros(len(lon), int), idx[0], nxt[0]], axis=1)]
    for i in range(len(lat) - 1):
        F += [np.stack([idx[i], idx[i + 1], nxt[i + 1]], axis=1), np.stack([idx[i], nxt[i + 1], nxt[i]], axis=1)]
    n = len(V)
    Q, _ = np.linalg.qr(np.random.default_rng(5).normal(size=(3 * n, 2)))
    return DonorModel(shape_mean=V, shape_basis=Q.astype(np.float32), shape_std=np.array([2.0, 1.0]),
                      tex_mean=np.full((n, 3), 0.5), tex_basis=Q.astype(np.float32), tex_std=np.array([0.1, 0.05]),
                      F=np.concatenate(F))


@pytest.mark.parametrize("suffix", [".mat", ".h5"])
@pytest.mark.parametrize("inward", [False, True], ids=["file's own winding", "other winding"])
def test_both_windings_read_outward_and_the_other_one_warns(tmp_path, recwarn, suffix, inward):
    """Issue 17 item 17: a .mat whose tl is CCW (not BFM 2009's clockwise), or an .h5 whose cells
    run clockwise, was read inward, silently; it registered badly."""
    import dataclasses

    from femtools.datasets.bfm import read_donor
    from femtools.geometry.orientation import OrientationWarning, face_orientation, reverse_faces

    donor = _cap_donor()
    assert face_orientation(donor.shape_mean, donor.F).outward is True
    on_disk = dataclasses.replace(donor, F=reverse_faces(donor.F)) if inward else donor
    p = tmp_path / f"donor{suffix}"
    (write_bfm2009 if suffix == ".mat" else write_bfm2017)(p, on_disk)
    back = read_donor(p)
    np.testing.assert_array_equal(back.F, donor.F)  # outward whichever way the file winds them
    got = [str(w.message) for w in recwarn if issubclass(w.category, OrientationWarning)]
    assert back.source["orientation"]["flipped"] is inward
    if inward:
        assert len(got) == 1 and got[0].startswith(f"{p}: the triangles of ") and "face inward" in got[0], got
    else:
        assert got == []


@pytest.mark.parametrize("suffix", [".mat", ".h5"])
def test_faces_wound_against_their_neighbours_are_read_coherent(tmp_path, suffix):
    """A donor with 30% of its triangles reversed (an inconsistent winding) registered worse,
    silently (laplacian mean 0.074 against 0.0013 mm on the small synthetic donor)."""
    import dataclasses

    from femtools.datasets.bfm import read_donor
    from femtools.geometry.orientation import OrientationWarning, reverse_faces

    donor = _cap_donor()
    odd = np.random.default_rng(2).random(len(donor.F)) < 0.3
    F = donor.F.copy()
    F[odd] = reverse_faces(F[odd])
    p = tmp_path / f"mixed{suffix}"
    (write_bfm2009 if suffix == ".mat" else write_bfm2017)(p, dataclasses.replace(donor, F=F))
    with pytest.warns(OrientationWarning, match=rf"^{p}: {odd.sum()} of {len(F)} triangles .* are wound against"):
        back = read_donor(p)
    np.testing.assert_array_equal(back.F, donor.F)
    assert back.source["orientation"]["reoriented_faces"] == odd.sum()
