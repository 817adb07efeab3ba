"""Registration steps 1 (landmarks, eq. 4) and 2 (dense parametric fit) with known truth."""

import numpy as np
import pytest

from femtools.errors import InputError, OptionsError
from femtools.geometry.masks import eligible_vertices
from femtools.geometry.stats import distance_stats
from femtools.geometry.surface import SurfaceQuery
from femtools.registration import (
    DenseFitOptions,
    LandmarkFitOptions,
    StepResult,
    fit_dense,
    fit_landmarks,
)
from femtools.solvers.rigid import RigidTransform


def _rotation(deg, axis):
    from femtools.registration.dense import _rotation_from_vector

    axis = np.asarray(axis, dtype=np.float64)
    return _rotation_from_vector(np.deg2rad(deg) * axis / np.linalg.norm(axis))


TRUE = RigidTransform(_rotation(12.0, [0.3, 1.0, 0.2]), np.array([4.0, -7.0, 11.0]))


@pytest.fixture(scope="module")
def case(small_registration_case):
    return small_registration_case


@pytest.fixture(scope="module")
def truth(case):
    """A target made from the model itself: identity 3 at mean expression, moved by ``TRUE``."""
    m = case.model
    alpha = m.U_id[3]
    X = m.synthesize(alpha, m.mu_beta)
    return alpha, X, TRUE.apply(X)


@pytest.fixture(scope="module")
def donor_query(case):
    return SurfaceQuery(case.donor.shape_mean, case.donor.F, name="BFM/01_MorphableModel.mat")


@pytest.fixture(scope="module")
def step1_donor(case, donor_query):
    P = case.donor.shape_mean[case.donor_landmarks]
    return fit_landmarks(case.model, case.model_landmarks, P, query=donor_query)


def test_distance_stats():
    s = distance_stats(np.array([1.0, 2.0, 3.0, np.nan]))
    assert s["n"] == 3 and s["mean"] == 2.0 and s["median"] == 2.0 and s["max"] == 3.0
    assert s["rms"] == pytest.approx(np.sqrt(14 / 3))
    assert np.isnan(distance_stats(np.array([]))["mean"])


def test_step1_recovers_pose_and_identity(case, truth):
    alpha, X, target = truth
    m = case.model
    # Many landmarks, no prior: the exact target is reproducible, so the fit must find it.
    idx = np.unique(np.r_[case.model_landmarks, np.arange(0, m.n_vertices, 37)])
    r = fit_landmarks(m, idx, target[idx], LandmarkFitOptions(lambda_id=0.0, tol=1e-14, max_iter=500))
    assert isinstance(r, StepResult) and r.name == "landmarks"
    np.testing.assert_allclose(r.R, TRUE.R, atol=1e-6)
    np.testing.assert_allclose(r.t, TRUE.t, atol=1e-3)
    assert r.s == 1.0
    np.testing.assert_allclose(r.alpha, alpha, atol=1e-3 * np.abs(alpha).max())
    assert np.abs(r.V - target).max() < 1e-3
    assert r.V.shape == (m.n_vertices, 3) and not r.V.flags.writeable
    np.testing.assert_array_equal(np.isfinite(r.per_vertex_distance_mm), np.isin(np.arange(m.n_vertices), idx))


def test_step1_26_landmarks_energy_falls(case, truth):
    alpha, X, target = truth
    idx = case.model_landmarks
    r = fit_landmarks(case.model, idx, target[idx])
    e = np.array(r.energy_history)
    assert r.converged and r.iterations == len(e)
    assert (np.diff(e) <= 1e-9 * e[0]).all()  # block-coordinate descent never goes up
    # 26 points, 20 weights with a prior: the pose is still close to the truth.
    angle = np.degrees(np.arccos(np.clip((np.trace(r.R.T @ TRUE.R) - 1) / 2, -1, 1)))
    assert angle < 0.5
    assert r.stats["landmark_rms"] < 0.5 and r.stats["n_landmarks"] == 26


def test_step1_on_donor_reports_surface_distance(case, step1_donor):
    r = step1_donor
    d = r.per_vertex_distance_mm
    assert d.shape == (case.model.n_vertices,) and np.isfinite(d).all()
    assert r.stats["median"] < 3.0  # a rough fit, good enough to start step 2
    for key in ("mean", "median", "p95", "max", "rms", "landmark_rms", "seconds"):
        assert key in r.stats


def test_step1_units(case, truth):
    alpha, X, target = truth
    idx = case.model_landmarks
    in_metres = target[idx] * 0.001
    with pytest.raises(InputError, match="landmarks26_donor.json.*other units"):
        fit_landmarks(case.model, idx, in_metres, donor_name="landmarks26_donor.json")
    r = fit_landmarks(case.model, idx, in_metres, LandmarkFitOptions(scale=True))
    # S is linear in alpha (no mean shape), so s trades off against the size of alpha and only the
    # prior pins it: the units come out right, the exact factor need not.
    assert r.s == pytest.approx(0.001, rel=0.05)
    # The prior weight is in model mm^2 whatever the donor units: same fit as in mm.
    r_mm = fit_landmarks(case.model, idx, target[idx], LandmarkFitOptions(scale=True))
    np.testing.assert_allclose(r.alpha, r_mm.alpha, rtol=1e-6, atol=1e-9)
    assert r.energy_history[-1] == pytest.approx(r_mm.energy_history[-1], rel=1e-6)
    assert r.stats["landmark_rms"] < 1e-3  # 1 mm, in metres


