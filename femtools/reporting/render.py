"""Off-screen mesh rendering with pyvista (EGL or OSMesa), returning PNG bytes.

Model axes (see :mod:`femtools.conventions`): +y up, +z towards the viewer, +x the subject's
left. ``"front"`` therefore looks down -z with up = +y; ``"three_quarter"`` turns the camera
40 degrees towards the subject's left (+x) and slightly up; ``"side"`` looks at the left profile
from +x.

Every public function renders in a throw-away off-screen plotter and never touches its inputs.
:func:`rendering_backend` checks once per process that an off-screen OpenGL context exists and
raises :class:`~femtools.errors.FemtoolsError` saying what to install otherwise.
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import sys
from dataclasses import dataclass
from typing import Any, Iterator, Literal, Sequence

import numpy as np

from ..errors import FemtoolsError, InputError

View = Literal["front", "three_quarter", "side"]

#: Unit vectors from the look-at point towards the camera, per view (model axes).
VIEW_DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "front": (0.0, 0.0, 1.0),
    "three_quarter": (float(np.sin(np.radians(40))), 0.18, float(np.cos(np.radians(40)))),
    "side": (1.0, 0.0, 0.0),
}
UP = (0.0, 1.0, 0.0)
#: Default surface colour: a neutral warm grey that shows shading well on white.
MESH_COLOR = (0.86, 0.83, 0.80)
BACKGROUND = "white"

_OFFSCREEN_CLASSES = {"vtkEGLRenderWindow", "vtkOSOpenGLRenderWindow"}
_INSTALL_HINT = (
    "install an off-screen OpenGL driver: EGL (Debian/Ubuntu: apt-get install libegl1 "
    "libgl1-mesa-dri) or OSMesa (pip install vtk-osmesa), or run with an X display (DISPLAY, "
    "e.g. under xvfb-run)"
)


@functools.cache
def rendering_backend() -> str:
    """Name of the VTK render window class used for off-screen rendering.

    Returns
    -------
    str
        ``"vtkEGLRenderWindow"``, ``"vtkOSOpenGLRenderWindow"``, or an on-screen class when a
        display is available (Windows, macOS, X11 with ``DISPLAY`` set).

    Raises
    ------
    FemtoolsError
        If pyvista/VTK is missing or no OpenGL context can be created, naming what to install.
    """
    try:
        import pyvista  # noqa: F401
        import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (registers the OpenGL factories)
        from vtkmodules.vtkRenderingCore import vtkRenderWindow
    except ImportError as exc:
        raise FemtoolsError(f"rendering needs pyvista and VTK ({exc}); pip install pyvista") from None
    with _quiet_vtk():
        window = vtkRenderWindow()
        name = window.GetClassName()
        has_display = sys.platform in ("win32", "darwin") or bool(os.environ.get("DISPLAY"))
        if name not in _OFFSCREEN_CLASSES and not has_display:
            # An X11-only VTK build without a display aborts the process on first render,
            # so refuse before trying.
            raise FemtoolsError(f"cannot render off-screen: VTK uses {name} and no display is set; {_INSTALL_HINT}")
        window.SetOffScreenRendering(True)
        if not window.SupportsOpenGL():
            raise FemtoolsError(f"cannot render: {name} reports no usable OpenGL; {_INSTALL_HINT}")
        window.Finalize()
    return name


def rendering_available() -> tuple[bool, str]:
    """``(True, backend)`` if :func:`rendering_backend` succeeds, else ``(False, reason)``."""
    try:
        return True, rendering_backend()
    except FemtoolsError as exc:
        return False, str(exc)


@contextlib.contextmanager
def _quiet_vtk() -> Iterator[None]:
    # VTK logs "bad X server connection" on every window when it falls back to EGL; that is
    # the expected path on a headless machine, so only errors are let through.
    try:
        from vtkmodules.vtkCommonCore import vtkLogger
    except ImportError:  # pragma: no cover
        yield
        return
    before = vtkLogger.GetCurrentVerbosityCutoff()
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
    try:
        yield
    finally:
        vtkLogger.SetStderrVerbosity(before)


@dataclass(frozen=True)
class Polyline:
    """A curve drawn over a mesh (e.g. a boundary loop).

    Attributes
    ----------
    points : (k, 3) float64, mm
    color : str or (3,) float in [0, 1]
    closed : bool
        Join the last point back to the first.
    width : float
        Line width in pixels (drawn as shaded tubes).
    """

    points: np.ndarray
    color: Any = "#1f6fff"
    closed: bool = True
    width: float = 5.0


def _mesh_arrays(V, F, name: str) -> tuple[np.ndarray, np.ndarray]:
    from ..mesh.validate import validate_mesh

    return validate_mesh(V, F, name=name, allow_degenerate=True, allow_duplicate=True)


def to_polydata(V, F, *, name: str = "mesh"):
    """A :class:`pyvista.PolyData` copy of a triangle mesh (inputs untouched)."""
    import pyvista as pv

    V, F = _mesh_arrays(V, F, name)
    cells = np.hstack([np.full((len(F), 1), 3, dtype=np.int64), F]).ravel()
    return pv.PolyData(V.copy(), cells)


def _check_per_vertex(arr, n: int, width: int | None, what: str, *, allow_nan: bool = False) -> np.ndarray:
    a = np.asarray(arr, dtype=np.float64)
    want = (n,) if width is None else (n, width)
    if a.shape != want:
        raise InputError(what, f"expected shape {want} (one per vertex), got {a.shape}")
    if not (np.isfinite(a) | (allow_nan & np.isnan(a))).all():
        raise InputError(what, "contains NaN or infinite values")
    return a


def _rgb_uint8(colors, n: int) -> np.ndarray:
    c = _check_per_vertex(colors, n, 3, "colors")
    # Per the conventions albedo is float in [0, 1]; 0..255 input is accepted as well.
    if c.max(initial=0.0) > 1.0 + 1e-9:
        c = c / 255.0
    return np.clip(np.rint(c * 255.0), 0, 255).astype(np.uint8)


def add_mesh_actor(
    plotter,
    V,
    F,
    *,
    scalars=None,
    cmap: str = "inferno",
    clim: tuple[float, float] | None = None,
    scalar_bar_title: str | None = None,
    colors=None,
    color=MESH_COLOR,
    opacity: float = 1.0,
    show_edges: bool = False,
    name: str = "mesh",
    nan_color=None,
    above_color=None,
):
    """Add one shaded triangle mesh to ``plotter`` (smooth shading, mild specular).

    Parameters are as in :func:`render_mesh`; ``colors`` wins over ``scalars``, which wins over
    the constant ``color``. With ``scalars``, ``nan_color`` colours NaN values and
    ``above_color`` values above ``clim[1]``.
    """
    poly = to_polydata(V, F, name=name)
    n = poly.n_points
    kw: dict[str, Any] = dict(
        smooth_shading=True, specular=0.25, specular_power=20.0, ambient=0.12, diffuse=0.85,
        opacity=opacity, show_edges=show_edges, edge_color="#404040", line_width=0.5,
    )
    if colors is not None:
        poly.point_data["rgb"] = _rgb_uint8(colors, n)
        kw.update(scalars="rgb", rgb=True)
    elif scalars is not None:
        s = _check_per_vertex(scalars, n, None, "scalars", allow_nan=nan_color is not None)
        poly.point_data["scalars"] = s
        if clim is None:
            lo, hi = float(np.nanmin(s, initial=0.0)), float(np.nanmax(s, initial=0.0))
            clim = (lo, hi if hi > lo else lo + 1.0)
        kw.update(scalars="scalars", cmap=cmap, clim=tuple(float(c) for c in clim))
        if nan_color is not None:
            kw["nan_color"] = nan_color
        if above_color is not None:
            kw["above_color"] = above_color
        if scalar_bar_title is not None:
            kw["scalar_bar_args"] = dict(
                title=scalar_bar_title, vertical=True, color="black", n_labels=5, fmt=_bar_format(clim),
                position_x=0.84, position_y=0.12, width=0.07, height=0.76,
                title_font_size=16, label_font_size=14,
            )
        else:
            kw["show_scalar_bar"] = False
    else:
        kw["color"] = color
    return plotter.add_mesh(poly, **kw)


def _bar_format(clim) -> str:
    span = abs(float(clim[1]) - float(clim[0]))
    return "%.0f" if span >= 20 else "%.1f" if span >= 2 else "%.2f" if span >= 0.2 else "%.2g"


def add_polylines(plotter, polylines: Sequence[Polyline]) -> None:
    """Draw :class:`Polyline` curves as shaded tubes (always visible over the surface)."""
    import pyvista as pv

    for pl_ in polylines:
        P = np.asarray(pl_.points, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2:
            raise InputError("polyline", f"points must be (k >= 2, 3), got {P.shape}")
        idx = list(range(len(P))) + ([0] if pl_.closed else [])
        line = pv.PolyData(P.copy(), lines=np.array([len(idx), *idx], dtype=np.int64))
        plotter.add_mesh(line, color=pl_.color, line_width=pl_.width, render_lines_as_tubes=True,
                         lighting=True)


def set_view(plotter, view: str, *, zoom: float = 1.0) -> None:
    """Point the camera along :data:`VIEW_DIRECTIONS` ``[view]`` and fit the scene."""
    if view not in VIEW_DIRECTIONS:
        raise InputError("view", f"unknown view {view!r}; expected one of {sorted(VIEW_DIRECTIONS)}")
    d = np.asarray(VIEW_DIRECTIONS[view])
    xmin, xmax, ymin, ymax, zmin, zmax = plotter.bounds
    centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2, (zmin + zmax) / 2])
    radius = max(np.linalg.norm([xmax - xmin, ymax - ymin, zmax - zmin]) / 2, 1e-9)
    plotter.camera_position = [tuple(centre + 4.0 * radius * d / np.linalg.norm(d)), tuple(centre), UP]
    plotter.reset_camera()
    if zoom != 1.0:
        plotter.camera.zoom(zoom)


@contextlib.contextmanager
def offscreen_plotter(size: tuple[int, int] = (600, 600), *, background=BACKGROUND) -> Iterator[Any]:
    """A :class:`pyvista.Plotter` rendering off-screen, closed on exit.

    Raises
    ------
    FemtoolsError
        If off-screen rendering is unavailable (see :func:`rendering_backend`).
    """
    rendering_backend()
    import pyvista as pv

    w, h = _check_size(size)
    with _quiet_vtk():
        plotter = pv.Plotter(off_screen=True, window_size=(w, h), lighting="light_kit")
        try:
            plotter.set_background(background)
            yield plotter
        finally:
            plotter.close()


def _check_size(size) -> tuple[int, int]:
    try:
        w, h = (int(s) for s in size)
    except (TypeError, ValueError):
        raise InputError("size", f"expected (width, height) in pixels, got {size!r}") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise InputError("size", f"width and height must be in 16..8192 pixels, got {size!r}")
    return w, h


def screenshot(plotter) -> np.ndarray:
    """The current frame as ``(h, w, 3) uint8``."""
    with _quiet_vtk():
        img = plotter.screenshot(return_img=True)
    return np.ascontiguousarray(img[..., :3])


def png_bytes(img: np.ndarray) -> bytes:
    """Encode ``(h, w, 3) uint8`` as PNG."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(img, dtype=np.uint8)).save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def _title(plotter, title: str | None) -> None:
    if title:
        plotter.add_text(str(title), position="upper_edge", font_size=12, color="black")


