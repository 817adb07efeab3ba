"""Seeded random identities: interpretable Gaussian parameters plus a smooth residual shape.

An identity is a vector ``z`` of :data:`N_IDENTITY_PARAMS` standard-normal numbers: the first
:data:`PARAMETERS` are interpretable (face width, nose length, ...), the rest weight a fixed set
of smooth radial bumps spread over the parameter domain (the person-specific residual).
:func:`face_params` maps ``z`` to :class:`head.FaceParams`; :func:`identity_surface` evaluates
the surface on any parameter sampling.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .head import MEAN_FACE, PHI_RANGE_DEG, THETA_MAX_DEG, FaceParams, face_surface

__all__ = ["N_IDENTITY_PARAMS", "PARAMETERS", "face_params", "identity_surface", "sample_identities"]

#: Interpretable parameters: (name, FaceParams field, change per standard deviation).
#: Scales are relative (x 1 + c z), lengths mm; chosen so +-2 sd stays a plausible adult.
PARAMETERS: tuple[tuple[str, str, float], ...] = (
    ("face_width", "width", 0.045),
    ("face_length", "length", 0.04),
    ("head_depth", "depth", 0.035),
    ("jaw_width", "jaw_width", 0.05),
    ("eye_spacing", "eye_x", 1.8),
    ("eye_depth", "eye_socket", 1.8),
    ("brow_ridge", "brow", 1.4),
    ("nose_length", "nose_tip_y", -3.0),
    ("nose_width", "nose_width", 0.1),
    ("nose_projection", "nose_height", 2.5),
    ("nose_bridge", "nose_bridge", 1.5),
    ("cheekbones", "cheekbone", 1.6),
    ("cheek_fullness", "cheek", 1.5),
    ("lip_fullness", "lips", 0.18),
    ("mouth_width", "mouth_width", 0.06),
    ("chin_projection", "chin", 2.0),
    ("chin_height", "chin_y", 3.0),
    ("forehead_slope", "forehead", -3.5),
    ("ear_size", "ear", 0.07),
)
_RELATIVE = {"width", "length", "depth", "jaw_width", "nose_width", "lips", "mouth_width", "ear"}

#: Residual bumps: a fixed lattice over the parameter domain, amplitude sd in mm.
_RES_THETA = np.radians(np.linspace(-0.8, 0.8, 6) * THETA_MAX_DEG)
_RES_PHI = np.radians(np.linspace(PHI_RANGE_DEG[0] + 15.0, PHI_RANGE_DEG[1] - 10.0, 5))
_RES_WIDTH = np.radians(16.0)
_RES_SD = 1.2
N_RESIDUAL = len(_RES_THETA) * len(_RES_PHI)
#: Length of an identity vector: interpretable parameters then residual weights.
N_IDENTITY_PARAMS = len(PARAMETERS) + N_RESIDUAL


def sample_identities(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` identity vectors ``(n, N_IDENTITY_PARAMS) float64``, standard normal.

    Values are clipped to +-2.5 sd so that no sample is a caricature.
    """
    return np.clip(rng.standard_normal((n, N_IDENTITY_PARAMS)), -2.5, 2.5)


def face_params(z: np.ndarray) -> FaceParams:
    """Map an identity vector ``z (N_IDENTITY_PARAMS,)`` to :class:`FaceParams`."""
    z = np.asarray(z, dtype=np.float64)
    if z.shape != (N_IDENTITY_PARAMS,):
        raise ValueError(f"identity vector must have shape ({N_IDENTITY_PARAMS},), got {z.shape}")
    changes = {}
    for k, (_name, field, step) in enumerate(PARAMETERS):
        base = getattr(MEAN_FACE, field)
        changes[field] = base * (1.0 + step * z[k]) if field in _RELATIVE else base + step * z[k]
    changes["residual"] = tuple(float(v) for v in _RES_SD * z[len(PARAMETERS):])
    return dataclasses.replace(MEAN_FACE, **changes)


def residual_field(theta: np.ndarray, phi: np.ndarray, coeffs) -> np.ndarray:
    """Smooth radial residual ``(n,)`` mm: Gaussian bumps on a lattice in parameter space."""
    coeffs = np.asarray(coeffs, dtype=np.float64)
    if coeffs.size == 0:
        return np.zeros(np.shape(theta))
    gt = np.exp(-0.5 * ((np.asarray(theta)[:, None] - _RES_THETA[None, :]) / _RES_WIDTH) ** 2)
    gp = np.exp(-0.5 * ((np.asarray(phi)[:, None] - _RES_PHI[None, :]) / _RES_WIDTH) ** 2)
    W = coeffs.reshape(len(_RES_THETA), len(_RES_PHI))
    return np.einsum("ni,ij,nj->n", gt, W, gp)


def identity_surface(theta: np.ndarray, phi: np.ndarray, z: np.ndarray | None) -> np.ndarray:
    """Neutral surface ``(n, 3) float64`` mm of identity ``z`` (None: the mean face)."""
    if z is None:
        return face_surface(theta, phi, MEAN_FACE)
    fp = face_params(z)
    return face_surface(theta, phi, fp, residual_field(theta, phi, fp.residual))
