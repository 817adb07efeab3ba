import numpy as np
import pytest
from conftest import ICT_NPZ

from femtools.datasets.facewarehouse import read_facewarehouse
from femtools.datasets.ict import ICT_EXPRESSIONS, load_ict, write_ict_as_facewarehouse
from femtools.errors import DatasetError

pytestmark = pytest.mark.real_data


@pytest.fixture(scope="module")
def npz():
    if not ICT_NPZ.is_file():
        pytest.skip(f"ICT-FaceKit npz absent: {ICT_NPZ}")
    return ICT_NPZ


def test_load_ict_in_mm(npz):
    ict = load_ict(npz)
    raw = np.load(npz)
    np.testing.assert_allclose(ict.neutral, raw["neutral"].astype(np.float64) * 10.0)
    assert ict.quads.shape == (11144, 4) and ict.identity_modes.shape == (100, 11248, 3)
    assert 200 < np.ptp(ict.neutral, axis=0).max() < 400  # a head, in mm
    assert ict.source["unit"] == "cm"


def test_write_ict_as_facewarehouse_round_trip(npz, tmp_path):
    out = write_ict_as_facewarehouse(npz, tmp_path / "FW", n_identities=3, n_expressions=4, seed=5, objs="neutral")
    d = read_facewarehouse(out.root)
    assert d.tensor.shape == (3, 4, 11248, 3) and d.source["unit"] == "mm"
    ict = load_ict(npz)
    np.testing.assert_allclose(d.tensor[0, 0], ict.neutral, atol=1e-3)  # identity 0 = generic neutral
    assert out.expression_names == ("neutral",) + tuple(n for n, _ in ICT_EXPRESSIONS[:3])
    jaw = ict.expression_modes[ict.expression_names.index("jawOpen")]
    np.testing.assert_allclose(d.tensor[1, 1] - d.tensor[1, 0], jaw, atol=1e-3)
    assert np.abs(d.tensor[1, 0] - d.tensor[2, 0]).max() > 1.0  # sampled identities differ
    again = write_ict_as_facewarehouse(npz, tmp_path / "FW2", n_identities=3, n_expressions=1, seed=5, objs="none")
    np.testing.assert_array_equal(again.identity_weights, out.identity_weights)  # seeded
    np.testing.assert_array_equal(d.template.faces, ict.quads)


def test_ict_bad_inputs(npz, tmp_path):
    with pytest.raises(DatasetError, match="n_expressions"):
        write_ict_as_facewarehouse(npz, tmp_path / "x", n_expressions=99)
    np.savez(tmp_path / "partial.npz", neutral=np.zeros((3, 3)))
    with pytest.raises(DatasetError, match=r"partial\.npz.*missing key"):
        load_ict(tmp_path / "partial.npz")
