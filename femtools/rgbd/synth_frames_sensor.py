"""The Kinect v1 sensor model of ``femtools synth-frames``: depth noise, quantisation, holes; colour noise.

Depth (a structured-light sensor: an IR projector and an IR camera ``b`` apart)
    The sensor measures the disparity ``d = b f / z`` (px) of its projected pattern, ``z`` the
    depth (the camera ``Z``, mm), ``f`` the IR camera's focal length at the native 640x480
    (px), and reports ``z = b f / d``. femtools models:

    - **noise** Gaussian in disparity, ``d' = d + N(0, sigma_d^2)`` with
      ``sigma_d = sigma_1m b f / (1000 mm)^2``; to first order this is axial depth noise
      ``sigma_z(z) = sigma_1m (z / 1000 mm)^2``, growing with the square of the distance
      (Khoshelham & Elberink 2012 measured about 1.5 mm at 1 m for Kinect v1);
    - **quantisation** of the disparity to ``1 / s`` px (Kinect v1: ``s = 8``),
      ``d'' = round(s d') / s``, so ``z = b f / d''`` takes discrete values whose step is
      ``dz = z^2 / (s b f)`` (2.9 mm at 1 m for ``b = 75 mm, f = 580 px``, 11.5 mm at 2 m);
    - the driver's **whole millimetres** (the 16-bit depth PNG stores the same);
    - **holes**: where the surface is seen at a grazing angle (the angle between the surface
      normal and the ray back to the camera above ``grazing_deg``), in a band ``edge_px`` wide
      along silhouettes and depth discontinuities (jumps above ``edge_jump_mm`` between
      4-neighbours, where the pattern breaks up), and random per-pixel dropout.

Colour
    Additive Gaussian sensor noise per channel, then 8-bit quantisation
    (``round(255 x) / 255``), as an 8-bit PNG stores it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["disparity_noise_sigma", "quantisation_step_mm", "kinect_depth", "depth_holes", "view_cosines",
           "sensed_depth", "color_sensor"]


def disparity_noise_sigma(noise_at_1m_mm: float, baseline_mm: float, focal_px: float) -> float:
    """Disparity noise (px) that gives ``noise_at_1m_mm`` of axial noise at 1 m."""
    return float(noise_at_1m_mm) * float(baseline_mm) * float(focal_px) / 1e6


def quantisation_step_mm(z_mm, baseline_mm: float, focal_px: float, subpixel: int) -> np.ndarray:
    """Depth step ``z^2 / (s b f)`` (mm) of 1/s-pixel disparity quantisation at depth ``z``."""
    z = np.asarray(z_mm, dtype=np.float64)
    return z * z / (subpixel * baseline_mm * focal_px)


def kinect_depth(z: np.ndarray, rng: np.random.Generator, *, baseline_mm: float, focal_px: float,
                 noise_at_1m_mm: float, subpixel: int, round_mm: bool = True) -> np.ndarray:
    """Noisy, quantised depth from the true depth (module docstring).

    Parameters
    ----------
    z : (...) float64, mm
        True depth; NaN where there is none (kept NaN).
    rng : numpy Generator
    baseline_mm, focal_px : float
        Projector-camera baseline and the IR camera's native focal length.
    noise_at_1m_mm : float
        Axial noise standard deviation at 1 m (0: none).
    subpixel : int
        Disparity steps per pixel (0: no quantisation).
    round_mm : bool
        Round to whole millimetres.

    Returns
    -------
    (...) float64, mm
    """
    z = np.asarray(z, dtype=np.float64)
    out = np.full(z.shape, np.nan)
    ok = np.isfinite(z) & (z > 0)
    bf = baseline_mm * focal_px
    d = bf / z[ok]
    if noise_at_1m_mm > 0:
        d = d + rng.normal(0.0, disparity_noise_sigma(noise_at_1m_mm, baseline_mm, focal_px), d.shape)
    if subpixel > 0:
        d = np.rint(d * subpixel) / subpixel
    with np.errstate(divide="ignore"):
        zz = np.where(d > 0, bf / np.where(d > 0, d, 1.0), np.nan)
    if round_mm:
        zz = np.rint(zz)
    out[ok] = np.where(zz > 0, zz, np.nan)
    return out


def depth_holes(depth: np.ndarray, cos_view: np.ndarray, rng: np.random.Generator, *, grazing_deg: float,
                edge_px: int, edge_jump_mm: float, dropout: float) -> np.ndarray:
    """Where a Kinect loses the depth of a rendered depth image (module docstring).

    Parameters
    ----------
    depth : (h, w) float64, mm
        Noise-free depth, NaN where nothing was hit.
    cos_view : (h, w) float64
        ``|n . r|`` of the surface normal and the unit pixel ray (1 facing the camera, 0 grazing);
        ignored where ``depth`` is NaN.
    rng : numpy Generator
    grazing_deg : float
        Largest angle between normal and ray that is still measured (90: no grazing holes).
    edge_px : int
        Width of the band removed along silhouettes and jumps (0: none).
    edge_jump_mm : float
        Depth difference between 4-neighbours that counts as a discontinuity.
    dropout : float
        Probability that any other measured pixel is lost.

    Returns
    -------
    (h, w) bool
        True where the depth is to be dropped (only at pixels that have depth).
    """
    from scipy import ndimage

    valid = np.isfinite(depth)
    holes = np.zeros(depth.shape, bool)
    if grazing_deg < 90.0:
        with np.errstate(invalid="ignore"):
            holes |= valid & (cos_view < np.cos(np.radians(grazing_deg)))
    if edge_px > 0:
        # an edge pixel has a 4-neighbour without depth or more than edge_jump_mm away
        z = np.where(valid, depth, np.inf)
        edge = np.zeros(depth.shape, bool)
        with np.errstate(invalid="ignore"):
            dv = np.abs(np.diff(z, axis=0))
            dh = np.abs(np.diff(z, axis=1))
        jv = ~(dv <= edge_jump_mm)  # inf - inf is NaN: both missing counts as an edge, masked below
        jh = ~(dh <= edge_jump_mm)
        edge[:-1] |= jv
        edge[1:] |= jv
        edge[:, :-1] |= jh
        edge[:, 1:] |= jh
        if edge_px > 1:
            edge = ndimage.binary_dilation(edge, iterations=edge_px - 1)
        holes |= valid & edge
    if dropout > 0:
        holes |= valid & (rng.random(depth.shape) < dropout)
    return holes


def view_cosines(cast) -> np.ndarray:
    """``|n . r|`` of each hit's interpolated normal and its unit pixel ray, as ``depth_holes`` takes it.

    Parameters
    ----------
    cast : femtools.geometry.raycast.RenderResult
        A ray cast (its ``camera``, ``pixels`` and ``hit_normal``).

    Returns
    -------
    (h, w) float64
        1 facing the camera, 0 grazing; NaN where nothing was hit.
    """
    cam = cast.camera
    rows, cols = np.divmod(cast.pixels, cam.width)
    rays = np.column_stack([(cols - cam.cx) / cam.fx, (rows - cam.cy) / cam.fy, np.ones(len(rows))])
    cos_view = np.full(cam.height * cam.width, np.nan)
    cos_view[cast.pixels] = np.abs(np.einsum("ij,ij->i", cast.hit_normal, rays)) / np.linalg.norm(rays, axis=1)
    return cos_view.reshape(cam.shape)


def sensed_depth(cast, rng: np.random.Generator, options, *, edge_px: int) -> np.ndarray:
    """The Kinect depth image of a ray cast in the depth camera: holes (``depth_holes``), then
    disparity noise and quantisation (``kinect_depth``), drawn from ``rng`` in that order.

    Parameters
    ----------
    cast : femtools.geometry.raycast.RenderResult
        The noise-free cast in the depth camera.
    rng : numpy Generator
    options : femtools.rgbd.synth_frames_options.DepthOptions
    edge_px : int
        Width of the edge band at this image size (``options.edge_px`` is at 640x480).

    Returns
    -------
    (h, w) float64, mm
        NaN where there is no depth (nothing hit, or a hole).
    """
    z = cast.depth
    holes = depth_holes(z, view_cosines(cast), rng, grazing_deg=options.grazing_deg, edge_px=edge_px,
                        edge_jump_mm=options.edge_jump_mm, dropout=options.dropout)
    depth = kinect_depth(z, rng, baseline_mm=options.baseline_mm, focal_px=options.focal_px,
                         noise_at_1m_mm=options.noise_at_1m_mm, subpixel=options.subpixel)
    depth[holes] = np.nan
    return depth


def color_sensor(rgb: np.ndarray, rng: np.random.Generator, *, noise: float) -> np.ndarray:
    """Sensor noise (Gaussian, standard deviation ``noise`` in [0, 1] units) and 8-bit quantisation.

    Parameters
    ----------
    rgb : (h, w, 3) float64
        Rendered colour (may leave [0, 1]: it is clipped).
    rng : numpy Generator
    noise : float

    Returns
    -------
    (h, w, 3) float64 in [0, 1], multiples of 1/255
    """
    # float32 draws and in-place steps: the noise of a 640x480 image costs ~10 ms instead of ~40
    x = np.array(rgb, dtype=np.float32)
    if noise > 0:
        x += np.float32(noise) * rng.standard_normal(x.shape, dtype=np.float32)
    np.clip(x, 0.0, 1.0, out=x)
    x *= 255.0
    np.rint(x, out=x)
    return x.astype(np.float64) / 255.0
