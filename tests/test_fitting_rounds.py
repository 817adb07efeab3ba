"""The round solver (femtools.fitting.rounds) on a toy registration whose answer is known, the one
depth association (association.associate_depth) against the two it dispatches to, and the
tracker's rounds (the first round's gate widened, the rigid step first).

The toy: model points ``P`` translated by ``x`` (3,) mm, each paired with the nearest target
within the round's gate; the targets are ``P + SHIFT`` plus far clutter, so the rounds find
``SHIFT`` exactly once the pairs are right.
"""

from dataclasses import dataclass, replace

import numpy as np
import pytest

from femtools.fitting.association import DepthPairs
from femtools.fitting.rounds import Correspondences, RoundsCriteria, solve_rounds
from femtools.solvers.lm import LMOptions, ResidualBlock, levenberg_marquardt, normal_equations

SHIFT = np.array([4.0, -2.0, 1.0])
RNG = np.random.default_rng(7)
P = RNG.uniform(-50.0, 50.0, size=(40, 3))
Q = np.vstack([P + SHIFT, RNG.uniform(200.0, 300.0, size=(10, 3))])


@dataclass(frozen=True)
class _Pairs:
    i: np.ndarray  # model points
    j: np.ndarray  # their targets
    n_candidates: int

    def __len__(self):
        return int(self.i.size)

    @property
    def keys(self):
        return self.i * 1000 + self.j


class _Toy:
    """``associate`` and ``make_problem`` of the toy, recording what the loop asked for."""

    def __init__(self, cost_atol=None):
        self.gates, self.rounds, self.cost_atol = [], [], cost_atol

    def associate(self, x, k, gate):
        self.gates.append(gate)
        self.rounds.append(k)
        d = np.linalg.norm((P + x)[:, None, :] - Q[None], axis=2)
        j = d.argmin(axis=1)
        keep = d[np.arange(len(P)), j] <= gate
        return Correspondences(depth=_Pairs(np.flatnonzero(keep), j[keep], len(P)))

    def problem(self, corr):
        return _ToyProblem(corr.depth, self.cost_atol)


class _ToyProblem:
    def __init__(self, pairs, cost_atol):
        self.pairs = pairs
        if cost_atol is not None:
            self.cost_atol = cost_atol

    def __call__(self, x, jacobian=True):
        i, j = self.pairs.i, self.pairs.j
        if not i.size:
            return normal_equations([], 3)
        r = (P[i] + x - Q[j]).ravel()
        J = np.tile(np.eye(3), (len(i), 1)) if jacobian else None
        return normal_equations([ResidualBlock("depth", r, J)], 3)

    @staticmethod
    def retract(x, dx):
        return x + dx

    def posed(self, x):
        return P[self.pairs.i] + x


LM = LMOptions(max_iter=5, ftol=1e-12, xtol=1e-12, gtol=1e-12)


def test_gate_schedule_settle_rounds_and_the_motion_test():
    toy = _Toy()
    c = RoundsCriteria(max_rounds=10, gates_mm=(15.0, 6.0), final_gate_mm=3.0, motion_tol_mm=1e-9, settle_rounds=1)
    res = solve_rounds(toy.associate, toy.problem, np.zeros(3), lm=LM, criteria=c)
    # round 0 finds the shift; round 2 is the first at the final gate, round 3 the first tested
    assert toy.gates == [15.0, 6.0, 3.0, 3.0] and res.reason == "motion" and res.settled
    assert np.allclose(res.x, SHIFT, atol=1e-9) and res.rounds == 4 and res.n_depth_pairs == (40,) * 4
    toy0 = _Toy()
    res0 = solve_rounds(toy0.associate, toy0.problem, np.zeros(3), lm=LM, criteria=replace(c, settle_rounds=0))
    assert toy0.gates == [15.0, 6.0, 3.0] and res0.rounds == 3
    # out of rounds: the last round's association and problem are the result's
    toy1 = _Toy()
    res1 = solve_rounds(toy1.associate, toy1.problem, np.zeros(3), lm=LM, criteria=replace(c, max_rounds=2))
    assert res1.reason == "rounds" and not res1.settled and res1.rounds == 2 and res1.problem.pairs is \
        res1.correspondences.depth


