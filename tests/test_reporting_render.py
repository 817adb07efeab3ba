"""Off-screen rendering: PNGs decode, have the requested size, show the mesh the right way up."""

import io

import numpy as np
import pytest
from PIL import Image

from femtools.errors import FemtoolsError, InputError
from femtools.reporting import render as render_mod
from femtools.reporting.figures import compose, heat_map, overlay, render_boundary, render_grid, render_views
from femtools.reporting.render import render_mesh, rendering_available

OK, WHY = rendering_available()
needs_gl = pytest.mark.skipif(not OK, reason=f"off-screen rendering unavailable: {WHY}")


def plane(n=12, axis="z"):
    """A square n x n grid in [-50, 50]^2 mm facing +axis (CCW seen from +axis)."""
    s = np.linspace(-50, 50, n + 1)
    A, B = np.meshgrid(s, s, indexing="xy")
    a, b, c = A.ravel(), B.ravel(), np.zeros(A.size)
    # (right, up, normal) for the viewer on +axis: +z -> (x, y); +x -> (-z, y)
    V = np.column_stack([a, b, c]) if axis == "z" else np.column_stack([c, b, -a])
    F = []
    for j in range(n):
        for i in range(n):
            p = j * (n + 1) + i
            F += [[p, p + 1, p + n + 2], [p, p + n + 2, p + n + 1]]
    return V, np.array(F)


def decode(data):
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(int)


def halves_by_colour(V, key):
    """Per-vertex RGB: red where key > 0, blue elsewhere."""
    c = np.zeros((len(V), 3))
    c[key > 0] = (1.0, 0.1, 0.1)
    c[key <= 0] = (0.1, 0.1, 1.0)
    return c


@needs_gl
def test_render_mesh_png_size_and_content():
    V, F = plane()
    img = decode(render_mesh(V, F, size=(320, 240)))
    assert img.shape == (240, 320, 3)
    assert img.std() > 5  # not uniform
    centre = img[100:140, 140:180]
    assert 60 < centre.mean() < 250  # the plane faces the light: lit, not black, not background


@needs_gl
def test_front_view_axes():
    V, F = plane()
    img = decode(render_mesh(V, F, colors=halves_by_colour(V, V[:, 0]), size=(200, 200)))
    left, right = img[60:140, 40:90], img[60:140, 110:160]
    assert right[..., 0].mean() > right[..., 2].mean() + 40  # +x (red) on the right
    assert left[..., 2].mean() > left[..., 0].mean() + 40
    img = decode(render_mesh(V, F, colors=halves_by_colour(V, V[:, 1]), size=(200, 200)))
    top, bottom = img[40:90, 60:140], img[110:160, 60:140]
    assert top[..., 0].mean() > top[..., 2].mean() + 40  # +y (red) at the top
    assert bottom[..., 2].mean() > bottom[..., 0].mean() + 40


@needs_gl
def test_side_view_looks_from_plus_x():
    V, F = plane(axis="x")
    img = decode(render_mesh(V, F, colors=halves_by_colour(V, V[:, 2]), view="side", size=(200, 200)))
    left = img[60:140, 40:90]
    assert left[..., 0].mean() > left[..., 2].mean() + 40  # +z (towards the face's front) on the left
    # Seen from behind (front view of a +x-facing plane) nothing faces the camera squarely.
    assert img.std() > 5