def test_step1_bad_landmarks(case, truth):
    idx = case.model_landmarks.copy()
    target = truth[2][idx]
    bad = idx.copy()
    bad[4] = case.model.n_vertices
    with pytest.raises(InputError, match=r"landmarks26_model.json.*outside.*entry 4"):
        fit_landmarks(case.model, bad, target, model_name="landmarks26_model.json")
    with pytest.raises(InputError, match=r"donor.json.*25 donor landmarks but 26"):
        fit_landmarks(case.model, idx, target[:-1], donor_name="donor.json")
    with pytest.raises(InputError, match="at least 3"):
        fit_landmarks(case.model, idx[:2], target[:2])
    with pytest.raises(InputError, match="collinear"):
        fit_landmarks(case.model, idx, target * [1.0, 0.0, 0.0])
    with pytest.raises(OptionsError):
        LandmarkFitOptions(lambda_id=-1.0)


def test_eligible_vertices_drop_boundary(case):
    from femtools.geometry.topology import mesh_stats

    F = case.model.faces
    loops = mesh_stats(case.model.synthesize(case.model.mu_alpha, case.model.mu_beta), F).boundary_loops
    boundary = np.unique(np.concatenate([np.asarray(l) for l in loops]))
    assert len(loops) >= 2  # outer rim plus holes
    e0 = eligible_vertices(F, case.model.n_vertices, boundary_rings=0)
    e1 = eligible_vertices(F, case.model.n_vertices, boundary_rings=1)
    assert not np.isin(boundary, e0).any()
    assert set(e1) < set(e0) and len(e0) + len(boundary) <= case.model.n_vertices
    assert len(eligible_vertices(F, case.model.n_vertices, stride=3)) == len(e1[::3])


@pytest.mark.parametrize("point_to_plane", [True, False])
def test_step2_remeshed_truth(case, truth, point_to_plane):
    """Donor = the target surface subdivided (new topology, same surface): step 2 closes the gap."""
    import igl

    alpha, X, target = truth
    Vd, Fd = igl.upsample(np.ascontiguousarray(target), np.ascontiguousarray(case.model.faces), 1)
    q = SurfaceQuery(Vd, Fd, name="remeshed")
    idx = case.model_landmarks
    r1 = fit_landmarks(case.model, idx, target[idx], LandmarkFitOptions(lambda_id=10.0), query=q)
    r2 = fit_dense(case.model, q, r1, DenseFitOptions(point_to_plane=point_to_plane, lambda_id=0.01,
                                                       max_iter=40))
    cand = eligible_vertices(case.model.faces, case.model.n_vertices)
    assert r2.stats["mean"] < 0.5 * r1.stats["mean"]
    assert r2.stats["eligible_mean"] < 0.03  # mm, on the face away from the rims
    np.testing.assert_allclose(r2.R, TRUE.R, atol=1e-3)
    # Surface distance does not pin the tangential slide; point-to-point slides more slowly back.
    assert np.abs(r2.V[cand] - target[cand]).mean() < (0.05 if point_to_plane else 0.1)
    assert r2.name == "dense" and r2.iterations == len(r2.energy_history)


def test_step2_on_donor_lowers_distance(case, donor_query, step1_donor):
    r2 = fit_dense(case.model, donor_query, step1_donor)
    assert r2.converged
    assert r2.stats["mean"] < step1_donor.stats["mean"]
    assert r2.stats["median"] < 0.5 * step1_donor.stats["median"]
    assert r2.stats["n_pairs"] >= 0.9 * r2.stats["n_candidates"]
    np.testing.assert_allclose(r2.beta, case.model.mu_beta)  # expression fixed by default
    assert r2.s == step1_donor.s


def test_step2_free_expression(case, truth):
    m = case.model
    alpha = truth[0]
    target = TRUE.apply(m.synthesize(alpha, m.U_exp[4]))
    q = SurfaceQuery(target, m.faces, name="smile")
    idx = case.model_landmarks
    r1 = fit_landmarks(m, idx, target[idx], query=q)
    opts = dict(lambda_id=0.01, lambda_exp=0.01)
    fixed = fit_dense(m, q, r1, DenseFitOptions(**opts))
    free = fit_dense(m, q, r1, DenseFitOptions(free_expression=True, **opts))
    assert free.stats["mean"] < 0.5 * fixed.stats["mean"]
    assert not np.allclose(free.beta, m.mu_beta)


def test_step2_empty_overlap(case, donor_query, step1_donor):
    far = StepResult(V=step1_donor.V + 200.0, R=step1_donor.R, t=step1_donor.t + 200.0, s=1.0,
                     alpha=step1_donor.alpha, beta=step1_donor.beta)
    with pytest.raises(InputError, match=r"01_MorphableModel.mat.*empty overlap after rejection"):
        fit_dense(case.model, donor_query, far, DenseFitOptions(schedule_factor=0.01))
    with pytest.raises(InputError, match="parametric start"):
        fit_dense(case.model, donor_query, StepResult(V=step1_donor.V))
    with pytest.raises(OptionsError):
        DenseFitOptions(schedule_shrink=1.5)
