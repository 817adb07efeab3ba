"""MeshLab PickPoints import: points written by the test at known offsets from known vertices
snap to exactly those vertices with exactly those distances; bad files are refused by name."""

import warnings

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.landmarks import read_landmarks, write_landmarks
from femtools.landmarks_pp import PickPointsWarning, import_pickpoints, read_pickpoints

#: (name, vertex, offset mm): offsets well under half the 10 mm grid spacing
PICKS = [("nose_tip", 7, (0.3, -0.4, 0.0)), ("right_eye_outer", 0, (0.0, 0.0, 1.2)),
         ("chin_point", 13, (-0.6, 0.0, 0.8)), ("left_ear_top", 19, (0.0, 0.0, 0.0))]


def _mesh():
    """A 5 x 4 vertex grid, 10 mm spacing, gently curved (z) so no two vertices are coplanar in x-y."""
    xs, ys = np.meshgrid(np.arange(5) * 10.0, np.arange(4) * 10.0)
    return np.stack([xs.ravel(), ys.ravel(), 0.02 * xs.ravel() ** 2 - 0.01 * ys.ravel() ** 2], axis=1)


def _point(name, xyz, active="1"):
    x, y, z = (repr(float(c)) for c in xyz)
    return f' <point x="{x}" y="{y}" z="{z}" active="{active}" name="{name}"/>\n'


def _pp(path, points, *, data_file="face.ply"):
    path.write_text('<!DOCTYPE PickedPoints>\n<PickedPoints>\n <DocumentData>\n  <DateTime time="10:00:00" '
                    'date="2024-01-01"/>\n  <User name="tester"/>\n'
                    f'  <DataFileName name="{data_file}"/>\n  <templateName name=""/>\n </DocumentData>\n'
                    + "".join(points) + "</PickedPoints>\n")
    return path


def _picks(V, picks=PICKS):
    return [_point(name, V[v] + np.array(off)) for name, v, off in picks]


def test_points_snap_to_their_vertices_with_exact_distances(tmp_path):
    V = _mesh()
    pp = _pp(tmp_path / "face.pp", _picks(V))
    with pytest.warns(PickPointsWarning) as record:  # chin_point is not a paper name: allowed, and said
        lm, snap = import_pickpoints(pp, V, other_names=True)
    assert [str(w.message).split("face.pp: ")[1][:25] for w in record] == ["1 name(s) not among the p",
                                                                          "only 3 of the paper's 26 "]
    assert lm.names == tuple(p[0] for p in PICKS)
    np.testing.assert_array_equal(lm.vertices, [p[1] for p in PICKS])
    np.testing.assert_allclose(snap, [np.linalg.norm(p[2]) for p in PICKS], rtol=1e-12, atol=1e-12)
    assert snap[1] == pytest.approx(1.2, abs=1e-12) and snap[3] == 0.0
    np.testing.assert_array_equal(lm.positions, V[lm.vertices])  # the vertex, not the click
    assert lm.groups == ("nose", "eyes", "", "ears")  # the paper's 26 names carry their group
    assert lm.n_vertices == len(V) and lm.mesh == "face.ply"  # DataFileName when no mesh is named
    write_landmarks(tmp_path / "lm.json", lm)
    back = read_landmarks(tmp_path / "lm.json", n_vertices=len(V))
    assert back.names == lm.names and back.groups == lm.groups
    np.testing.assert_array_equal(back.vertices, lm.vertices)
    np.testing.assert_allclose(back.positions, lm.positions, atol=1e-6)
    with pytest.warns(PickPointsWarning):
        lm2, _ = import_pickpoints(pp, V, n_vertices=len(V), mesh="donor mean shape", other_names=True)
    assert lm2.mesh == "donor mean shape"


def test_inactive_far_and_shared_points_warn(tmp_path):
    V = _mesh()
    points = _picks(V) + [_point("unused", V[3], active="0"),
                          _point("far_one", V[9] + [0.0, 0.0, 3.0]),
                          _point("near_nose", V[7] + [0.1, 0.0, 0.0])]
    pp = _pp(tmp_path / "face.pp", points)
    with pytest.warns(PickPointsWarning) as record:
        lm, snap = import_pickpoints(pp, V, other_names=True)
    messages = [str(w.message) for w in record]
    assert any("face.pp: skipped 1 inactive point(s): unused" in m for m in messages)
    assert any("1 point(s) more than 2 mm" in m and "far_one (3.00 mm)" in m for m in messages)
    assert any("nose_tip, near_nose snap to the same vertex 7" in m for m in messages)
    assert "unused" not in lm.names and len(lm) == 6 and lm.vertices[lm.index("far_one")] == 9
    assert snap[lm.index("far_one")] == pytest.approx(3.0, abs=1e-12)
    picked = read_pickpoints(pp)
    assert picked.skipped == ("unused",) and picked.data_file == "face.ply" and picked.points.shape == (6, 3)
    with warnings.catch_warnings(record=True) as loose:  # a wider threshold: no far warning
        warnings.simplefilter("always", PickPointsWarning)
        import_pickpoints(pp, V, max_snap_mm=5.0, other_names=True)
    assert not any("more than" in str(w.message) for w in loose)


