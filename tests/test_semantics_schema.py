"""The semantics document: round trip, and every kind of bad document refused naming the file."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
from semantics_fixtures import grid, grid_semantics

from femtools.errors import InputError
from femtools.semantics import (
    CONTOUR_NAMES,
    INNER49,
    SCHEMA,
    Semantics,
    SemanticsError,
    from_document,
    read_semantics,
    to_document,
    write_semantics,
)
from femtools.semantics.paths import check_on_mesh

SCHEMA_FILE = Path(__file__).resolve().parents[1] / "femtools/data/semantics/femtools.semantics.v1.schema.json"


@pytest.fixture
def doc():
    return to_document(grid_semantics())


def test_inner49_set():
    groups = [g for _, g, _ in INNER49]
    assert len(INNER49) == 49
    assert (groups.count("brows"), groups.count("nose"), groups.count("eyes"), groups.count("mouth")) == (10, 9, 12, 18)
    ibug = [i for _, _, i in INNER49]
    # the 68-point markup without the jaw (1-17) and the inner mouth corners (61, 65)
    assert ibug == [i for i in range(18, 69) if i not in (61, 65)]
    assert len(set(n for n, _, _ in INNER49)) == 49 and len(CONTOUR_NAMES) == 17


def test_round_trip(tmp_path):
    sem = grid_semantics()
    p = write_semantics(tmp_path / "s.json", sem)
    back = read_semantics(p, n_vertices=sem.n_vertices, faces=grid()[1])
    assert back.source == "imported" and back.mesh == "grid"
    np.testing.assert_array_equal(back.upper_face, sem.upper_face)
    np.testing.assert_array_equal(back.landmarks, sem.landmarks)
    for a, b in zip(back.contours, sem.contours):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(back.segment_labels, sem.segment_labels)
    np.testing.assert_allclose(back.segment_weights, sem.segment_weights, atol=1e-6)
    assert json.loads(p.read_text())["schema"] == SCHEMA


def test_landmark_order_in_file_is_free(doc):
    sem = from_document(doc)
    d = copy.deepcopy(doc)
    d["landmarks_inner49"].reverse()
    np.testing.assert_array_equal(from_document(d).landmarks, sem.landmarks)


def _set(d, path, value):
    *head, last = path
    for k in head:
        d = d[k]
    if value is _DELETE:
        del d[last]
    else:
        d[last] = value


_DELETE = object()
BAD = [
    (("schema",), "femtools.landmarks", "schema"),
    (("version",), 2, "version 2"),
    (("units",), "cm", "units"),
    (("n_vertices",), -3, "n_vertices"),
    (("upper_face",), _DELETE, 'missing field "upper_face"'),
    (("provenance", "source"), "guessed", "provenance.source"),
    (("upper_face", 0), 10_000, "out of range"),
    (("upper_face",), [], "upper_face is empty"),
    (("upper_face", 1), 210, "repeats"),
    (("landmarks_inner49", 3, "vertex"), 420, "is not an index"),
    (("landmarks_inner49", 3, "vertex"), 1.5, "is not an index"),
    (("landmarks_inner49", 3, "name"), "right_brow_outer", "duplicate landmark name"),
    (("landmarks_inner49", 3, "name"), "chin", "unknown landmark name"),
    (("contours17", 2, "vertices"), [5], "at least 2 vertices"),
    (("contours17", 2, "vertices"), [5, 25, 5], "repeats a vertex"),
    (("contours17", 2, "vertices", 0), -1, "out of range"),
    (("contours17", 2, "name"), "contour_01", "duplicate contour name"),
    (("segments", "labels", 0), 7, "segments.labels"),
    (("segments", "weights", 0), [0.5, 0.1], "summing to 1"),
    (("segments", "weights", 0), [float("nan"), 1.0], "NaN"),
    (("segments", "names"), ["a", "a"], "unique"),
]


@pytest.mark.parametrize("path,value,message", BAD, ids=[m for _, _, m in BAD])
def test_bad_document_named(tmp_path, doc, path, value, message):
    _set(doc, path, value)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(SemanticsError, match=message) as exc:
        read_semantics(p)
    assert str(p) in str(exc.value)


@pytest.mark.parametrize("count_key,count", [("landmarks_inner49", 48), ("contours17", 16)])
def test_bad_counts(tmp_path, doc, count_key, count):
    doc[count_key] = doc[count_key][:count]
    p = tmp_path / "short.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(SemanticsError, match=f"got {count}") as exc:
        read_semantics(p)
    assert str(p) in str(exc.value)


def test_unparseable_and_missing_files(tmp_path):
    p = tmp_path / "trunc.json"
    p.write_text('{"schema": "femtools.semantics", "version"')
    with pytest.raises(SemanticsError, match="not a JSON file"):
        read_semantics(p)
    with pytest.raises(SemanticsError, match="not found"):
        read_semantics(tmp_path / "absent.json")


def test_vertex_count_mismatch(tmp_path):
    p = write_semantics(tmp_path / "s.json", grid_semantics())
    with pytest.raises(SemanticsError, match="not 999"):
        read_semantics(p, n_vertices=999)


def test_check_on_mesh():
    V, F = grid()
    sem = grid_semantics()
    check_on_mesh(sem, F)
    # a jump of two rows is not a mesh edge
    c = np.array([45, 85, 105])
    bad = sem.replace(contours=(c,) + sem.contours[1:])
    with pytest.raises(InputError, match="share no mesh edge"):
        check_on_mesh(bad, F, name="x.json")
    # a landmark on a vertex no face uses lies off the surface
    keep = ~np.any(F == sem.landmarks[0], axis=1)
    with pytest.raises(InputError, match="not on the mesh surface"):
        check_on_mesh(sem, F[keep], name="x.json")


def test_dataclass_checks():
    sem = grid_semantics()
    with pytest.raises(SemanticsError, match="expected 49"):
        sem.replace(landmarks=sem.landmarks[:10])
    with pytest.raises(SemanticsError, match="source"):
        sem.replace(source="made up")
    assert sem.landmarks.flags.writeable is False
    assert isinstance(sem, Semantics) and sem.landmark("nose_tip") == int(sem.landmarks[13])


def test_json_schema_file_agrees(doc):
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(SCHEMA_FILE.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(doc, schema)
    # the structural faults a JSON Schema can express (not index ranges or unique names)
    structural = {"schema", "version 2", "units", "n_vertices", 'missing field "upper_face"', "provenance.source",
                  "upper_face is empty", "unknown landmark name", "at least 2 vertices"}
    for path, value, message in BAD:
        if message not in structural and not (message == "is not an index" and value == 1.5):
            continue
        d = copy.deepcopy(doc)
        _set(d, path, value)
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(d, schema)