def test_history_round_starts_and_iterations_add_up():
    toy, runs = _Toy(), []

    def solve(problem, x, options):
        runs.append(levenberg_marquardt(problem, x, retract=problem.retract, options=options))
        return runs[-1]

    res = solve_rounds(toy.associate, toy.problem, np.zeros(3), lm=LM, solve=solve,
                       criteria=RoundsCriteria(max_rounds=3, gates_mm=(15.0,), final_gate_mm=3.0))
    assert len(runs) == res.rounds == 3 and res.iterations == sum(r.iterations for r in runs)
    assert res.energy_history == tuple(h for r in runs for h in r.block_history)
    assert res.round_starts == tuple(np.cumsum([0] + [len(r.block_history) for r in runs[:-1]]))
    assert res.lm is runs[-1]


def test_the_association_test_needs_converged_lm_and_stable_pairs():
    toy = _Toy()
    c = RoundsCriteria(max_rounds=6, final_gate_mm=15.0, association_tol=0.0, settle_rounds=1)
    res = solve_rounds(toy.associate, toy.problem, np.zeros(3), lm=LM, criteria=c)
    assert res.reason == "association" and res.rounds == 2  # the same pairs twice, LM converged
    # an LM that never converges (one step, no tolerance met) never passes it
    toy2 = _Toy()
    res2 = solve_rounds(toy2.associate, toy2.problem, np.zeros(3), lm=replace(LM, max_iter=0), criteria=c)
    assert res2.reason == "rounds" and res2.rounds == 6


def test_too_few_pairs_at_the_first_gate_take_the_widened_gates():
    toy = _Toy()
    x0 = SHIFT + np.array([-5.0, 0.0, 0.0])  # 5 mm off: nothing within 3 mm
    c = RoundsCriteria(max_rounds=1, final_gate_mm=3.0, widen_below=0.5, widened_gates_mm=(15.0, 6.0))
    res = solve_rounds(toy.associate, toy.problem, x0, lm=LM, criteria=c)
    assert toy.gates == [3.0, 15.0, 6.0, 3.0] and toy.rounds == [0, 0, 1, 2]
    assert res.rounds == 3 and np.allclose(res.x, SHIFT, atol=1e-9)
    # given gates of its own, the first round is not widened; nor without widened gates
    for crit in (replace(c, gates_mm=(3.0,)), replace(c, widened_gates_mm=())):
        t = _Toy()
        r = solve_rounds(t.associate, t.problem, x0, lm=LM, criteria=crit)
        assert len(t.gates) == r.rounds and not np.allclose(r.x, SHIFT, atol=1.0)


class _Picks:
    """Contour picks from a script (one per association), a problem pulling ``x`` to 0."""

    def __init__(self, script):
        self.script, self.calls = [np.array(p, np.int64) for p in script], 0

    def associate(self, x, k, gate):
        self.calls += 1
        return Correspondences(contours=self.script[self.calls - 1])

    def problem(self, corr):
        class Prior:
            retract = staticmethod(lambda x, dx: x + dx)

            def __call__(self, x, jacobian=True):
                return normal_equations([ResidualBlock("prior", x - 0.0, np.eye(2) if jacobian else None)], 2)
        return Prior()


def test_repeated_picks_stop_and_the_final_association():
    A, B, C = [1, 2, 3], [1, 5, 3], [4, 5, 6]
    cyc = _Picks([A, B, A, C])
    c = RoundsCriteria(max_rounds=5, stop_on_repeat=True, final_association=True)
    res = solve_rounds(cyc.associate, cyc.problem, np.ones(2), lm=LM, criteria=c)
    # A, B, then A again: the problem LM already solved, or a cycle
    assert res.reason == "repeat" and res.rounds == 2 and cyc.calls == 3 and res.contour_changes == (1, 1)
    assert np.array_equal(res.correspondences.contours, A)
    out = _Picks([A, B, C])
    res = solve_rounds(out.associate, out.problem, np.ones(2), lm=LM, criteria=replace(c, max_rounds=2))
    # out of rounds: picked once more at the result (C), which is the fit's
    assert res.reason == "rounds" and res.rounds == 2 and out.calls == 3 and res.contour_changes == (1, 2)
    assert np.array_equal(res.correspondences.contours, C)
    plain = _Picks([A, B, C])
    res = solve_rounds(plain.associate, plain.problem, np.ones(2), lm=LM, criteria=RoundsCriteria(max_rounds=2))
    assert plain.calls == 2 and np.array_equal(res.correspondences.contours, B) and res.contour_changes == (1,)