@needs_gl
def test_views_grid_heatmap_overlay_sizes():
    V, F = plane(8)
    img = decode(render_views(V, F, size=(160, 120)))
    assert img.shape[0] > 120 and img.shape[1] >= 3 * 160  # three panels plus labels and padding
    grid = decode(render_grid([(V, F)] * 3 + [dict(V=V + 5, F=F, colors=np.ones((len(V), 3)) * 0.5)],
                              ncols=2, size=(100, 100), labels=list("abcd")))
    assert grid.shape[1] >= 200 and grid.shape[0] >= 200
    err = np.hypot(V[:, 0], V[:, 1]) / 10
    data = heat_map(V, F, err, size=(300, 300))
    hm = decode(data)
    assert hm.shape[1] == 300 + 2 * 6 and hm.shape[0] > 300 and len(data) < 200_000  # panel, padding, legend
    hot = (hm[..., 0] > 150) & (hm[..., 2] < 80)  # the red/orange part of the "hot" map
    assert hot.sum() > 200
    ov = decode(overlay(V + np.array([0, 0, 0.5]), F, V, F, size=(200, 200)))
    red = (ov[..., 0] > 150) & (ov[..., 1] < 90)
    assert red.sum() > 1000  # the offset red mesh is in front of the white target


@needs_gl
def test_heat_map_masks_vertices_without_counterpart_and_caps_outliers():
    from femtools.reporting.figures import robust_clim

    V, F = plane(12)
    err = np.full(len(V), 0.5)
    left = V[:, 0] < np.median(V[:, 0])
    err[left] = 500.0  # far vertices (no counterpart): must neither set the scale nor look hot
    mask = ~left
    assert robust_clim(err, mask) == (0.0, 0.5)
    assert robust_clim(err)[1] == 500.0  # without the mask the far half sets the cap
    data = heat_map(V, F, err, mask=mask, size=(300, 300))
    hm = decode(data)[:300]  # the panel, above the legend
    grey = (np.abs(hm[..., 0].astype(int) - hm[..., 1]) < 12) & (np.abs(hm[..., 1].astype(int) - hm[..., 2]) < 12) \
        & (hm[..., 0] > 90) & (hm[..., 0] < 200)
    assert grey.sum() > 2000
    # a few values above an explicit cap are drawn in the named above-cap colour (blue)
    err2 = np.where(left, 5.0, 0.5)
    hm2 = decode(heat_map(V, F, err2, clim=(0.0, 1.0), size=(300, 300)))[:300]
    blue = (hm2[..., 2] > 120) & (hm2[..., 0] < 100)
    assert blue.sum() > 2000


@needs_gl
def test_boundary_figure_and_default_png_small():
    V, F = plane(10)
    data = render_boundary(V, F, [list(range(11))], views=("front",), size=(300, 300))
    img = decode(data)
    blue = (img[..., 2] > 120) & (img[..., 0] < 90)  # the first loop colour (#1f77b4)
    assert blue.sum() > 50
    assert len(render_mesh(V, F)) < 200_000  # default 600 x 600


@needs_gl
def test_bad_arguments():
    V, F = plane(2)
    with pytest.raises(InputError, match="one per vertex"):
        render_mesh(V, F, scalars=np.zeros(3))
    with pytest.raises(InputError, match="colors"):
        render_mesh(V, F, colors=np.zeros((len(V), 4)))
    with pytest.raises(InputError, match="unknown view"):
        render_mesh(V, F, view="top")
    with pytest.raises(InputError, match="size"):
        render_mesh(V, F, size=(2, 2))


def test_inputs_not_mutated():
    V, F = plane(3)
    V.setflags(write=False)
    F.setflags(write=False)
    s = V[:, 0].copy()
    if OK:
        render_mesh(V, F, scalars=s, size=(64, 64))
    assert np.array_equal(s, V[:, 0])


def test_compose_layout():
    a = np.zeros((10, 20, 3), np.uint8)
    b = np.full((6, 8, 3), 255, np.uint8)
    out = compose([a, b, a], ncols=2, pad=2)
    assert out.shape == (2 * 10 + 3 * 2, 2 * 20 + 3 * 2, 3)
    with pytest.raises(InputError):
        compose([a], labels=["x", "y"])


def test_guard_names_what_to_install(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(render_mod.sys, "platform", "linux")
    monkeypatch.setattr(render_mod, "_OFFSCREEN_CLASSES", set())  # pretend VTK has only X11
    with pytest.raises(FemtoolsError, match="libegl1.*vtk-osmesa"):
        render_mod.rendering_backend.__wrapped__()
