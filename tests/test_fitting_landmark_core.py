"""FrameProblem's ``landmark_core`` (issue 20): the landmarks' rows given from outside the model.

A "level" is made in memory as a pyramid level is (a subset of the model's vertices, their rows of
its core), with the landmark vertices left out of it, so that only ``landmark_core`` (the full
model's rows) can place them: its landmark residuals must then be the full model's, exactly; and
on the full model itself ``landmark_core`` of its own landmarks must change nothing.
"""

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.fitting.energies import FitTermsOptions, FrameProblem, landmark_core
from femtools.fitting.params import pack
from femtools.geometry.camera import Camera

CAM = Camera.kinect_v1().scaled(0.25)


@pytest.fixture(scope="module")
def case(small_registration_case):
    from scipy.spatial.transform import Rotation

    m = small_registration_case.model
    rng = np.random.default_rng(3)
    a = m.mu_alpha + 0.5 * m.sigma_alpha * rng.normal(size=m.id_dims)
    b = m.mu_beta + 0.5 * m.sigma_beta * rng.normal(size=m.exp_dims)
    R = Rotation.from_euler("xyz", [5.0, 15.0, 0.0], degrees=True).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    V = m.synthesize(a, b)
    t = np.array([0.0, 0.0, 700.0]) - R @ V.mean(axis=0)
    lv = rng.choice(m.n_vertices, 49, replace=False)
    L = CAM.project(V[lv] @ R.T + t) + rng.normal(0, 0.5, (49, 2))
    keep = np.setdiff1d(np.arange(m.n_vertices), lv)[::2]
    return dict(model=m, x=pack(R, t, a, b), lv=lv, L=L, keep=keep)


def _level(m, keep):
    """A model of the vertices ``keep`` (their core rows), as a pyramid level holds them."""
    from dataclasses import replace

    core = m.core.reshape(m.id_dims, m.exp_dims, -1, 3)[:, :, keep].reshape(m.id_dims, m.exp_dims, -1)
    return replace(m, core=np.ascontiguousarray(core), faces=np.zeros((0, 3), np.int64))


def test_own_rows_change_nothing(case):
    m, terms = case["model"], FitTermsOptions()
    plain = FrameProblem(m, CAM, case["lv"], case["L"], None, terms)
    given = FrameProblem(m, CAM, case["lv"], case["L"], None, terms, landmark_core=landmark_core(m, case["lv"]))
    (b0,), (b1,) = plain.blocks(case["x"])[:1], given.blocks(case["x"])[:1]
    np.testing.assert_allclose(b1.r, b0.r, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(b1.J, b0.J, rtol=1e-7, atol=1e-7)


def test_a_level_without_the_landmark_vertices_gets_the_full_models_landmarks(case):
    m, terms = case["model"], FitTermsOptions()
    lvl = _level(m, case["keep"])
    assert lvl.n_vertices == case["keep"].size
    full = FrameProblem(m, CAM, case["lv"], case["L"], None, terms).blocks(case["x"])[0]
    # the level's own "landmark vertices" would be others; any valid index stands for them here
    stand_in = np.zeros(49, np.int64)
    on_level = FrameProblem(lvl, CAM, stand_in, case["L"], None, terms,
                            landmark_core=landmark_core(m, case["lv"])).blocks(case["x"])[0]
    np.testing.assert_allclose(on_level.r, full.r, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(on_level.J, full.J, rtol=1e-7, atol=1e-7)
    snapped = FrameProblem(lvl, CAM, stand_in, case["L"], None, terms).blocks(case["x"])[0]
    assert np.abs(snapped.r - full.r).max() > 1.0  # without it, the stand-in vertices are elsewhere


def test_landmark_core_of_the_wrong_shape_is_refused(case):
    m = case["model"]
    with pytest.raises(InputError, match="landmark_core"):
        FrameProblem(m, CAM, case["lv"], case["L"], None, FitTermsOptions(),
                     landmark_core=landmark_core(m, case["lv"][:10]))


def test_smooth_albedo_correction_recovers_a_smooth_albedo_factor(small_registration_case):
    """Photometric ``albedo_smooth_mm`` (issue 20): rendered with the albedo times a smooth field, the
    correction of the plain albedo at the true geometry moves it towards the rendered one."""
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    from femtools.fitting.photometric import smooth_albedo_correction
    from femtools.geometry import sh
    from femtools.geometry.camera import Pose
    from femtools.geometry.raycast import Renderer

    m = small_registration_case.model
    cam = Camera.kinect_v1()
    V = m.synthesize(m.mu_alpha, m.mu_beta)
    R = Rotation.from_euler("y", 10.0, degrees=True).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    t = np.array([0.0, 0.0, 600.0]) - R @ V.mean(axis=0)
    A0 = np.tile([0.6, 0.45, 0.4], (m.n_vertices, 1))
    span = np.ptp(V[:, 0])
    factor = 1.0 + 0.25 * np.sin(2 * np.pi * V[:, 0] / span)[:, None]  # one period across the face
    light = sh.ambient_directional(0.6, (0, 0, -1), 0.5, 2)
    img = Renderer(cam, m.faces).render(V, Pose(R, t), albedo=A0 * factor, coeffs=light, background=0.0).color
    frame = SimpleNamespace(rgb=np.clip(img, 0, 1), color_camera=cam)  # what the correction reads of a Frame
    level = SimpleNamespace(model=m, face_region=np.ones(m.n_vertices, bool))
    start = SimpleNamespace(R=R, t=t, alpha=m.mu_alpha, beta=m.mu_beta)
    A1 = smooth_albedo_correction(level, frame, start, A0, light, 0.05 * span)
    seen = Renderer(cam, m.faces).visible_vertices(V, Pose(R, t))
    before = np.abs(A0 - A0 * factor)[seen].mean()
    after = np.abs(A1 - A0 * factor)[seen].mean()
    assert after < 0.5 * before