def _recording(seen, mu=None):
    """A solve hook recording its options; ``mu``: the damping it reports at the end."""
    def solve(problem, x, options):
        seen.append(options)
        r = levenberg_marquardt(problem, x, retract=problem.retract, options=options)
        return r if mu is None else replace(r, mu=mu)
    return solve


def test_hooks_damping_and_cost_floor():
    toy, seen, calls = _Toy(cost_atol=0.25), [], {"rebase": 0, "first": []}

    def rebase(x):
        calls["rebase"] += 1
        return x

    def first_step(corr, x):
        calls["first"].append(corr)
        return x + np.array([1.0, 0.0, 0.0]), 7

    c = RoundsCriteria(max_rounds=3, final_gate_mm=15.0)
    res = solve_rounds(toy.associate, toy.problem, np.zeros(3), lm=LM, criteria=c, solve=_recording(seen),
                       rebase=rebase, first_step=first_step)
    assert calls["rebase"] == 3 and len(calls["first"]) == 1 and res.iterations >= 7
    # the problem's own cost floor raises the LM's
    assert len(seen) == 3 and all(o.cost_atol == 0.25 for o in seen)
    # each later round starts at the last one's final damping, floored at mu0; or always at mu0
    for mu, carry, want in ((5.0, True, [1e-3, 5.0, 5.0]), (1e-9, True, [1e-3] * 3), (5.0, False, [1e-3] * 3)):
        seen = []
        t = _Toy()
        solve_rounds(t.associate, t.problem, np.zeros(3), lm=replace(LM, mu0=1e-3), criteria=c,
                     solve=_recording(seen, mu), carry_damping=carry)
        assert [o.mu0 for o in seen] == want and all(o.cost_atol == 0.0 for o in seen)


def test_a_non_finite_round_stops_the_rounds():
    toy = _Toy()

    class Broken(_ToyProblem):
        def __call__(self, x, jacobian=True):
            ne = super().__call__(x, jacobian)
            return replace(ne, cost=float("nan"))

    problems = iter([toy.problem, lambda corr: Broken(corr.depth, None)])
    res = solve_rounds(toy.associate, lambda corr: next(problems)(corr), np.zeros(3), lm=LM,
                       criteria=RoundsCriteria(max_rounds=5, final_gate_mm=15.0, final_association=True))
    assert res.reason == "not_finite" and res.rounds == 2 and len(toy.gates) == 2 and not res.settled


def test_motion_measures_and_criteria_checks():
    a = np.zeros((4, 3))
    b = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, -2.0, 0.0]])
    assert RoundsCriteria(max_rounds=1).motion(a, b) == 4.0  # the largest coordinate change
    assert RoundsCriteria(max_rounds=1, motion_percentile=100.0).motion(a, b) == 5.0
    assert RoundsCriteria(max_rounds=1, motion_percentile=50.0).motion(a, b) == 1.5
    assert RoundsCriteria(max_rounds=1).motion(a[:0], b[:0]) == 0.0
    for bad in (dict(max_rounds=0), dict(max_rounds=1, motion_tol_mm=-1.0), dict(max_rounds=1, settle_rounds=-1),
                dict(max_rounds=1, motion_percentile=101.0)):
        with pytest.raises(ValueError):
            RoundsCriteria(**bad)


def test_depth_pair_keys():
    vertex = DepthPairs(vertex=np.array([[5], [9]]), bary=np.ones((2, 1)), q=np.zeros((2, 3)), n=np.zeros((2, 3)),
                        pixel=np.array([100, 101]), n_candidates=2)
    pixel = replace(vertex, vertex=np.array([[5, 6, 7], [9, 1, 2]]), bary=np.full((2, 3), 1 / 3))
    assert vertex.keys.tolist() == [5, 9] and pixel.keys.tolist() == [100, 101]


# ------------------------------------------------------------------------- on a synth-frames frame
@pytest.fixture(scope="module")
def scene(small_build, small_frames):
    from femtools.fitting.build import load_fit_build
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    seq = read_synth_frames(small_frames).sequences[0]
    return dict(build=load_fit_build(small_build), frames=list(seq.frames()), truth=seq.truth())