@pytest.mark.parametrize("body, message", [
    ("<PickedPoints><point x='1' y='2' z='3' name='a'>", r"bad XML"),
    ("<Points></Points>", r"root element is <Points>, not <PickedPoints>"),
    ("<PickedPoints><DocumentData/></PickedPoints>", r"no <point> elements"),
    ("<PickedPoints><point x='1' y='2' z='3' name='a' active='0'/></PickedPoints>", r"all 1 points are inactive"),
    ("<PickedPoints><point x='1' y='2' z='3' name='a'/><point x='1' y='2' z='4' name='a'/></PickedPoints>",
     r"duplicate point name 'a'"),
    ("<PickedPoints><point x='1' y='2' z='3'/></PickedPoints>", r"point 0 has no name"),
    ("<PickedPoints><point x='1' y='two' z='3' name='a'/></PickedPoints>", r"point 'a': x, y and z must be numbers"),
    ("<PickedPoints><point x='1' z='3' name='a'/></PickedPoints>", r"point 'a': x, y and z must be numbers"),
    ("<PickedPoints><point x='1' y='nan' z='3' name='a'/></PickedPoints>", r"point 'a': coordinates are not finite"),
    ("<PickedPoints><point x='1' y='2' z='3' name='a' active='yes'/></PickedPoints>", r"active must be 0 or 1"),
])
def test_bad_files_are_refused_by_name(tmp_path, body, message):
    pp = tmp_path / "bad.pp"
    pp.write_text(body)
    with pytest.raises(InputError, match=r"bad.pp: .*" + message):
        import_pickpoints(pp, _mesh())


def test_missing_file_and_wrong_mesh(tmp_path):
    V = _mesh()
    with pytest.raises(InputError, match="none.pp: PickPoints file not found"):
        import_pickpoints(tmp_path / "none.pp", V)
    pp = _pp(tmp_path / "face.pp", _picks(V, PICKS[:2] + PICKS[3:]))
    with pytest.raises(InputError, match="model mean: has 20 vertices, the landmarks are for 21"):
        import_pickpoints(pp, V, n_vertices=21, mesh="model mean")
    with pytest.raises(InputError, match=r"vertices must have shape \(n, 3\)"):
        import_pickpoints(pp, V[:, :2])


def test_pickpoints_template_lists_the_paper_names(tmp_path):
    import xml.etree.ElementTree as ET

    from femtools.landmarks_pp import paper_landmark_names, write_pickpoints_template

    names = paper_landmark_names()
    assert len(names) == 26 and names[0] == "right_eye_outer" and names[-1] == "left_ear_back"
    root = ET.parse(write_pickpoints_template(tmp_path / "t.pptpl")).getroot()
    assert root.tag == "PickPointsTemplate" and [p.get("name") for p in root.findall("point")] == list(names)
    root = ET.parse(write_pickpoints_template(tmp_path / "o.pptpl", ["a&b", 'say "x"'])).getroot()
    assert [p.get("name") for p in root.findall("point")] == ["a&b", 'say "x"']  # escaped, read back
    for bad in ([], ["a", "a"], ["a", " "]):
        with pytest.raises(InputError, match="bad.pptpl: template names"):
            write_pickpoints_template(tmp_path / "bad.pptpl", bad)
    assert not (tmp_path / "bad.pptpl").exists()


# ------------------------------------------------------------------ names the registration can use (issue 17, item 13)


def _paper_mesh():
    """A mesh whose first 26 vertices are the paper's 26 landmarks' canonical spots (not on one line)."""
    from femtools.landmarks_pp import paper_landmark_names

    rng = np.random.default_rng(5)
    return paper_landmark_names(), rng.uniform(-80.0, 80.0, (40, 3))


def _import_cli(tmp_path, pp, V, *extra):
    from click.testing import CliRunner

    from femtools.mesh import write_ply
    from femtools_cli.main import main

    mesh = tmp_path / "mesh.ply"
    if not mesh.exists():
        write_ply(mesh, V, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64))
    return CliRunner().invoke(main, ["landmarks", "import-pp", str(pp), str(mesh), str(tmp_path / "lm.json"), *extra])


