"""The synthetic PCA albedo: a plausible mean skin tone and smooth principal components.

The mean is a skin tone with redder lips, darker brows, slightly pink cheeks and ears. The
components are smooth random fields over canonical face coordinates (random Fourier features,
coarser for the leading components, correlated across RGB like skin), orthonormalised by QR
so that column k stays dominated by field k; standard deviations decrease with k.
"""

from __future__ import annotations

import numpy as np

from .head import EYE_X, EYE_Y, MOUTH_Y

__all__ = ["albedo_mean", "albedo_pca"]

_SKIN = np.array([0.80, 0.62, 0.52])
_LIPS = np.array([0.70, 0.38, 0.38])
_BROW = np.array([0.36, 0.26, 0.20])
_PINK = np.array([0.03, -0.03, -0.02])


def _g(u):
    return np.exp(-0.5 * u * u)


def albedo_mean(C: np.ndarray) -> np.ndarray:
    """Mean albedo ``(n, 3) float64`` in [0, 1] at canonical coordinates ``C (n, 3)`` mm."""
    X, Y, Z = C[:, 0], C[:, 1], C[:, 2]
    ax = np.abs(X)
    front = np.clip((Z - 10.0) / 35.0, 0.0, 1.0)
    lips = (np.exp(-((ax / 22.0) ** 4)) * np.exp(-(((Y - MOUTH_Y) / 7.5) ** 4)) * front)[:, None]
    brows = (np.exp(-(((ax - 31.0) / 17.0) ** 4)) * _g((Y - (EYE_Y + 17.0 + 0.08 * (ax - 20.0))) / 2.8)
             * front * (ax > 8.0))[:, None]
    cheeks = (_g((ax - 42.0) / 12.0) * _g((Y + 25.0) / 12.0) * front)[:, None]
    lids = (_g((ax - EYE_X) / 11.0) * _g((Y - EYE_Y) / 6.0) * front)[:, None]
    ears = (np.clip((ax - 60.0) / 10.0, 0.0, 1.0) * _g((Y - 5.0) / 25.0) * (Z < 10.0))[:, None]
    nostrils = (_g((ax - 6.5) / 3.0) * _g((Y + 38.0) / 2.5) * front)[:, None]
    a = _SKIN + cheeks * _PINK + ears * 0.6 * _PINK + lids * np.array([-0.04, -0.06, -0.04])
    a = a * (1.0 - lips) + _LIPS * lips
    a = a * (1.0 - 0.85 * brows) + _BROW * 0.85 * brows
    a = a * (1.0 - 0.4 * nostrils)
    return np.clip(a, 0.0, 1.0)


_BRIGHTNESS = np.array([1.0, 0.8, 0.7]) / np.linalg.norm([1.0, 0.8, 0.7])
_REDNESS = np.array([0.75, -0.45, -0.5]) / np.linalg.norm([0.75, -0.45, -0.5])


def albedo_pca(C: np.ndarray, n_components: int, rng: np.random.Generator):
    """Smooth orthonormal albedo components and their standard deviations.

    Parameters
    ----------
    C : (n, 3) float64, mm
        Canonical coordinates of the vertices.
    n_components : int
        Number of components M (at least 1).
    rng : numpy Generator

    Returns
    -------
    basis : (3n, M) float32
        Orthonormal columns in the ``r0, g0, b0, r1, ...`` order.
    std : (M,) float64, [0, 1] colour units
        Decreasing steeply (k^-1.3); the first component changes a vertex colour by about 0.08 rms.
    """
    n = len(C)
    M = int(n_components)
    if M < 1:
        raise ValueError(f"n_albedo_components must be positive, got {M}")
    fields = np.empty((3 * n, M))
    for k in range(M):
        wavelength = 220.0 / (1.0 + 0.25 * k)  # mm: coarse tone first, finer blotches later
        n_waves = 6
        omega = rng.standard_normal((n_waves, 3)) * (2 * np.pi / wavelength)
        phase = rng.uniform(0.0, 2 * np.pi, n_waves)
        # Skin varies mostly in brightness and redness (melanin and blood), so every colour
        # direction lies near the plane of those two axes; a little free chroma keeps the
        # components from being exactly two-dimensional in colour.
        a, b = rng.standard_normal((2, n_waves, 1))
        colours = a * _BRIGHTNESS + 0.35 * b * _REDNESS + 0.05 * rng.standard_normal((n_waves, 3))
        waves = np.cos(C @ omega.T + phase)  # (n, n_waves)
        fields[:, k] = (waves @ colours).ravel()
    Q, R = np.linalg.qr(fields)
    Q = Q * np.sign(np.diag(R))[None, :]  # deterministic signs
    # fast decay: overall tone first, fine blotches only faintly (real skin PCA decays steeply)
    std = 0.08 * np.sqrt(3 * n) * (1.0 + np.arange(M)) ** -1.3
    return Q.astype(np.float32), std
