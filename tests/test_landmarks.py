"""Landmark files: round trip and validation of bad input."""

import json

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.landmarks import Landmarks, read_landmarks, write_landmarks


def _lm(positions=True):
    return Landmarks(names=("a", "b", "c"), groups=("eyes", "nose", "nose"), vertices=[0, 5, 9],
                     positions=np.arange(9.0).reshape(3, 3) if positions else None, mesh="m", n_vertices=10)


@pytest.mark.parametrize("positions", [True, False])
def test_round_trip(tmp_path, positions):
    p = write_landmarks(tmp_path / "l.json", _lm(positions))
    r = read_landmarks(p, n_vertices=10)
    assert r.names == ("a", "b", "c") and r.groups == ("eyes", "nose", "nose")
    assert np.array_equal(r.vertices, [0, 5, 9]) and r.n_vertices == 10 and r.mesh == "m"
    assert (r.positions is not None) == positions
    assert list(r.group("nose")) == [1, 2] and r.index("c") == 2


def _write(tmp_path, doc):
    p = tmp_path / "bad.json"
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return p


def _good():
    return json.loads(json.dumps({"schema": "femtools.landmarks", "version": 1, "mesh": "m", "n_vertices": 10,
                                  "units": "mm", "landmarks": [{"name": "a", "group": "g", "vertex": 1},
                                                               {"name": "b", "group": "g", "vertex": 2}]}))


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(schema="other"), "schema"),
    (lambda d: d.update(version=2), "version"),
    (lambda d: d.update(units="cm"), "units"),
    (lambda d: d["landmarks"][1].update(name="a"), "duplicate"),
    (lambda d: d["landmarks"][1].update(vertex=10), "out of range"),
    (lambda d: d["landmarks"][1].update(vertex=-1), "non-negative"),
    (lambda d: d["landmarks"][0].update(position=[0, 1, float("nan")]), "finite"),
    (lambda d: d["landmarks"][0].update(position=[0, 1]), "position"),
    (lambda d: d.update(landmarks=[]), "non-empty"),
    (lambda d: d["landmarks"][0].pop("name"), "no name"),
    (lambda d: d["landmarks"][0].update(position=[0, 1, 2]), "every landmark"),
])
def test_bad_files_name_the_file(tmp_path, mutate, message):
    doc = _good()
    mutate(doc)
    p = _write(tmp_path, json.dumps(doc).replace("NaN", "NaN"))
    with pytest.raises(InputError, match=message) as e:
        read_landmarks(p)
    assert str(p) in str(e.value)


def test_count_mismatch_and_truncated(tmp_path):
    p = _write(tmp_path, _good())
    with pytest.raises(InputError, match="not 11"):
        read_landmarks(p, n_vertices=11)
    with pytest.raises(InputError, match="JSON"):
        read_landmarks(_write(tmp_path, '{"schema": "femtools.landm'))
    with pytest.raises(InputError, match="not found"):
        read_landmarks(tmp_path / "missing.json")
