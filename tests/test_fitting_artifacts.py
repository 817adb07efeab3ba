"""The fit stage's artifact contract (femtools.fitting.artifacts): read_fit and its refusals."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.fitting.artifacts import FIT_FILES, FIT_JSON, PARAMETER_KEYS, REQUIRED_PARAMETERS, read_fit


def _write(d, arrays: dict, record: dict | None = None):
    d.mkdir(parents=True, exist_ok=True)
    (d / FIT_JSON).write_text(json.dumps(record or {"status": "converged"}))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    (d / FIT_FILES["parameters"]).write_bytes(buf.getvalue())


def _params(rng, with_appearance=True) -> dict:
    p = {"R": np.eye(3), "t": rng.normal(size=3), "alpha": rng.normal(size=5), "beta": rng.normal(size=4)}
    if with_appearance:
        p.update(sh=rng.normal(size=(4, 3)), albedo_coeffs=rng.normal(size=6))
    return p


def test_read_fit_round_trips_the_arrays(tmp_path):
    rng = np.random.default_rng(0)
    p = _params(rng)
    assert set(p) == set(PARAMETER_KEYS)
    _write(tmp_path / "a", p, {"status": "unreliable"})
    out = read_fit(tmp_path / "a")
    assert out.status == "unreliable" and out.directory == tmp_path / "a"
    for k in PARAMETER_KEYS:
        np.testing.assert_array_equal(getattr(out, k), p[k])
    # a fit without the appearance stages has no lighting or albedo
    _write(tmp_path / "b", _params(rng, with_appearance=False))
    b = read_fit(tmp_path / "b")
    assert b.sh is None and b.albedo_coeffs is None and b.alpha.shape == (5,)


def test_read_fit_names_what_is_wrong(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_fit(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="not a fit output"):
        read_fit(tmp_path / "empty")
    d = tmp_path / "noparams"
    _write(d, _params(np.random.default_rng(1)))
    (d / FIT_FILES["parameters"]).unlink()
    with pytest.raises(InputError, match="missing"):
        read_fit(d)
    (d / FIT_FILES["parameters"]).write_bytes(b"not a zip")
    with pytest.raises(InputError, match="cannot be read"):
        read_fit(d)
    for k in REQUIRED_PARAMETERS:
        p = _params(np.random.default_rng(2))
        del p[k]
        _write(tmp_path / k, p)
        with pytest.raises(InputError, match=f"lacks {k}"):
            read_fit(tmp_path / k)
