"""What ``femtools fit`` does not spend time on (issue 19, "Time to a result"): the report's
figures are drawn with Pillow (no matplotlib import). The figures still show their data (PNGs of the expected size, NaN
landmarks and an empty depth residual drawn, not refused)."""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image


def _size(png: bytes) -> tuple[int, int]:
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return Image.open(io.BytesIO(png)).size


def test_fit_imports_no_matplotlib(small_build, small_frames, tmp_path):
    code = ("import sys\n"
            "from click.testing import CliRunner\n"
            "from femtools_cli.main import main\n"
            f"r = CliRunner().invoke(main, ['fit', {str(small_build)!r}, {str(small_frames / 'seq_000')!r}, "
            f"{str(tmp_path / 'out')!r}, '--level-schedule', '500,2000', '--image-widths', '80,160'])\n"
            "assert r.exit_code in (0, 5), r.output\n"
            "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "matplotlib" not in out.stdout.split()
    figures = {p.name for p in (tmp_path / "out" / "qa" / "figures").iterdir()}
    assert {"overlay.png", "landmarks.png", "depth_residual.png", "albedo_lighting.png", "energy.png"} <= figures


@pytest.fixture
def scene():
    rng = np.random.default_rng(0)
    h, w = 120, 160
    rgb = rng.uniform(0, 1, (h, w, 3))
    mask = np.zeros((h, w), bool)
    mask[30:90, 50:110] = True
    return rgb, mask


def test_figures_draw_their_data(scene):
    from femtools.fitting import fit_figures as ff

    rgb, mask = scene
    obs = np.column_stack([np.linspace(55, 105, 66), np.linspace(35, 85, 66)])
    fit = obs + 1.0
    obs[3] = np.nan  # a missing landmark
    fit[60] = np.nan  # a contour line without a silhouette vertex
    w, h = _size(ff.overlay_figure(rgb, rgb[::-1], mask))
    assert w > 3 * ff.PANEL_PX and h > ff.PANEL_PX * 0.9
    assert _size(ff.landmark_figure(rgb, obs, fit, mask))[0] >= ff.WIDE_PX
    R = np.where(mask, np.linspace(-8, 8, mask.size).reshape(mask.shape), np.nan)
    assert _size(ff.depth_residual_figure(R, mask))[0] > 400
    assert _size(ff.depth_residual_figure(np.full(mask.shape, np.nan), np.zeros_like(mask)))[0] > 400
    sh = np.zeros((9, 3))
    sh[0] = 1.0
    assert _size(ff.appearance_figure(rgb, sh, mask))[0] > 2 * ff.PANEL_PX
    assert _size(ff.appearance_figure(None, sh))[0] > ff.PANEL_PX
    panels = {"500: stage1": [(np.arange(3), np.array([9.0, 4.0, 2.0])), (np.arange(3, 5), np.array([3.0, 1.0]))],
              "500: lighting/albedo": [(np.arange(1), np.array([0.5]))]}
    assert _size(ff.energy_figure(panels)) == (700, 300)
    assert _size(ff.energy_figure({"500: stage1": [(np.arange(2), np.array([0.0, -1.0]))]})) == (700, 300)


def test_colorize_maps_the_range_and_marks_the_rest():
    from femtools.reporting.draw import RDBU_R, colorize

    c = colorize(np.array([[-1.0, 0.0, 1.0, 2.0, -2.0, np.nan]]), -1.0, 1.0)[0]
    np.testing.assert_allclose(c[0], RDBU_R[0])
    np.testing.assert_allclose(c[1], RDBU_R[5])
    np.testing.assert_allclose(c[2], RDBU_R[-1])
    np.testing.assert_allclose(c[3:], [(1.0, 0.0, 1.0), (0.0, 1.0, 1.0), (0.62, 0.62, 0.62)])