def test_associate_depth_dispatches_to_the_pixel_and_the_vertex_association(scene):
    from femtools.fitting.association import DepthMap, associate, associate_depth, associate_pixels
    from femtools.fitting.energies import FitTermsOptions
    from femtools.geometry.camera import Pose
    from femtools.geometry.raycast import Renderer
    from femtools.geometry.surface import vertex_normals

    full, fr, tr = scene["build"].full, scene["frames"][0], scene["truth"]
    m = full.model
    V = m.synthesize(tr["alpha"][0], tr["beta"][0])
    R, t = tr["R"][0], tr["t"][0]
    dmap = DepthMap.from_frame(fr)
    ren = Renderer(dmap.camera, m.faces)
    pose_d = dmap.color_to_depth.compose(Pose(R, t))
    terms = FitTermsOptions()
    rej = dict(max_normal_angle_deg=terms.depth_max_normal_angle_deg, normals=terms.depth_normals)
    for gate in (3.0, 0.5):
        px = associate_depth(dmap, ren, m, V, R, t, terms, gate)
        ref = associate_pixels(dmap, ren.cast(V, pose_d), m.faces, V @ R.T + t, max_distance_mm=gate, **rej)
        assert px.vertex.shape[1] == 3 and np.array_equal(px.pixel, ref.pixel) and np.array_equal(px.q, ref.q)
        vx = associate_depth(dmap, ren, m, V, R, t, replace(terms, depth_association="vertex"), gate)
        vis = np.flatnonzero(ren.visible_vertices(V, pose_d, front_facing=True))
        ref = associate(dmap, vis, V[vis] @ R.T + t, vertex_normals(V, m.faces)[vis] @ R.T, max_distance_mm=gate,
                        lookup=terms.depth_lookup, **rej)
        assert vx.vertex.shape[1] == 1 and np.array_equal(vx.vertex, ref.vertex) and np.array_equal(vx.n, ref.n)
        P = np.einsum("jc,jcd->jd", px.bary, (V @ R.T + t)[px.vertex])
        assert len(px) > 100 and np.abs(np.einsum("ij,ij->i", px.n, P - px.q)).max() <= gate
    assert len(associate_depth(dmap, ren, m, V, R, t, terms, 0.5)) < len(associate_depth(dmap, ren, m, V, R, t,
                                                                                         terms, 3.0))


def test_the_tracker_widens_a_first_gate_too_few_pairs_pass(scene):
    """A start 12 mm behind its frame: the first round's 3 mm gate keeps too few pairs, the rounds take
    the re-initialisation gates and find the face; the rigid step runs once, first."""
    from femtools.tracking.identity import Identity
    from femtools.tracking.options import TrackOptions
    from femtools.tracking.rig import FrameData
    from femtools.tracking.tracker import FrameFit, Tracker

    tr, fr = scene["truth"], scene["frames"][1]
    ident = Identity(alpha=tr["alpha"][0], albedo_coeffs=tr["albedo_coeffs"][0], method="truth", frames=(),
                     R=(), t=(), beta=(), sh=())
    o = TrackOptions()
    tracker = Tracker(scene["build"], o, identity=ident)
    gates, rigid = [], []
    assoc, problem = tracker._associate, tracker._problem
    tracker._associate = lambda fd, R, t, beta, gate, normals=None: gates.append(gate) or assoc(fd, R, t, beta, gate,
                                                                                             normals)
    tracker._problem = lambda *a, **kw: rigid.append(kw.get("beta_fixed") is not None) or problem(*a, **kw)
    from femtools.fitting.init import inner_landmarks

    L = inner_landmarks(fr)
    ok = np.isfinite(L).all(axis=1)
    timings = dict.fromkeys(("associate", "rigid", "solve", "lighting", "color"), 0.0)
    start = (tr["R"][1], tr["t"][1] + np.array([0.0, 0.0, 12.0]), tr["beta"][1])
    fit = tracker._fit(FrameData.from_frame(fr, edge_jump_mm=o.terms.edge_jump_mm), L, ok, None, 1, (), timings,
                       start=start)
    assert isinstance(fit, FrameFit)
    reinit = list(o.terms.reinit_distance_mm)
    assert gates == [o.terms.depth_max_distance_mm] + reinit + [o.terms.depth_max_distance_mm]
    # the rigid problem first (once), then one joint problem per round and the final one
    assert rigid[0] and not any(rigid[1:]) and len(rigid) == 1 + len(reinit) + 1 + 1
    assert np.linalg.norm(fit.t - tr["t"][1]) < 2.0 and fit.depth_fraction > o.lost.min_depth_fraction
    assert timings["rigid"] > 0 and fit.n_pairs > 0
