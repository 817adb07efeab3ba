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
    with warnings.catch_warnings():
        warnings.simplefilter("error", PickPointsWarning)  # nothing to warn about here
        lm, snap = import_pickpoints(pp, V)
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
    lm2, _ = import_pickpoints(pp, V, n_vertices=len(V), mesh="donor mean shape")
    assert lm2.mesh == "donor mean shape"


def test_inactive_far_and_shared_points_warn(tmp_path):
    V = _mesh()
    points = _picks(V) + [_point("unused", V[3], active="0"),
                          _point("far_one", V[9] + [0.0, 0.0, 3.0]),
                          _point("near_nose", V[7] + [0.1, 0.0, 0.0])]
    pp = _pp(tmp_path / "face.pp", points)
    with pytest.warns(PickPointsWarning) as record:
        lm, snap = import_pickpoints(pp, V)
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
        import_pickpoints(pp, V, max_snap_mm=5.0)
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
    pp = _pp(tmp_path / "face.pp", _picks(V))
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
