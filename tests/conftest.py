"""Shared tiny fixtures (a few vertices each; seeded generators only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ICT_NPZ = Path(__file__).resolve().parents[1].parent / "shared/data/ict_facekit/ict_face_light.npz"


def quad_grid(nx: int = 4, ny: int = 3, size: float = 200.0):
    """A flat ``nx x ny`` grid of CCW quads (normals +z) with per-corner uv, head-sized (mm)."""
    xs, ys = np.meshgrid(np.linspace(0, size, nx + 1), np.linspace(0, size * 0.8, ny + 1))
    V = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    idx = np.arange(V.shape[0]).reshape(ny + 1, nx + 1)
    Q = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], axis=-1).reshape(-1, 4)
    uv = V[:, :2] / size
    return V, Q.astype(np.int64), uv, Q.copy()


@pytest.fixture
def grid():
    """``(V (20, 3) mm, quads (12, 4), uv (20, 2), quads_uv (12, 4))``."""
    return quad_grid()


@pytest.fixture
def fw_tensor(grid):
    """A ``(3, 4, 20, 3) float32`` FaceWarehouse-like tensor (mm) on :func:`grid`, seeded."""
    V = grid[0]
    rng = np.random.default_rng(0)
    T = V[None, None] + rng.normal(scale=2.0, size=(3, 4) + V.shape)
    return T.astype(np.float32)


@pytest.fixture
def donor():
    """A tiny :class:`~femtools.datasets.bfm.DonorModel` (6 vertices, 4 shape / 3 tex modes)."""
    from femtools.datasets.bfm import DonorModel

    rng = np.random.default_rng(1)
    n = 6
    V = rng.uniform(-80, 80, size=(n, 3))
    Qs, _ = np.linalg.qr(rng.normal(size=(3 * n, 4)))
    Qt, _ = np.linalg.qr(rng.normal(size=(3 * n, 3)))
    # wound outward (mean normal towards +z), as the readers return every donor
    F = np.array([[0, 2, 1], [0, 3, 2], [3, 5, 4], [1, 2, 4]])
    return DonorModel(
        shape_mean=V,
        shape_basis=Qs.astype(np.float32),
        shape_std=np.array([20.0, 10.0, 5.0, 1.0]),
        tex_mean=rng.uniform(0.2, 0.8, size=(n, 3)),
        tex_basis=Qt.astype(np.float32),
        tex_std=np.array([0.1, 0.05, 0.01]),
        F=F,
        segments=np.array([0, 0, 1, 2, 3, -1], dtype=np.int8),
        segment_names=("nose", "eyes", "mouth", "rest"),
    )


@pytest.fixture(scope="session")
def small_synth(tmp_path_factory):
    """The ``small`` synthetic preset (20 x 10) written once per session: its root path."""
    from femtools.synth import preset_options, synthesize

    out = tmp_path_factory.mktemp("small_synth") / "synthetic"
    synthesize(out, preset_options("small"))
    return out


@pytest.fixture(scope="session")
def small_registration_case():
    """A ``small``-preset bilinear model and its synthetic donor, built in memory once (~1 s).

    Returns a namespace with ``model`` (BilinearModel, 20 x 10 dims, ~3K vertices),
    ``model_landmarks (26,) int64``, ``donor`` (DonorModel, ~8K vertices, an identity left out
    of training) and ``donor_landmarks (26,) int64`` (vertex indices on the donor).
    """
    from types import SimpleNamespace

    from femtools.model import BuildOptions, build_bilinear
    from femtools.synth import preset_options
    from femtools.synth.stage import build_donor, generate_tensor

    options = preset_options("small")
    template, _, tensor = generate_tensor(options)
    model = build_bilinear(tensor, BuildOptions(), faces=template.triangles())
    mesh, _, donor = build_donor(options)
    return SimpleNamespace(model=model, model_landmarks=np.asarray(template.landmarks, np.int64),
                           donor=donor, donor_landmarks=np.asarray(mesh.landmarks, np.int64))


@pytest.fixture
def no_dlib(monkeypatch):
    """The optional detector extra made absent: importing dlib fails, the cached predictor is dropped."""
    import builtins

    from femtools.rgbd import detect

    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "dlib":
            raise ImportError("No module named 'dlib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    monkeypatch.setattr(detect, "_DEFAULT", None)


@pytest.fixture(scope="session")
def small_build(tmp_path_factory):
    """A whole ``femtools build`` of the ``small`` preset (pyramid levels 2000, 1000, 500), made
    once per session for the fitting, tracking and batch tests: its folder."""
    from femtools.pipeline import PipelineOptions, run_pipeline

    out = tmp_path_factory.mktemp("small_build") / "build"
    run_pipeline(out, PipelineOptions(preset="small"))
    return out


@pytest.fixture(scope="session")
def small_frames(small_build, tmp_path_factory):
    """``femtools synth-frames --preset small`` of :func:`small_build` (one sequence, 4 frames at
    160x120, with truth): its output folder."""
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage

    out = tmp_path_factory.mktemp("small_frames") / "frames"
    synth_frames_stage(small_build, out, preset_options("small", qa=False))
    return out


@pytest.fixture(scope="session")
def browser():
    """Debian's Chromium through Playwright (headless, WebGL on SwiftShader): tests/browser_util.py.
    Skips with the reason when Chromium or Playwright is missing."""
    from tests import browser_util

    reason = browser_util.browser_missing()
    if reason:
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = browser_util.launch(p)
        yield b
        b.close()
