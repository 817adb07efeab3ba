"""The fit report's interactive 3-D view (:mod:`femtools.reporting.viewer3d`), in the colour camera.

What it shows, all in the colour camera's OpenCV axes (mm), the frame :func:`fit.obj` is written in:

- ``mesh``: the full-resolution fitted mesh, ``model.synthesize(alpha, beta) @ R.T + t`` (the vertices
  of ``fit.obj``), textured with the fit's ``texture.png`` (the face's own texture) or ``fit.png`` (the
  PCA albedo baked in the atlas) when the mesh step wrote one, else coloured by the PCA albedo per
  vertex, else plain; with the PCA albedo as a colour layer beside a texture;
- ``depth``: the frame's depth as points, coloured by their signed distance to the fitted surface;
- the colour camera (its frustum), whose "view from camera" shows the photo behind the mesh.

The array ``mesh_source (n2,) uint32`` maps each viewer vertex to its row of ``fit.obj`` (vertices are
split along the atlas seams, as WebGL needs one uv per vertex).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["fit_scene", "depth_points", "residual_colors", "MAX_POINTS", "CAP_MM", "VIEW_CAPTION"]

#: at most this many depth points go into the report (a regular pixel stride thins them)
MAX_POINTS = 20_000
#: residuals are coloured over [-CAP_MM, CAP_MM] mm, as the depth residual figure is
CAP_MM = 5.0
#: depth points are kept inside the fitted mesh's bounding box grown by this much (mm)
MARGIN_MM = 40.0

VIEW_CAPTION = (
    "The fitted full-resolution mesh in the colour camera, the frame's depth as points coloured by their signed "
    "distance to the fitted surface (blue: the surface in front of the measurement, red: behind, over "
    f"-{CAP_MM:g}..{CAP_MM:g} mm; magenta and cyan beyond; grey: farther than {4 * CAP_MM:g} mm, not the face), "
    "and the colour camera. Drag to orbit, scroll to zoom; \"View from camera\" looks through the colour camera "
    "with the photo behind the mesh. Works from the report folder on disk, no network.")


def depth_points(frame, V: np.ndarray, *, max_points: int = MAX_POINTS,
                 margin_mm: float = MARGIN_MM) -> tuple[np.ndarray, np.ndarray]:
    """The frame's depth near the fitted mesh, as colour-camera points, thinned.

    Parameters
    ----------
    frame : femtools.rgbd.frame.Frame
    V : (n, 3) float64, mm
        The fitted mesh in the colour camera (bounds the points kept).
    max_points : int
        At most this many points are returned.
    margin_mm : float
        Points outside the mesh's bounding box grown by this much are dropped.

    Returns
    -------
    P : (k, 3) float64, mm, colour-camera axes; ``k <= max_points``
    pixels : (k, 2) int64, the (row, column) of each point in the depth image
    """
    depth = np.asarray(frame.depth, dtype=np.float64)
    X = frame.depth_camera.backproject_depth(depth).reshape(-1, 3)
    ok = np.isfinite(X).all(axis=1)
    X = np.where(ok[:, None], X, 0.0)
    P = frame.depth_to_color.apply(X)
    lo, hi = V.min(axis=0) - margin_mm, V.max(axis=0) + margin_mm
    keep = ok & np.all((P >= lo) & (P <= hi), axis=1)
    # a regular stride on the pixel grid (rather than a random sample) keeps the cloud's scan-line
    # structure, so holes and edges of the measurement stay readable; one stride for rows and columns
    stride = max(1, int(np.ceil(np.sqrt(keep.sum() / max(max_points, 1)))))
    h, w = depth.shape
    rows, cols = np.divmod(np.arange(h * w), w)
    keep &= (rows % stride == 0) & (cols % stride == 0)
    idx = np.flatnonzero(keep)[:max_points]
    return P[idx], np.stack([rows[idx], cols[idx]], axis=1).astype(np.int64)


def signed_residual(P: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(k,) mm``: each point's distance to the surface, positive outside (on the normals' side):
    for a face seen from the camera, a measurement in front of the surface, as the depth residual
    figure's "model minus measured depth" is positive there."""
    from ..geometry.surface import SurfaceQuery

    if len(P) == 0:
        return np.zeros(0)
    cp = SurfaceQuery(V, F, name="fitted mesh").closest_points(P)
    return np.einsum("kd,kd->k", P - cp.points, cp.normal)


def residual_colors(residual_mm: np.ndarray, cap_mm: float = CAP_MM) -> np.ndarray:
    """``(k, 3) uint8``: the depth residual figure's colours, grey beyond ``4 * cap_mm`` (not the face)."""
    from ..reporting.draw import colorize

    c = colorize(np.asarray(residual_mm, dtype=np.float64)[None], -cap_mm, cap_mm)[0]
    c[np.abs(residual_mm) > 4 * cap_mm] = (0.62, 0.62, 0.62)
    return np.round(np.clip(c, 0, 1) * 255).astype(np.uint8)


def _corner_uv(level) -> tuple:
    # the atlas per face corner, as fit_stage writes fit.obj's texture coordinates
    if level.atlas is not None:
        return level.atlas.uv, level.atlas.faces_uv
    return level.uv, level.faces


def fit_scene(build, frame, fit, *, texture: str | Path | None = None, max_points: int = MAX_POINTS):
    """The :class:`~femtools.reporting.viewer3d.Scene` of one fit (module docstring).

    Parameters
    ----------
    build : femtools.fitting.build.FitBuild
    frame : femtools.rgbd.frame.Frame
        The frame as fitted (the finest image level the fit used).
    fit : femtools.fitting.fit.FitResult
    texture : path, optional
        The PNG that ``fit.obj``'s material uses (``texture.png`` or ``fit.png``).
    max_points : int
        At most this many depth points.
    """
    from ..reporting.viewer3d import Scene, split_uv_seams

    full = build.full
    V = full.model.synthesize(fit.alpha, fit.beta) @ fit.R.T + fit.t  # fit.obj's vertices
    F = np.asarray(full.faces, dtype=np.int64)
    albedo = None
    if full.albedo is not None and fit.albedo_coeffs is not None:
        albedo = np.clip(fit.albedo(full.albedo), 0.0, 1.0)
    scene = Scene(up=(0.0, -1.0, 0.0), front=(0.0, 0.0, -1.0), background="#f4f5f7")
    if texture is not None and Path(texture).is_file() and full.uv is not None:
        uv, fuv = _corner_uv(full)
        V2, F2, uv2, src = split_uv_seams(V, F, uv, fuv)
        layers = {"pca_albedo": albedo[src]} if albedo is not None else None
        scene.add_mesh("mesh", V2, F2, uv=uv2, texture=Path(texture).read_bytes(), layers=layers)
    else:
        src = np.arange(len(V))
        scene.add_mesh("mesh", V, F, colors=albedo)
    scene.add_array("mesh_source", src, dtype="uint32")
    if np.isfinite(frame.depth).any():
        P, _ = depth_points(frame, V, max_points=max_points)
        scene.add_points("depth", P, colors=residual_colors(signed_residual(P, V, F)), size_px=2.0)
    cam = frame.color_camera
    photo = np.round(np.clip(frame.rgb, 0, 1) * 255).astype(np.uint8)
    depth_mm = float(np.median(V[:, 2])) if len(V) else 100.0
    scene.set_camera(cam.K, cam.width, cam.height, image=photo, frustum_mm=0.5 * depth_mm)
    return scene
