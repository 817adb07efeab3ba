"""The (k, 3) point validator: each way of being wrong is caught and named."""

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.geometry.points import validate_points


def test_valid_points_come_back_float64():
    P = validate_points([[0, 1, 2], [3, 4, 5]], name="lm")
    assert P.dtype == np.float64 and P.shape == (2, 3)
    assert validate_points(np.zeros((0, 3))).shape == (0, 3)


@pytest.mark.parametrize("P,kw,msg", [
    (np.zeros((4, 2)), {}, r"expected \(k, 3\) points, got shape \(4, 2\)"),
    (np.zeros(3), {}, "got shape"),
    (np.zeros((4, 3)), {"n": 5}, r"expected \(5, 3\) points, got 4"),
    (np.zeros((0, 3)), {"allow_empty": False}, "no points"),
    (np.array([[0, 0, np.nan], [1, 1, 1], [np.inf, 0, 0]]), {}, "2 point"),
    ([["a", "b", "c"]], {}, "not numeric"),
])
def test_bad_points_are_named(P, kw, msg):
    with pytest.raises(InputError, match=msg) as e:
        validate_points(P, name="targets.npy", **kw)
    assert "targets.npy" in str(e.value)
