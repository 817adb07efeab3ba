"""Synthetic template, identities and expressions: counts, topology, localisation, bilinearity."""

import numpy as np
import pytest

from femtools.synth.expressions import EXPRESSION_NAMES, ExpressionRig
from femtools.synth.head import face_surface
from femtools.synth.identity import N_IDENTITY_PARAMS, identity_surface, sample_identities
from femtools.synth.semantics import LANDMARKS
from femtools.synth.template import build_template


@pytest.fixture(scope="module")
def small_template():
    return build_template(3000)


@pytest.fixture(scope="module")
def posed(small_template):
    Z = sample_identities(np.random.default_rng(7), 6)
    V0 = np.stack([identity_surface(small_template.theta, small_template.phi, z) for z in Z])
    gains = np.exp(0.2 * np.random.default_rng(8).standard_normal((6, 4)))
    return V0, ExpressionRig(small_template).apply(V0, gains=gains)


def test_default_template_counts_and_topology():
    import igl

    T = build_template()
    assert 11_000 <= T.n_vertices <= 12_000  # FaceWarehouse has 11,510
    assert T.quads.shape[1] == 4 and T.uv.shape == (T.n_vertices, 2)
    assert np.all((T.uv >= 0) & (T.uv <= 1))
    F = T.triangles()
    assert np.array_equal(np.unique(F), np.arange(T.n_vertices))  # no orphans
    loops = igl.boundary_loop_all(F)
    assert len(loops) == 4  # outer rim + 2 eyes + mouth
    assert igl.is_edge_manifold(F)[0]
    V = face_surface(T.theta, T.phi)
    size = V.max(0) - V.min(0)
    assert 150 <= size[0] <= 190  # width incl. ears, mm
    assert 220 <= size[1] <= 270  # chin/neck to forehead, mm
    # the three hole loops sit where the eyes and the mouth are
    centres = sorted(V[l].mean(0)[1] for l in loops if len(l) < 0.3 * sum(map(len, loops)))
    assert len(centres) == 3 and centres[0] < -40 and centres[1] > -10


def test_template_is_deterministic_and_outward(small_template):
    again = build_template(3000)
    assert np.array_equal(small_template.quads, again.quads)
    assert np.array_equal(small_template.theta, again.theta)
    V = face_surface(small_template.theta, small_template.phi)
    F = small_template.triangles()
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    c = V[F].mean(1)
    face = (np.abs(c[:, 0]) < 40) & (c[:, 1] > -90) & (c[:, 1] < 40)
    assert n[face].sum(0)[2] > 0.8 * np.linalg.norm(n[face].sum(0))
    # outward everywhere: normals point away from the head centre
    assert np.mean(np.sum(n * (c - np.array([0, -30, -10])), axis=1) > 0) > 0.97


def test_identities_seeded_and_varied(small_template):
    a = sample_identities(np.random.default_rng(1), 4)
    b = sample_identities(np.random.default_rng(1), 4)
    c = sample_identities(np.random.default_rng(2), 4)
    assert a.shape == (4, N_IDENTITY_PARAMS) and np.array_equal(a, b) and not np.allclose(a, c)
    V = [identity_surface(small_template.theta, small_template.phi, z) for z in a]
    d = np.linalg.norm(V[0] - V[1], axis=1)
    assert 0.5 < d.mean() < 15.0  # different people, same species


def test_expression_count_and_neutral(posed):
    V0, T = posed
    assert len(EXPRESSION_NAMES) == 47 and EXPRESSION_NAMES[0] == "neutral"
    assert T.shape[:2] == (6, 47) and T.dtype == np.float32
    np.testing.assert_allclose(T[:, 0], V0, atol=1e-4)
    moved = np.abs(T - T[:, :1]).max(axis=(0, 2, 3))
    assert np.all(moved[1:] > 1.0), [EXPRESSION_NAMES[i] for i in np.where(moved[1:] <= 1.0)[0] + 1]


def test_expressions_are_localised(small_template, posed):
    V0, T = posed
    C = small_template.canonical
    lm = {name: i for i, (name, *_r) in enumerate(LANDMARKS)}
    e = EXPRESSION_NAMES.index("eye_blink_L")
    d = np.linalg.norm(T[:, e] - V0, axis=2)  # (I, n)
    upper_lid = small_template.landmarks[lm["left_eye_upper"]]
    chin = (np.abs(C[:, 0]) < 15) & (C[:, 1] < -90) & (C[:, 2] > 30)
    assert np.all(d[:, upper_lid] > 2.0)
    assert d[:, chin].max() < 1e-3
    right_eye = small_template.landmarks[lm["right_eye_upper"]]
    assert d[:, right_eye].max() < 1e-3  # the other eye stays open
    # the blink closes the opening: upper lid meets the lower lid
    low = small_template.landmarks[lm["left_eye_lower"]]
    gap = T[:, e, upper_lid, 1] - T[:, e, low, 1]
    open_gap = V0[:, upper_lid, 1] - V0[:, low, 1]
    assert np.all(open_gap > 4.0) and np.all(np.abs(gap) < 0.25 * open_gap)
    j = EXPRESSION_NAMES.index("jaw_open")
    dj = np.linalg.norm(T[:, j] - V0, axis=2)
    forehead = (C[:, 1] > 40) & (C[:, 2] > 30)
    assert dj[:, chin].min() > 6.0 and dj[:, forehead].max() < 0.05
    upper = small_template.landmarks[lm["upper_lip_inner"]]
    lower = small_template.landmarks[lm["lower_lip_inner"]]
    assert np.all(dj[:, lower] > 8.0) and np.all(dj[:, upper] < 1.0)


def test_tensor_is_not_additive(posed):
    """Offsets differ per identity: the best additive fit N_i + D_e leaves a real residual."""
    _V0, T = posed
    T = T.astype(np.float64)
    additive = T.mean(1, keepdims=True) + T.mean(0, keepdims=True) - T.mean((0, 1), keepdims=True)
    resid = np.sqrt(np.mean(np.sum((T - additive) ** 2, axis=-1)))
    offsets = T - T[:, :1]
    scale = np.sqrt(np.mean(np.sum(offsets**2, axis=-1)))
    assert resid > 0.1 * scale, (resid, scale)
    # and the offset field of one expression varies across identities
    j = EXPRESSION_NAMES.index("jaw_open")
    spread = np.linalg.norm(offsets[:, j] - offsets[:, j].mean(0), axis=-1).max()
    assert spread > 1.0


def test_expressions_do_not_mutate_inputs(small_template):
    Z = sample_identities(np.random.default_rng(3), 2)
    V0 = np.stack([identity_surface(small_template.theta, small_template.phi, z) for z in Z])
    before = V0.copy()
    ExpressionRig(small_template).apply(V0, range(5))
    assert np.array_equal(before, V0)


def test_no_expression_is_a_combination_of_others():
    """Every expression adds a direction: the expression mode of the tensor has full rank."""
    from femtools.synth import preset_options
    from femtools.synth.stage import generate_tensor

    T = generate_tensor(preset_options("small", n_identities=3, n_expressions=47))[2]
    X = T.transpose(1, 0, 2, 3).reshape(47, -1).astype(np.float64)
    s = np.linalg.svd(X, compute_uv=False)
    assert s[-1] / s[0] > 1e-7, s[-3:] / s[0]
