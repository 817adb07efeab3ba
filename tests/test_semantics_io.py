"""Import of user-marked semantics files and export, with bad files named."""

from __future__ import annotations

import json

import numpy as np
import pytest
from semantics_fixtures import grid, grid_semantics

from femtools.landmarks import Landmarks, write_landmarks
from femtools.semantics import (
    CONTOUR_NAMES,
    INNER49_GROUPS,
    INNER49_NAMES,
    SemanticsError,
    export_items,
    import_semantics,
    write_semantics,
)
from femtools.semantics.io import read_items


def _same(a, b):
    np.testing.assert_array_equal(a.upper_face, b.upper_face)
    np.testing.assert_array_equal(a.landmarks, b.landmarks)
    for x, y in zip(a.contours, b.contours):
        np.testing.assert_array_equal(x, y)


def test_items_round_trip(tmp_path):
    sem = grid_semantics()
    p = export_items(tmp_path / "items.csv", sem)
    back = import_semantics(p, n_vertices=sem.n_vertices, faces=grid()[1])
    assert back.source == "imported" and not back.has_segments
    _same(back, sem)


def test_json_import_keeps_segments(tmp_path):
    sem = grid_semantics()
    back = import_semantics(write_semantics(tmp_path / "s.json", sem), n_vertices=sem.n_vertices)
    _same(back, sem)
    np.testing.assert_array_equal(back.segment_labels, sem.segment_labels)


def test_landmark_file_merged_with_items(tmp_path):
    sem = grid_semantics()
    lm = Landmarks(names=INNER49_NAMES, groups=INNER49_GROUPS, vertices=sem.landmarks, n_vertices=sem.n_vertices)
    lm_path = write_landmarks(tmp_path / "lm49.json", lm)
    lines = ["# hand-marked", "upper_face " + " ".join(map(str, sem.upper_face))]
    lines += [f"{n};" + ";".join(map(str, c)) for n, c in zip(CONTOUR_NAMES, sem.contours)]
    (tmp_path / "rest.txt").write_text("\n".join(lines) + "\n")
    back = import_semantics([lm_path, tmp_path / "rest.txt"], n_vertices=sem.n_vertices, faces=grid()[1])
    _same(back, sem)
    # 49 landmarks under other names are taken in iBUG order
    other = Landmarks(names=[f"p{i}" for i in range(49)], groups=["x"] * 49, vertices=sem.landmarks[::-1])
    back = import_semantics([write_landmarks(tmp_path / "o.json", other), tmp_path / "rest.txt"],
                            n_vertices=sem.n_vertices)
    np.testing.assert_array_equal(back.landmarks, sem.landmarks[::-1])


def test_26_landmark_file_refused(tmp_path):
    lm = Landmarks(names=[f"p{i}" for i in range(26)], groups=["x"] * 26, vertices=np.arange(26))
    p = write_landmarks(tmp_path / "lm26.json", lm)
    with pytest.raises(SemanticsError, match="not the 49 inner ones") as exc:
        import_semantics(p, n_vertices=420)
    assert str(p) in str(exc.value)


@pytest.mark.parametrize("text,message", [
    ("ear_lobe, 3\n", "line 1: unknown item"),
    ("nose_tip, 3\nnose_tip, 4\n", "line 2: item 'nose_tip' given twice"),
    ("nose_tip, 3, 4\n", "exactly one vertex"),
    ("upper_face, 1, x\n", "must be integers"),
    ("upper_face, 1, 9999\n", "out of range"),
    ("upper_face\n", "has no vertex"),
])
def test_bad_item_files(tmp_path, text, message):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(SemanticsError, match=message) as exc:
        read_items(p, 420)
    assert str(p) in str(exc.value)


def test_missing_and_duplicate_items(tmp_path):
    sem = grid_semantics()
    full = export_items(tmp_path / "all.txt", sem)
    part = tmp_path / "part.txt"
    part.write_text("\n".join(full.read_text().splitlines()[:10]) + "\n")
    with pytest.raises(SemanticsError, match="59 items missing after import: left_brow_mid"):
        import_semantics(part, n_vertices=sem.n_vertices)
    with pytest.raises(SemanticsError, match="already given by") as exc:
        import_semantics([full, part], n_vertices=sem.n_vertices)
    assert str(part) in str(exc.value)
    # a contour that repeats a vertex is refused naming its file
    bad = tmp_path / "bad.txt"
    bad.write_text(full.read_text().replace("contour_03, ", "contour_03, 63, "))
    with pytest.raises(SemanticsError, match="contour_03") as exc:
        import_semantics(bad, n_vertices=sem.n_vertices)
    assert str(bad) in str(exc.value)


def test_unknown_json_and_wrong_count(tmp_path):
    p = tmp_path / "x.json"
    p.write_text(json.dumps({"schema": "something.else"}))
    with pytest.raises(SemanticsError, match="must be a"):
        import_semantics(p, n_vertices=10)
    sem = grid_semantics()
    with pytest.raises(SemanticsError, match="the model has 421"):
        import_semantics(write_semantics(tmp_path / "s.json", sem), n_vertices=421)