def test_all_26_paper_names_import_without_a_word(tmp_path):
    names, V = _paper_mesh()
    pp = _pp(tmp_path / "full.pp", [_point(n, V[i]) for i, n in enumerate(names)])
    with warnings.catch_warnings():
        warnings.simplefilter("error", PickPointsWarning)
        lm, _ = import_pickpoints(pp, V)
    assert lm.names == names


def test_20_of_26_names_warn_naming_the_file_and_the_missing_ones(tmp_path):
    names, V = _paper_mesh()
    pp = _pp(tmp_path / "some.pp", [_point(n, V[i]) for i, n in enumerate(names[:20])])
    with pytest.warns(PickPointsWarning, match=r"some.pp: only 20 of the paper's 26 landmarks; missing: "
                                               r"right_ear_front, right_ear_back, left_ear_top, .*the same 20"):
        lm, _ = import_pickpoints(pp, V)
    assert len(lm) == 20
    r = _import_cli(tmp_path, pp, V)
    assert r.exit_code == 0, r.output
    assert "landmarks: warning: " in r.output and "only 20 of the paper's 26" in r.output and "right_ear_back" in r.output


def test_a_misspelt_name_among_paper_names_is_refused_with_the_closest_name(tmp_path):
    names, V = _paper_mesh()
    typo = ["nose_tipp" if n == "nose_tip" else n for n in names]
    pp = _pp(tmp_path / "typo.pp", [_point(n, V[i]) for i, n in enumerate(typo)])
    with pytest.raises(InputError, match=r"typo.pp: 1 landmark name\(s\) not among the paper's 26 .* beside 25 that "
                                         r"are: nose_tipp \(did you mean nose_tip\?\)"):
        import_pickpoints(pp, V)
    r = _import_cli(tmp_path, pp, V)
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
    assert "typo.pp" in r.output and "nose_tipp (did you mean nose_tip?)" in r.output
    assert not (tmp_path / "lm.json").exists()
    # the user says the other mesh's file uses the same names: a warning, and the file is written
    with pytest.warns(PickPointsWarning) as record:
        import_pickpoints(pp, V, other_names=True)
    messages = [str(w.message) for w in record]
    assert any(m.endswith("typo.pp: 1 name(s) not among the paper's 26 landmarks (docs/landmarks.md): nose_tipp (did "
                          "you mean nose_tip?); the other mesh's landmark file must use the same names") for m in messages)
    assert any("typo.pp: only 25 of the paper's 26 landmarks; missing: nose_tip;" in m for m in messages)
    r = _import_cli(tmp_path, pp, V, "--other-names")
    assert r.exit_code == 0 and "nose_tipp" in r.output and (tmp_path / "lm.json").is_file()


def test_a_scheme_of_ones_own_warns_once(tmp_path):
    _, V = _paper_mesh()
    pp = _pp(tmp_path / "own.pp", [_point(f"p{i}", V[i]) for i in range(5)])
    with pytest.warns(PickPointsWarning, match=r"own.pp: none of the 5 names is one of the paper's 26") as record:
        import_pickpoints(pp, V)
    assert len(record) == 1


@pytest.mark.parametrize("picks, message", [
    ([("nose_tip", 0), ("nose_root", 1)], r"2 landmark\(s\) \(nose_tip, nose_root\): the registration's rigid fit "
                                          r"needs at least 3"),
    ([("nose_tip", 0), ("nose_root", 1), ("right_eye_outer", 1)], r"snap to only 2 distinct vertex\(es\)"),
    ([("nose_tip", 0), ("nose_root", 1), ("right_eye_outer", 2), ("left_eye_outer", 3)], r"lie on one line"),
])
def test_what_the_rigid_fit_cannot_use_is_refused(tmp_path, picks, message):
    V = np.array([[0.0, 0, 0], [10, 0, 0], [20, 0, 0], [30, 0, 0], [0, 10, 0]])
    pp = _pp(tmp_path / "few.pp", [_point(n, V[v]) for n, v in picks])
    with pytest.raises(InputError, match=r"few.pp: (the \d landmarks )?" + message):
        import_pickpoints(pp, V)


def test_nan_snap_threshold_is_refused(tmp_path):
    from femtools.errors import OptionsError

    names, V = _paper_mesh()
    pp = _pp(tmp_path / "full.pp", [_point(n, V[i]) for i, n in enumerate(names)])
    with pytest.raises(OptionsError, match="max_snap_mm must be a finite number"):
        import_pickpoints(pp, V, max_snap_mm=float("nan"))
    r = _import_cli(tmp_path, pp, V, "--max-snap-mm", "nan")
    assert r.exit_code == 2 and "--max-snap-mm" in r.output and "Traceback" not in r.output