def render_mesh(
    V,
    F,
    *,
    scalars=None,
    cmap: str = "inferno",
    clim: tuple[float, float] | None = None,
    scalar_bar_title: str | None = None,
    colors=None,
    color=MESH_COLOR,
    view: View = "front",
    size: tuple[int, int] = (600, 600),
    title: str | None = None,
    polylines: Sequence[Polyline] = (),
    show_edges: bool = False,
    zoom: float = 1.0,
    background=BACKGROUND,
) -> bytes:
    """Render one triangle mesh off-screen and return a PNG.

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64
    scalars : (n,) float, optional
        Per-vertex values mapped through ``cmap`` (e.g. an error in mm).
    cmap : str
        Matplotlib colormap name for ``scalars``.
    clim : (lo, hi), optional
        Colour range; defaults to the range of ``scalars``.
    scalar_bar_title : str, optional
        Show a vertical colour bar with this title (e.g. ``"error (mm)"``).
    colors : (n, 3) float in [0, 1] (or 0..255), optional
        Per-vertex RGB (albedo); overrides ``scalars``.
    color : colour
        Constant surface colour when neither ``colors`` nor ``scalars`` is given.
    view : {"front", "three_quarter", "side"}
    size : (width, height) pixels
    title : str, optional
        Text at the top edge.
    polylines : sequence of Polyline
        Curves drawn over the mesh (boundary loops, landmarks paths).
    show_edges : bool
        Draw the wireframe over the surface.
    zoom : float
        Camera zoom after fitting the mesh (> 1 magnifies).

    Returns
    -------
    bytes
        PNG of ``size``.
    """
    with offscreen_plotter(size, background=background) as pl:
        add_mesh_actor(pl, V, F, scalars=scalars, cmap=cmap, clim=clim, scalar_bar_title=scalar_bar_title,
                       colors=colors, color=color, show_edges=show_edges)
        add_polylines(pl, polylines)
        _title(pl, title)
        set_view(pl, view, zoom=zoom)
        return png_bytes(screenshot(pl))


def render_frames(V, F, views: Sequence[str], *, size=(400, 400), title: str | None = None,
                  polylines: Sequence[Polyline] = (), zoom: float = 1.0, background=BACKGROUND,
                  **mesh_kw) -> list[np.ndarray]:
    """Render one mesh from several ``views`` in one plotter; ``(h, w, 3) uint8`` frames.

    ``mesh_kw`` are the colouring arguments of :func:`render_mesh` (``scalars``, ``cmap``,
    ``clim``, ``scalar_bar_title``, ``colors``, ``color``, ``show_edges``).
    """
    frames = []
    with offscreen_plotter(size, background=background) as pl:
        add_mesh_actor(pl, V, F, **mesh_kw)
        add_polylines(pl, polylines)
        _title(pl, title)
        for view in views:
            set_view(pl, view, zoom=zoom)
            frames.append(screenshot(pl))
    return frames
