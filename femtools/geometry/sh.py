"""Real spherical harmonics for Lambertian shading: the one place that fixes the conventions.

Every shader and fitter in femtools (the renderer, synth-frames, the appearance fit and the
photometric refinement, paper III-A) uses this module, so lighting coefficients mean the same
thing everywhere.

Conventions
-----------
Orders
    ``order=1`` is the paper's 1st-order lighting (bands ``l <= 1``: 4 coefficients per colour
    channel); ``order=2`` adds ``l = 2`` (9 coefficients).
Band order
    By degree, then ``m = -l .. l`` (Ramamoorthi & Hanrahan 2001, "An efficient representation
    for irradiance environment maps", eq. 12)::

        k : 0    1    2    3    4     5     6           7     8
        Y : Y00  Y1-1 Y10  Y11  Y2-2  Y2-1  Y20         Y21   Y22
            c0   c1 y c1 z c1 x c2 xy c2 yz c3(3z^2-1) c2 xz c4(x^2-y^2)

Normalisation
    Orthonormal on the unit sphere (``integral Y_i Y_j dw = delta_ij``), no Condon-Shortley
    phase: ``c0 = 1/(2 sqrt(pi))``, ``c1 = sqrt(3/(4 pi))``, ``c2 = sqrt(15/(4 pi))``,
    ``c3 = sqrt(5/(16 pi))``, ``c4 = sqrt(15/(16 pi))``.
Cosine lobe
    **Folded into the coefficients.** The basis functions carry the normalisation constants
    above and nothing else; a coefficient vector ``l`` (``(nb, 3)``, one column per RGB
    channel) describes the *irradiance* directly::

        E(n) = sum_k l_k Y_k(n)            shading(n) = albedo * E(n)

    If the distant radiance is ``L(w) = sum_k L_k Y_k(w)``, the Lambertian irradiance is
    ``E(n) = sum_k A_l(k) L_k Y_k(n)`` with ``A_0 = pi, A_1 = 2 pi/3, A_2 = pi/4``, i.e.
    ``l_k = A_l(k) L_k`` (:func:`convolve_cosine_lobe`). The Lambertian ``1/pi`` and any camera
    exposure are folded in as well: a fitted ``l`` is whatever makes ``albedo * E`` equal the
    observed colour in [0, 1], and the albedo/lighting scale ambiguity is pinned by the fitter
    (``fitting/appearance.py``), not here. Shading is linear in ``l`` and is *not* clamped at
    zero, so the fit stays a linear least-squares problem.
Axes
    Normals are unit vectors in **camera axes (OpenCV: +x right, +y down, +z forward)**:
    shading happens on the posed mesh in the camera frame, so lighting is fixed to the camera
    and a head turning under it changes its shading. A surface facing the camera has
    ``n = (0, 0, -1)``; a light "from the camera" has direction ``(0, 0, -1)``.
Off the unit sphere
    The basis is evaluated as the polynomials above on the vectors as given (callers pass unit
    normals). :func:`sh_basis_jacobian` differentiates those polynomials; a caller whose normal
    is ``n = m / |m|`` chains through ``(I - n n^T) / |m|``, which removes the radial part, so
    the extension off the sphere does not matter.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = [
    "ORDERS", "COSINE_LOBE", "BAND_NAMES", "n_bands", "order_of", "band_degrees", "sh_basis",
    "sh_basis_jacobian", "irradiance", "shade", "convolve_cosine_lobe", "ambient_directional",
]

#: Supported orders (highest degree ``l``).
ORDERS = (1, 2)

#: Cosine-lobe convolution factors ``A_l`` for ``l = 0, 1, 2`` (Ramamoorthi & Hanrahan 2001).
COSINE_LOBE = (np.pi, 2.0 * np.pi / 3.0, np.pi / 4.0)

#: Names of the 9 bands in storage order (the first 4 are order 1).
BAND_NAMES = ("Y00", "Y1-1", "Y10", "Y11", "Y2-2", "Y2-1", "Y20", "Y21", "Y22")

_C0 = 0.5 / np.sqrt(np.pi)
_C1 = np.sqrt(3.0 / (4.0 * np.pi))
_C2 = np.sqrt(15.0 / (4.0 * np.pi))
_C3 = np.sqrt(5.0 / (16.0 * np.pi))
_C4 = np.sqrt(15.0 / (16.0 * np.pi))

_DEGREES = np.array([0, 1, 1, 1, 2, 2, 2, 2, 2])


def n_bands(order: int) -> int:
    """Coefficients per colour channel: 4 for ``order=1``, 9 for ``order=2``."""
    if order not in ORDERS:
        raise InputError("order", f"spherical-harmonics order {order!r} is not one of {ORDERS}")
    return (order + 1) ** 2


def order_of(nb: int) -> int:
    """The order whose band count is ``nb`` (4 -> 1, 9 -> 2)."""
    for order in ORDERS:
        if (order + 1) ** 2 == nb:
            return order
    raise InputError("coeffs", f"{nb} spherical-harmonics bands; expected 4 (order 1) or 9 (order 2)")


def band_degrees(order: int) -> np.ndarray:
    """Degree ``l`` of each band, ``(nb,) int``."""
    return _DEGREES[: n_bands(order)].copy()


def _normals(normals, name="normals") -> np.ndarray:
    n = np.asarray(normals, dtype=np.float64)
    if n.ndim != 2 or n.shape[1] != 3:
        raise InputError(name, f"expected shape (k, 3), got {n.shape}")
    if not np.isfinite(n).all():
        raise InputError(name, "contains NaN or infinite values")
    return n


def sh_basis(normals: np.ndarray, order: int) -> np.ndarray:
    """Real SH basis evaluated at unit normals.

    Parameters
    ----------
    normals : (k, 3) float64
        Unit normals, camera axes (OpenCV).
    order : {1, 2}

    Returns
    -------
    (k, nb) float64
        ``Y_b(n_i)`` in the band order of the module docstring; ``nb = 4`` or ``9``.
    """
    nb = n_bands(order)
    n = _normals(normals)
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    B = np.empty((n.shape[0], nb))
    B[:, 0] = _C0
    B[:, 1] = _C1 * y
    B[:, 2] = _C1 * z
    B[:, 3] = _C1 * x
    if order >= 2:
        B[:, 4] = _C2 * x * y
        B[:, 5] = _C2 * y * z
        B[:, 6] = _C3 * (3.0 * z * z - 1.0)
        B[:, 7] = _C2 * x * z
        B[:, 8] = _C4 * (x * x - y * y)
    return B


def sh_basis_jacobian(normals: np.ndarray, order: int) -> np.ndarray:
    """Derivative of :func:`sh_basis` with respect to the normal.

    Parameters
    ----------
    normals : (k, 3) float64
        Camera axes.
    order : {1, 2}

    Returns
    -------
    (k, nb, 3) float64
        ``J[i, b, j] = d Y_b(n_i) / d n_ij`` of the polynomials in the module docstring (chain
        through the normalisation of the normal in the caller).
    """
    nb = n_bands(order)
    n = _normals(normals)
    k = n.shape[0]
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    J = np.zeros((k, nb, 3))
    J[:, 1, 1] = _C1
    J[:, 2, 2] = _C1
    J[:, 3, 0] = _C1
    if order >= 2:
        J[:, 4, 0], J[:, 4, 1] = _C2 * y, _C2 * x
        J[:, 5, 1], J[:, 5, 2] = _C2 * z, _C2 * y
        J[:, 6, 2] = 6.0 * _C3 * z
        J[:, 7, 0], J[:, 7, 2] = _C2 * z, _C2 * x
        J[:, 8, 0], J[:, 8, 1] = 2.0 * _C4 * x, -2.0 * _C4 * y
    return J


def _coeffs(coeffs) -> np.ndarray:
    c = np.asarray(coeffs, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3:
        raise InputError("coeffs", f"expected shape (nb, 3) (RGB), got {c.shape}")
    if not np.isfinite(c).all():
        raise InputError("coeffs", "contains NaN or infinite values")
    order_of(c.shape[0])
    return c


def irradiance(normals: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """Irradiance ``E(n) = sum_k l_k Y_k(n)`` per RGB channel (lobe folded into ``coeffs``).

    Parameters
    ----------
    normals : (k, 3) float64
        Unit normals, camera axes.
    coeffs : (nb, 3) float64
        Lighting, ``nb = 4`` (order 1) or ``9`` (order 2); one column per RGB channel.

    Returns
    -------
    (k, 3) float64
        Not clamped: a strongly directional order-1 light gives small negative values on the
        far side, as its linear fit would.
    """
    c = _coeffs(coeffs)
    return sh_basis(normals, order_of(c.shape[0])) @ c


def shade(albedo: np.ndarray, normals: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """Lambertian SH shading ``albedo * E(n)``.

    Parameters
    ----------
    albedo : (k, 3) float64, [0, 1]
        Per-vertex (or per-pixel) RGB albedo.
    normals : (k, 3) float64
        Unit normals in camera axes.
    coeffs : (nb, 3) float64
        Lighting coefficients (:func:`irradiance`).

    Returns
    -------
    (k, 3) float64
        Shaded colour, not clipped to [0, 1].
    """
    a = np.asarray(albedo, dtype=np.float64)
    n = _normals(normals)
    if a.shape != n.shape:
        raise InputError("albedo", f"shape {a.shape} does not match the normals {n.shape}")
    return a * irradiance(n, coeffs)


def convolve_cosine_lobe(radiance_coeffs: np.ndarray) -> np.ndarray:
    """Irradiance coefficients from radiance coefficients: ``l_k = A_l(k) L_k``.

    Parameters
    ----------
    radiance_coeffs : (nb, 3) float64
        SH projection of the distant radiance ``L(w)`` (same band order).

    Returns
    -------
    (nb, 3) float64
        Coefficients for :func:`irradiance` and :func:`shade`.
    """
    L = _coeffs(radiance_coeffs)
    A = np.asarray(COSINE_LOBE)[_DEGREES[: L.shape[0]]]
    return L * A[:, None]


def _rgb(value, name) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.size == 1:
        v = np.repeat(v, 3)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise InputError(name, f"expected a finite scalar or RGB triple, got {value!r}")
    return v


def ambient_directional(ambient, direction, strength, order: int) -> np.ndarray:
    """Coefficients of "uniform ambient plus one distant directional light".

    The true irradiance of this light is ``ambient + strength * max(0, n . d)``; the returned
    coefficients are its exact SH projection truncated at ``order`` (Funk-Hecke:
    ``strength * sum_l A_l (2l+1)/(4 pi) P_l(n . d)``, i.e. ``1/4 + cos/2`` at order 1 and
    ``+ 5/16 P_2(cos)`` at order 2; the clamped cosine is approximated within ``0.25 strength``
    at order 1 and ``0.094 strength`` at order 2). The ambient part is exact at any order.

    Parameters
    ----------
    ambient : float or (3,) float
        Irradiance of the uniform part (the shading of every normal), per RGB channel.
    direction : (3,) float
        Direction *towards* the light in camera axes (OpenCV); normalised here. A light at the
        camera is ``(0, 0, -1)``; one above the camera, shining down, is ``(0, -1, 0)``.
    strength : float or (3,) float
        Irradiance of the directional part on a surface facing it, per RGB channel.
    order : {1, 2}

    Returns
    -------
    (nb, 3) float64
    """
    nb = n_bands(order)
    a, s = _rgb(ambient, "ambient"), _rgb(strength, "strength")
    d = np.asarray(direction, dtype=np.float64).reshape(-1)
    norm = np.linalg.norm(d) if d.shape == (3,) and np.isfinite(d).all() else 0.0
    if norm == 0.0:
        raise InputError("direction", f"expected a finite non-zero 3-vector, got {direction!r}")
    # a delta of radiance at d has SH coefficients Y_k(d); the lobe turns them into irradiance
    y = sh_basis((d / norm)[None, :], order)[0]
    A = np.asarray(COSINE_LOBE)[_DEGREES[:nb]]
    coeffs = (A * y)[:, None] * s[None, :]
    coeffs[0] += a / _C0
    return coeffs
