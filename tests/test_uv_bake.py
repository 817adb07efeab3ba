"""Texture baking: exact for a linear function of UV at covered pixel centres, dilation margin,
bilinear read-back, 8-bit PNG."""

import numpy as np
import pytest
from scipy import ndimage

from femtools.errors import InputError
from femtools.uv.bake import (
    bake,
    bake_vertex_maps,
    dilation_fill,
    pixel_centres,
    rasterize,
    sample_texture,
    to_uint8,
    write_png,
)
from tests import transfer_fixtures as tf


def layout(seed=0, nx=12, ny=9):
    """A jittered grid layout inside [0.1, 0.9]^2 (positive triangles)."""
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.linspace(0.1, 0.9, nx + 1), np.linspace(0.1, 0.9, ny + 1))
    uv = np.stack([xs.ravel(), ys.ravel()], 1)
    inner = (uv > 0.11).all(1) & (uv < 0.89).all(1)
    uv[inner] += rng.uniform(-0.01, 0.01, size=(inner.sum(), 2))
    return uv, tf.grid_faces(nx, ny)


def linear(uv):
    return np.stack([0.2 + 0.5 * uv[..., 0], 0.9 - 0.3 * uv[..., 1], 0.1 + 0.4 * uv[..., 0] + 0.2 * uv[..., 1]], -1)


def test_linear_function_exact_at_pixel_centres():
    uv, F = layout()
    R = rasterize(uv, F, (96, 80), dilation_px=0)
    img = bake(R, linear(uv), dtype=np.float64)
    C = pixel_centres(96, 80)
    assert np.abs(img[R.covered] - linear(C)[R.covered]).max() < 1e-9
    # the covered area is the layout's: [0.1, 0.9]^2 up to the pixel grid
    assert abs(R.covered.mean() - 0.64) < 0.03
    inside = (C > 0.1 + 1.5 / 80).all(-1) & (C < 0.9 - 1.5 / 80).all(-1)
    assert R.covered[inside].all() and not R.covered[~((C >= 0.1 - 1e-9).all(-1) & (C <= 0.9 + 1e-9).all(-1))].any()
    assert (img[~R.filled] == 0).all()
    assert len(np.unique(R.pixel)) == len(R.pixel)  # one owner per pixel


def test_dilation_fills_margin_from_nearest():
    uv, F = layout(1)
    R0 = rasterize(uv, F, 64, dilation_px=0)
    R = rasterize(uv, F, 64, dilation_px=4)
    assert (R.covered == R0.covered).all()
    dist = ndimage.distance_transform_edt(~R.covered)
    assert (R.filled == (dist <= 4)).all()
    assert R.dilated.sum() == (R.filled & ~R.covered).sum() > 0
    vals = linear(uv)
    a, b = bake(R0, vals), bake(R, vals)
    assert (a[R.covered] == b[R.covered]).all()
    # dilated pixels repeat their nearest covered pixel's value
    expect = dilation_fill(a, R.covered, 4)
    assert np.allclose(b, expect)


def test_dilation_fill_helper():
    img = np.zeros((9, 9))
    img[4, 4] = 5.0
    mask = img > 0
    out = dilation_fill(img, mask, 2)
    assert out[4, 6] == 5.0 and out[4, 7] == 0.0 and out[5, 5] == 5.0 and img[4, 6] == 0.0
    with pytest.raises(InputError):
        dilation_fill(img, mask[:3], 2)


def test_sample_texture_reads_back_linear_function():
    uv, F = layout(2)
    R = rasterize(uv, F, 128, dilation_px=8)
    img = bake(R, linear(uv), dtype=np.float64)
    rng = np.random.default_rng(5)
    P = rng.uniform(0.12, 0.88, size=(500, 2))
    assert np.abs(sample_texture(img, P) - linear(P)).max() < 1e-9
    # at the layout border the margin keeps bilinear lookups close to the function
    edge = np.column_stack([np.full(50, 0.1), np.linspace(0.1, 0.9, 50)])
    assert np.abs(sample_texture(img, edge) - linear(edge)).max() < 0.02


def test_bake_vertex_maps_components():
    uv, F = layout(3)
    R = rasterize(uv, F, 32)
    rng = np.random.default_rng(0)
    n = len(uv)
    basis = rng.normal(size=(3 * n, 4)).astype(np.float32)
    maps = dict(bake_vertex_maps(R, linear(uv), basis, components=2))
    assert list(maps) == ["mean", "pc_000", "pc_001"]
    assert np.allclose(maps["pc_001"], bake(R, basis[:, 1].reshape(n, 3)))
    assert maps["mean"].dtype == np.float32 and maps["mean"].shape == (32, 32, 3)


def test_png_roundtrip(tmp_path):
    from PIL import Image

    img = np.random.default_rng(0).uniform(-0.1, 1.1, size=(7, 5, 3))
    p = write_png(tmp_path / "t.png", img)
    back = np.asarray(Image.open(p))
    assert back.dtype == np.uint8 and (back == to_uint8(img)).all()
    assert (back[img <= 0] == 0).all() and (back[img >= 1] == 255).all()


def test_bad_inputs():
    uv, F = layout()
    with pytest.raises(InputError, match="texture size"):
        rasterize(uv, F, 1)
    with pytest.raises(InputError, match="faces"):
        rasterize(uv, F + 1000, 16)
    with pytest.raises(InputError, match="UVs"):
        rasterize(np.full_like(uv, np.nan), F, 16)
    R = rasterize(uv, F, 16)
    with pytest.raises(InputError, match="one per vertex"):
        bake(R, np.zeros((3, 3)))
