"""Matplotlib helpers return decodable, non-trivial PNGs and reject malformed input."""

import io

import numpy as np
import pytest
from PIL import Image

from femtools.errors import InputError
from femtools.reporting.plots import plot_grid, plot_lines


def decode(data):
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(int)


def test_plot_lines_line_log_and_bar():
    x = np.arange(1, 21)
    img = decode(plot_lines({"id": (x, 1.0 / x), "exp": (x, 2.0 / x)}, xlabel="mode", ylabel="sigma",
                            title="spectra", logy=True, hlines={"3 mm": 0.2}, size=(5, 3)))
    assert img.shape == (300, 500, 3) and img.std() > 10
    blue = (img[..., 2] > 150) & (img[..., 0] < 80)  # matplotlib's first colour C0
    assert blue.sum() > 100
    bars = decode(plot_lines({"a": ([1, 2, 3], [3, 1, 2]), "b": ([1, 2, 3], [1, 2, 3])}, kind="bar"))
    orange = (bars[..., 0] > 200) & (bars[..., 1] > 100) & (bars[..., 2] < 60)  # C1 bars
    assert orange.sum() > 500


def test_plot_grid_with_nan_and_ticks():
    A = np.arange(12, dtype=float).reshape(3, 4)
    A[0, 0] = np.nan
    img = decode(plot_grid(A, xticks=[5, 10, 25, 47], yticks=[10, 30, 50], cbar_label="error (mm)"))
    assert img.std() > 10
    yellow = (img[..., 0] > 200) & (img[..., 1] > 200) & (img[..., 2] < 80)  # viridis top cell
    assert yellow.sum() > 300


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: plot_lines({}), "no series"),
        (lambda: plot_lines({"a": ([1, 2], [1])}), "equal length"),
        (lambda: plot_lines({"a": 3}), "pair"),
        (lambda: plot_lines({"a": ([1], [1])}, kind="pie"), "kind"),
        (lambda: plot_grid(np.zeros(3)), "2-D"),
        (lambda: plot_grid(np.zeros((2, 3)), xticks=[1, 2]), "ticks"),
    ],
)
def test_bad_input(call, match):
    with pytest.raises(InputError, match=match):
        call()


def test_no_pyplot_state_leak():
    plot_lines({"a": ([0, 1], [0, 1])})
    pyplot = __import__("sys").modules.get("matplotlib.pyplot")
    assert pyplot is None or not pyplot.get_fignums()
