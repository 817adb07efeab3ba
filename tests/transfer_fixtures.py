"""Known-truth fixtures of the transfer tests: a height-field donor and model vertices lying exactly
on its piecewise-linear surface, with analytic albedo fields and their derivative bounds."""

from __future__ import annotations

import numpy as np

#: donor grid spacing (mm) and extent
H_DONOR = 2.0
SIZE = (200.0, 160.0)


def height(x, y):
    """The surface's height (mm): a gently curved face-sized patch."""
    return 20.0 * np.sin(x / 50.0) * np.cos(y / 60.0)


def grid_faces(nx: int, ny: int) -> np.ndarray:
    """CCW triangles (normals +z) of an ``(ny + 1) x (nx + 1)`` vertex grid, split along the 10-01 diagonal."""
    idx = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    return np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([d, c, b], -1).reshape(-1, 3)]).astype(np.int64)


def donor_mesh():
    """``(V (n, 3), F (m, 3))`` of the donor height field, spacing :data:`H_DONOR`."""
    nx, ny = int(SIZE[0] / H_DONOR), int(SIZE[1] / H_DONOR)
    xs, ys = np.meshgrid(np.linspace(0, SIZE[0], nx + 1), np.linspace(0, SIZE[1], ny + 1))
    V = np.stack([xs.ravel(), ys.ravel(), height(xs, ys).ravel()], axis=1)
    return V, grid_faces(nx, ny)


def on_donor(xy: np.ndarray, donor_V: np.ndarray) -> np.ndarray:
    """Lift ``(k, 2)`` points vertically onto the donor's piecewise-linear surface (exact)."""
    nx = int(SIZE[0] / H_DONOR)
    x, y = xy[:, 0], xy[:, 1]
    i = np.clip(np.floor(x / H_DONOR).astype(int), 0, nx - 1)
    j = np.clip(np.floor(y / H_DONOR).astype(int), 0, int(SIZE[1] / H_DONOR) - 1)
    u, v = x / H_DONOR - i, y / H_DONOR - j
    z = donor_V[:, 2].reshape(-1, nx + 1)
    lower = u + v <= 1.0
    z_lo = (1 - u - v) * z[j, i] + u * z[j, i + 1] + v * z[j + 1, i]
    z_hi = (u + v - 1) * z[j + 1, i + 1] + (1 - u) * z[j + 1, i] + (1 - v) * z[j, i + 1]
    return np.column_stack([x, y, np.where(lower, z_lo, z_hi)])


def model_mesh(donor_V: np.ndarray, nx: int = 36, ny: int = 28, seed: int = 0):
    """A coarser, jittered grid mesh whose vertices lie exactly on the donor surface."""
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.linspace(3.0, SIZE[0] - 3.0, nx + 1), np.linspace(3.0, SIZE[1] - 3.0, ny + 1))
    xy = np.stack([xs.ravel(), ys.ravel()], axis=1)
    xy += rng.uniform(-1.2, 1.2, size=xy.shape)
    return on_donor(xy, donor_V), grid_faces(nx, ny)


#: analytic albedo: channel c is 0.5 + 0.4 sin(x / 20 + phase_c) cos(y / 25)
PHASES = np.array([0.0, 0.7, 1.9])


def albedo(P: np.ndarray) -> np.ndarray:
    """``(k, 3)`` RGB of the analytic albedo at points ``P (k, 3)``."""
    return 0.5 + 0.4 * np.sin(P[:, :1] / 20.0 + PHASES) * np.cos(P[:, 1:2] / 25.0)


#: bounds of the analytic albedo: max |grad f| and max spectral norm of the Hessian (any channel)
ALBEDO_GRAD = 0.4 * np.hypot(1 / 20.0, 1 / 25.0)
ALBEDO_HESS = 0.4 * np.sqrt(1 / 20.0**4 + 1 / 25.0**4 + 2 / (20.0 * 25.0) ** 2)


def component_fields(P: np.ndarray, waves: np.ndarray) -> np.ndarray:
    """``(k, 3, M)`` fields ``sin(w_m . p + c)`` per channel ``c`` (raw, before orthonormalisation)."""
    return np.sin(np.einsum("kd,md->km", P, waves)[:, None, :] + np.arange(3)[None, :, None])


def make_donor(*, n_components: int = 5, segments: bool = True, seed: int = 1):
    """The analytic donor as a :class:`DonorModel`, plus the truth needed to check a transfer.

    Returns ``(donor, truth)``; ``truth["R_inv"]`` maps raw component fields to the donor's
    orthonormal basis (``basis = raw @ R_inv``), ``truth["waves"]`` the wave vectors (1/mm).
    """
    from femtools.datasets.bfm import DonorModel

    rng = np.random.default_rng(seed)
    V, F = donor_mesh()
    n = len(V)
    waves = rng.uniform(-1.0, 1.0, size=(n_components, 3)) / 30.0
    raw = component_fields(V, waves).reshape(3 * n, n_components)
    Q, R = np.linalg.qr(raw)
    seg = None
    if segments:
        seg = np.where(V[:, 0] < 70.0, 0, np.where(V[:, 0] < 140.0, 1, 2)).astype(np.int8)
        seg[(V[:, 0] > 150) & (V[:, 1] > 120)] = -1  # a corner no segment covers
    Ks = 2
    Qs, _ = np.linalg.qr(rng.normal(size=(3 * n, Ks)))
    donor = DonorModel(shape_mean=V, shape_basis=Qs.astype(np.float32), shape_std=np.array([3.0, 1.0]),
                       tex_mean=albedo(V), tex_basis=Q.astype(np.float32),
                       tex_std=np.linspace(0.08, 0.02, n_components), F=F, segments=seg,
                       segment_names=("nose", "eyes", "mouth") if segments else ())  # BFM segbin names
    return donor, {"waves": waves, "R_inv": np.linalg.inv(R)}


def write_stage_inputs(root):
    """A bundle on the model grid, a registration folder (model vertices lie on the donor) and
    the donor ``.mat`` under ``root``: the inputs of the transfer (and, after it, uv) stage.

    Returns ``(root, donor, V, F)``.
    """

    from femtools.datasets.bfm2009 import write_bfm2009
    from femtools.model import build_bilinear, save_bundle

    donor, _ = make_donor()
    V, F = model_mesh(donor.shape_mean)
    rng = np.random.default_rng(3)
    T = (V[None, None] + rng.normal(scale=1.5, size=(4, 3) + V.shape)).astype(np.float32)
    save_bundle(root / "bundle", build_bilinear(T, faces=F))
    write_bfm2009(root / "donor.mat", donor)
    write_registration(root / "register", V, bundle=root / "bundle", n_donor=donor.n_vertices)
    return root, donor, V, F


def write_registration(reg, V, *, bundle=None, n_donor=None):
    """A minimal registration output (the step-3 vertices and a registration.json) in ``reg``."""
    import json

    from femtools.registration.artifacts import REGISTRATION_JSON, step_files

    reg.mkdir(parents=True, exist_ok=True)
    np.save(reg / step_files(3)["vertices"], V)
    doc = {"model": {"bundle": str(bundle)} if bundle is not None else {}}
    if n_donor is not None:
        doc["donor"] = {"n_vertices": n_donor}
    (reg / REGISTRATION_JSON).write_text(json.dumps(doc))
    return reg
