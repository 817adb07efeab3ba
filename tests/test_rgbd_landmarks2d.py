"""2-D landmark files (.pts, CSV, JSON): exact formats written by hand, round trips, bad input."""

import json

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.rgbd.landmarks2d import (
    SCHEMES,
    LandmarkTrack,
    ibug68_to_inner49_contour17,
    read_landmarks2d,
    read_landmarks_csv,
    read_pts,
    validate_landmarks,
    write_landmarks2d,
    write_pts,
)


def _pts_text(points, n=None):
    rows = "\n".join(f"{x} {y}" for x, y in points)
    return f"version: 1\nn_points:  {len(points) if n is None else n}\n{{\n{rows}\n}}\n"


def _ibug(rng):
    return rng.uniform(10, 600, size=(68, 2))


def test_pts_is_one_based_on_disk(tmp_path):
    # 300-W: the centre of the top-left pixel is (1, 1); femtools puts it at (0, 0)
    pts = [(1.0, 1.0)] + [(10.0 + i, 20.5 + i) for i in range(67)]
    path = tmp_path / "img_0007.pts"
    path.write_text(_pts_text(pts))
    P = read_pts(path)
    np.testing.assert_allclose(P[0], [0.0, 0.0])
    np.testing.assert_allclose(P[1], [9.0, 19.5])
    # and back: the file written has 1 added again
    out = write_pts(tmp_path / "again.pts", P)
    lines = out.read_text().splitlines()
    assert lines[:3] == ["version: 1", "n_points:  68", "{"] and lines[-1] == "}"
    assert [float(v) for v in lines[3].split()] == [1.0, 1.0]
    # one image's landmarks: not frame 7 by the digits of the name (issue 17, item 6), any frame's
    track = read_landmarks2d(path)
    assert track.single and track.frames.tolist() == [0] and track.scheme == "ibug68"
    np.testing.assert_allclose(track.for_frame(3), P)


def test_csv_and_json_round_trips_keep_nan_and_frame_numbers(tmp_path):
    rng = np.random.default_rng(0)
    P = np.stack([_ibug(rng) for _ in range(3)])
    P[1, 5] = np.nan
    track = LandmarkTrack(frames=np.array([3, 4, 9]), points=P, scheme="ibug68")
    for name in ("lm.csv", "lm.json"):
        back = read_landmarks2d(write_landmarks2d(tmp_path / name, track))
        assert back.frames.tolist() == [3, 4, 9] and back.scheme == "ibug68"
        np.testing.assert_array_equal(np.isnan(back.points), np.isnan(P))
        np.testing.assert_allclose(back.points[~np.isnan(P)], P[~np.isnan(P)])
        assert back.for_frame(5) is None
        np.testing.assert_allclose(back.for_frame(9), P[2])


def test_csv_written_by_hand(tmp_path):
    head = "frame," + ",".join(f"x{i},y{i}" for i in range(74))
    row = "12," + ",".join(f"{i}.5,{i + 100}" for i in range(74))
    row_missing = "13," + ",".join("," if i == 3 else f"{i},{i}" for i in range(74))
    path = tmp_path / "lm.csv"
    path.write_text(f"{head}\n{row}\n{row_missing}\n")
    t = read_landmarks_csv(path)
    assert t.scheme == "facewarehouse74"  # inferred from 74 points
    np.testing.assert_allclose(t.points[0, 2], [2.5, 102.0])
    assert np.isnan(t.points[1, 3]).all() and not np.isnan(t.points[1, 4]).any()


def test_json_written_by_hand(tmp_path):
    doc = {"schema": "femtools.landmarks2d", "version": 1, "scheme": "inner49_contour17", "units": "px",
           "frames": [{"frame": 0, "points": [[float(i), 2.0 * i] for i in range(65)] + [None]}]}
    path = tmp_path / "lm.json"
    path.write_text(json.dumps(doc))
    t = read_landmarks2d(path)
    assert t.points.shape == (1, 66, 2) and np.isnan(t.points[0, 65]).all()
    np.testing.assert_allclose(t.points[0, 10], [10.0, 20.0])


def test_ibug68_to_the_papers_49_plus_17_order():
    P = np.arange(68 * 2, dtype=float).reshape(68, 2)  # point i at (2i, 2i + 1)
    Q = ibug68_to_inner49_contour17(P)
    assert Q.shape == (SCHEMES["inner49_contour17"], 2)
    np.testing.assert_array_equal(Q[0], P[17])    # first inner point: iBUG 18, the right brow's outer end
    np.testing.assert_array_equal(Q[48], P[67])   # last inner point: iBUG 68
    np.testing.assert_array_equal(Q[49:], P[:17])  # then the 17 jaw-contour points in order
    assert not any((Q[:49] == P[60]).all(1)) and not any((Q[:49] == P[64]).all(1))  # inner corners 61, 65 dropped


@pytest.mark.parametrize("text, match", [
    (_pts_text([(1.0, 2.0)] * 67), "67 landmarks but scheme ibug68 has 68"),
    (_pts_text([(1.0, 2.0)] * 68, n=70), "n_points is 70 but the file lists 68"),
    (_pts_text([(1.0, 2.0)] * 48 + [("nan", "nan")] * 20), "20 of 68 landmarks missing"),
    (_pts_text([(1.0, 2.0)] * 67 + [("3", "nan")]), "one coordinate missing"),
    ("version: 1\nn_points: 68\n{\n1 2\n", "no '}'"),
    (_pts_text([(1.0, 2.0)] * 67 + [("a", "b")]), "point 68: expected 'x y'"),
])
def test_bad_pts_files_name_the_file(tmp_path, text, match):
    path = tmp_path / "face.pts"
    path.write_text(text)
    with pytest.raises(InputError, match=match) as err:
        read_pts(path)
    assert str(err.value).startswith(str(path))


def test_bad_csv_and_json_name_the_file(tmp_path):
    path = tmp_path / "lm.csv"
    path.write_text("frame," + ",".join(f"x{i},y{i}" for i in range(70)) + "\n1," + ",".join(["1"] * 140) + "\n")
    with pytest.raises(InputError, match="70 landmarks match no known scheme"):
        read_landmarks_csv(path)
    path.write_text("# scheme: ibug68\nframe," + ",".join(f"x{i},y{i}" for i in range(68)) + "\n1,"
                    + ",".join(["nan"] * 40 + ["1"] * 96) + "\n")
    with pytest.raises(InputError, match=r"lm\.csv.*20 of 68 landmarks missing"):
        read_landmarks_csv(path)
    path.write_text("frame,x0,y0\n1,2\n")
    with pytest.raises(InputError, match="row 2: 2 columns"):
        read_landmarks_csv(path)
    bad = tmp_path / "lm.json"
    bad.write_text(json.dumps({"schema": "femtools.landmarks2d", "version": 1, "scheme": "ibug68",
                               "frames": [{"frame": 0, "points": [[1, 2]] * 66}]}))
    with pytest.raises(InputError, match="66 landmarks but scheme ibug68 has 68"):
        read_landmarks2d(bad)
    with pytest.raises(InputError, match="unknown landmark file type"):
        read_landmarks2d(tmp_path / "lm.txt")


def test_missing_fraction_is_a_parameter():
    P = np.ones((68, 2))
    P[:30] = np.nan
    with pytest.raises(InputError):
        validate_landmarks(P, "ibug68")
    Q, scheme = validate_landmarks(P, "ibug68", max_missing=0.5)
    assert scheme == "ibug68" and np.isnan(Q).sum() == 60
