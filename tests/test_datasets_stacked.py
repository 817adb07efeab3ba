"""The lazy FaceWarehouse read (per-tester memmaps behind a TesterStack) equals the eager one."""

import numpy as np
import pytest

from femtools.datasets import stacked  # (not the class: pytest would try to collect Test*)
from femtools.datasets.facewarehouse import read_facewarehouse, write_facewarehouse
from femtools.errors import DatasetError


@pytest.fixture
def fw_root(tmp_path, grid, fw_tensor):
    _, Q, uv, Quv = grid
    return write_facewarehouse(tmp_path / "FW", fw_tensor, Q, uv, Quv, objs="neutral")


def test_lazy_equals_eager(fw_root, fw_tensor):
    eager = read_facewarehouse(fw_root)
    lazy = read_facewarehouse(fw_root, lazy=True)
    assert isinstance(lazy.tensor, stacked.TesterStack) and lazy.tensor.shape == eager.tensor.shape
    assert lazy.tensor.nbytes == eager.tensor.nbytes and lazy.tensor.dtype == np.float32
    np.testing.assert_array_equal(np.asarray(lazy.tensor), eager.tensor)
    np.testing.assert_array_equal(lazy.tensor[1], eager.tensor[1])
    np.testing.assert_array_equal(lazy.tensor[:, :, 3:7], eager.tensor[:, :, 3:7])
    idx = np.array([0, 5, 19])
    np.testing.assert_array_equal(lazy.tensor[:, :, idx], eager.tensor[:, :, idx])
    np.testing.assert_array_equal(lazy.tensor[2, 3], eager.tensor[2, 3])
    out = np.empty((3, 4, 4, 3))
    lazy.tensor.copy_slab_to(out, slice(3, 7))
    np.testing.assert_array_equal(out, eager.tensor[:, :, 3:7])
    np.testing.assert_array_equal(lazy.template.V, eager.template.V)


def test_lazy_applies_units_and_never_writes_files(fw_root, fw_tensor):
    lazy = read_facewarehouse(fw_root, units="cm", lazy=True)
    np.testing.assert_allclose(np.asarray(lazy.tensor), fw_tensor * 10.0, rtol=1e-6)
    slab = lazy.tensor[:, :, 0:2]
    slab[:] = 0.0  # a copy: the memmapped files are untouched
    np.testing.assert_array_equal(read_facewarehouse(fw_root).tensor, fw_tensor)


def test_lazy_still_checks_nan(fw_root):
    bs = fw_root / "Tester_3" / "Blendshape" / "shape.bs"
    raw = bytearray(bs.read_bytes())
    off = 12 + 4 * (1 * 20 * 3 + 4 * 3)  # shape 1, vertex 4, x
    raw[off:off + 4] = np.float32(np.nan).tobytes()
    bs.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"Tester_3.*NaN.*shape 1, vertex 4"):
        read_facewarehouse(fw_root, lazy=True)


def test_build_from_lazy_equals_eager(fw_root):
    from femtools.model import build_bilinear

    eager = build_bilinear(read_facewarehouse(fw_root).tensor)
    lazy = build_bilinear(read_facewarehouse(fw_root, lazy=True).tensor)
    np.testing.assert_array_equal(lazy.core, eager.core)
    np.testing.assert_array_equal(lazy.U_id, eager.U_id)
