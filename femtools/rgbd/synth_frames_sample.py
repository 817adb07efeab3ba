"""What ``femtools synth-frames`` draws: faces from the model priors, lights, head poses, trajectories.

Every draw takes an explicit ``numpy.random.Generator``; the stage spawns one per sequence and
per purpose from its seed (:func:`streams`), so switching the sensor noise off or adding a
sequence leaves the parameters of the others unchanged.

Head pose
    Angles are applied in model axes about the head centre ``c`` (a fixed model point: the
    centroid of the mean shape), then the facing rotation ``diag(1, -1, -1)``::

        X_cam = F Rz(roll) Ry(yaw) Rx(pitch) (X - c) + (tx, ty, z)
        R = F Rz Ry Rx,   t = (tx, ty, z) - R c

    A positive yaw turns the face towards the subject's left (model +z towards +x: the face
    looks to the image right), a positive pitch turns it downwards (+z towards -y), a positive
    roll raises the subject's left side (anticlockwise in the image). ``z`` is the head centre's
    distance along the optical axis; ``tx, ty`` put its projection within ``offset`` of the half
    image size from the image centre.
Smooth trajectories
    A smooth signal in [-1, 1] is a sum of 3 sinusoids with random frequencies in
    ``frequency_hz``, random phases and random positive amplitudes summing to 1
    (:func:`smooth_signal`): bounded, infinitely differentiable, its frame-to-frame change at
    most ``2 pi f_max / fps``. Angles are ``max * s(t)``, the distance ``mid + half * s(t)``.
    Expressions use zero-mean, unit-variance signals (:func:`gaussian_signal`, 3 sinusoids of
    amplitude ``sqrt(2/3)``), ``beta(t) = mu + scale sigma g(t)``, so every frame is a draw from
    the prior's marginal.
Lights
    Ambient plus one distant directional light (:func:`femtools.geometry.sh.ambient_directional`),
    its direction uniform on the spherical cap of ``cone_deg`` around the camera direction
    ``(0, 0, -1)``, raised by ``elevation_deg`` (light from above, as in most rooms), RGB
    strengths tinted by ``1 + tint N(0, 1)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["streams", "rotation_xyz", "head_pose", "smooth_signal", "gaussian_signal", "sample_light",
           "sample_face"]

#: the independent random streams of one sequence, in the order they are spawned
STREAMS = ("face", "pose", "light", "depth", "color", "landmarks")


def streams(seed: int, n_sequences: int) -> list[dict[str, np.random.Generator]]:
    """One generator per sequence and purpose (:data:`STREAMS`), spawned from ``seed``."""
    root = np.random.SeedSequence(int(seed))
    out = []
    for seq in root.spawn(int(n_sequences)):
        out.append({name: np.random.default_rng(s) for name, s in zip(STREAMS, seq.spawn(len(STREAMS)))})
    return out


def rotation_xyz(pitch_deg: float, yaw_deg: float, roll_deg: float) -> np.ndarray:
    """``Rz(roll) Ry(yaw) Rx(pitch)`` in model axes (degrees), (3, 3) float64."""
    a, b, c = np.radians([pitch_deg, yaw_deg, roll_deg])
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    Rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def head_pose(pitch_deg: float, yaw_deg: float, roll_deg: float, centre_cam: np.ndarray,
              centre_model: np.ndarray):
    """The model-to-camera :class:`~femtools.geometry.camera.Pose` of the module docstring.

    Parameters
    ----------
    pitch_deg, yaw_deg, roll_deg : float
    centre_cam : (3,) float64, mm
        Where the head centre lands in the camera frame ``(tx, ty, z)``.
    centre_model : (3,) float64, mm
        The head centre in model coordinates.
    """
    from ..conventions import MODEL_TO_CAMERA_FACING
    from ..geometry.camera import Pose

    R = MODEL_TO_CAMERA_FACING @ rotation_xyz(pitch_deg, yaw_deg, roll_deg)
    return Pose(R, np.asarray(centre_cam, dtype=np.float64) - R @ np.asarray(centre_model, dtype=np.float64))


def _sinusoids(rng: np.random.Generator, n: int, fps: float, frequency_hz, n_terms: int = 3):
    t = np.arange(n) / float(fps)
    f = rng.uniform(frequency_hz[0], frequency_hz[1], n_terms)
    phase = rng.uniform(0.0, 2.0 * np.pi, n_terms)
    return np.sin(2.0 * np.pi * f[None, :] * t[:, None] + phase[None, :])


def smooth_signal(rng: np.random.Generator, n: int, fps: float, frequency_hz) -> np.ndarray:
    """(n,) float64 in [-1, 1]: a bounded smooth signal sampled at ``fps`` (module docstring)."""
    waves = _sinusoids(rng, n, fps, frequency_hz)
    w = rng.dirichlet(np.ones(waves.shape[1]))
    return waves @ w


def gaussian_signal(rng: np.random.Generator, n: int, fps: float, frequency_hz, dims: int) -> np.ndarray:
    """(n, dims) float64: zero-mean, unit-variance smooth signals (module docstring)."""
    out = np.empty((n, dims))
    for k in range(dims):
        out[:, k] = _sinusoids(rng, n, fps, frequency_hz) @ np.full(3, np.sqrt(2.0 / 3.0))
    return out


def _cap_direction(rng: np.random.Generator, cone_deg: float, elevation_deg: float) -> np.ndarray:
    # uniform on the cap: cos(angle) uniform in [cos(cone), 1]
    cos_a = rng.uniform(np.cos(np.radians(cone_deg)), 1.0)
    sin_a = np.sqrt(max(0.0, 1.0 - cos_a * cos_a))
    phi = rng.uniform(0.0, 2.0 * np.pi)
    d = np.array([sin_a * np.cos(phi), sin_a * np.sin(phi), -cos_a])
    e = np.radians(elevation_deg)  # tilt the cap's axis upwards (camera -y) about camera x
    Rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    return Rx @ d


def sample_light(rng: np.random.Generator, light) -> dict:
    """One light: ``coeffs (nb, 3)`` and the parameters it was made from (JSON-ready).

    Parameters
    ----------
    rng : numpy Generator
    light : LightOptions
        ``order``, ``ambient`` and ``strength`` ranges, ``cone_deg``, ``elevation_deg``, ``tint``.
    """
    from ..geometry.sh import ambient_directional

    ambient = rng.uniform(*light.ambient)
    strength = rng.uniform(*light.strength) * (1.0 + light.tint * rng.standard_normal(3))
    direction = _cap_direction(rng, light.cone_deg, light.elevation_deg)
    coeffs = ambient_directional(ambient, direction, np.clip(strength, 0.0, None), light.order)
    return {"coeffs": coeffs, "ambient": float(ambient), "strength": strength.tolist(),
            "direction": direction.tolist()}


def sample_face(rng: np.random.Generator, model, n_albedo: int, faces) -> dict:
    """Identity ``alpha``, expression ``beta`` and albedo coefficients from the priors.

    ``alpha = mu_alpha + id_scale sigma_alpha z``, ``beta = mu_beta + exp_scale sigma_beta z``,
    albedo ``c = albedo_scale z`` (units of the albedo standard deviations), ``z ~ N(0, I)``.
    """
    alpha = model.mu_alpha + faces.id_scale * model.sigma_alpha * rng.standard_normal(model.id_dims)
    beta = model.mu_beta + faces.exp_scale * model.sigma_beta * rng.standard_normal(model.exp_dims)
    coeffs = faces.albedo_scale * rng.standard_normal(n_albedo)
    return {"alpha": alpha, "beta": beta, "albedo_coeffs": coeffs}
