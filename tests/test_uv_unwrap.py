"""UV unwrapping of a disc: bijective (no flips, no overlaps), distortion measured, non-discs refused."""

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.uv.quality import boundary_self_intersections, jacobian_singular_values, signed_uv_areas
from femtools.uv.solvers import UV_PAD
from femtools.uv.unwrap import unwrap_disc
from tests import transfer_fixtures as tf


def cap(nx=20, ny=16, R=90.0):
    """A curved disc: a grid lifted onto a sphere cap (non-developable, so LSCM is not exact)."""
    xs, ys = np.meshgrid(np.linspace(-60, 60, nx + 1), np.linspace(-50, 50, ny + 1))
    z = np.sqrt(R**2 - xs**2 - ys**2)
    return np.stack([xs.ravel(), ys.ravel(), z.ravel()], 1), tf.grid_faces(nx, ny)


def covering_count(uv, F, P):
    """For each point, the number of UV triangles strictly containing it (brute force)."""
    a, b, c = uv[F[:, 0]], uv[F[:, 1]], uv[F[:, 2]]

    def cross(o, p, q):
        return (p[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1]) - (p[..., 1] - o[..., 1]) * (q[..., 0] - o[..., 0])

    Pq = P[:, None]
    s1, s2, s3 = cross(a, b, Pq), cross(b, c, Pq), cross(c, a, Pq)
    return ((s1 > 1e-12) & (s2 > 1e-12) & (s3 > 1e-12)).sum(1)


@pytest.mark.parametrize("method", ["lscm", "xatlas"])
def test_disc_layout_is_bijective(method):
    V, F = cap()
    r = unwrap_disc(V, F, method=method)
    assert r.method == method and r.bijective
    assert (signed_uv_areas(r.uv, r.faces) > 0).all()
    assert r.uv.min() >= UV_PAD - 1e-9 and r.uv.max() <= 1 - UV_PAD + 1e-9
    assert (r.vertex_map[r.faces] == F).all()  # split or not, faces still name the original vertices
    # no overlaps: random points inside the layout are covered by exactly one triangle
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 1, size=(3000, 2))
    counts = covering_count(r.uv, r.faces, P)
    assert counts.max() == 1 and (counts == 1).sum() > 300
    if method == "lscm":
        assert len(r.uv) == len(V) and not r.splits_vertices and r.n_charts == 1
        # near-conformal on a gently curved cap
        assert r.distortion["conformal"]["median"] < 1.05
        assert r.distortion["conformal"]["max"] < 1.5


def test_lscm_upright_orientation():
    V, F = cap()
    r = unwrap_disc(V, F)
    # +x maps to +u and +y to +v (frontal view preserved up to a similarity)
    assert np.corrcoef(V[:, 0], r.uv[:, 0])[0, 1] > 0.99
    assert np.corrcoef(V[:, 1], r.uv[:, 1])[0, 1] > 0.99


def test_input_not_mutated():
    V, F = cap(6, 5)
    V0, F0 = V.copy(), F.copy()
    unwrap_disc(V, F)
    assert (V == V0).all() and (F == F0).all()


def test_boundary_crossing_detected():
    """A spiral strip: every triangle positive, yet it winds over itself; the certificate catches it."""
    k = 120
    th = np.linspace(0, 2.6 * np.pi, k)
    r_in, r_out = 1.0 + 0.05 * th, 1.6 + 0.05 * th
    uv = np.concatenate([np.stack([r_in * np.cos(th), r_in * np.sin(th)], 1),
                         np.stack([r_out * np.cos(th), r_out * np.sin(th)], 1)])
    F = np.array([f for i in range(k - 1) for f in ([i, k + i, i + 1], [i + 1, k + i, k + i + 1])])
    assert (signed_uv_areas(uv, F) > 0).all()
    assert boundary_self_intersections(uv, F) > 0
    # the first turn alone is simple
    m = 40
    F1 = F[: 2 * (m - 1)]
    assert boundary_self_intersections(uv, F1) == 0


def test_jacobian_singular_values_of_a_linear_map():
    V, F = cap(5, 4, R=1e6)  # nearly planar z = const
    V[:, 2] = 7.0
    A = np.array([[2.0, 0.5], [-0.3, 0.8]])
    uv = V[:, :2] @ A.T
    s = jacobian_singular_values(V, uv, F)
    expected = np.linalg.svd(A, compute_uv=False)
    assert np.allclose(s, expected[None], atol=1e-9)


def test_unknown_method():
    V, F = cap(3, 3)
    with pytest.raises(InputError, match="unknown UV method"):
        unwrap_disc(V, F, method="abf")


# -- donors with holes (open eyes and mouth), fallbacks, refusals -----------------------------

#: (centre x, centre y, semi-axis a, semi-axis b) of the elliptic holes, mm: two eyes and a mouth
HOLES = ((-25.0, 18.0, 11.0, 5.0), (25.0, 18.0, 11.0, 5.0), (0.0, -30.0, 20.0, 6.0))


def holey_disc(R=70.0, holes=HOLES, h=3.5, cap_radius=None, seed=0):
    """A disc of radius ``R`` with elliptic holes, Delaunay-meshed at spacing ``h`` (mm).

    Rims are sampled exactly on the circle and the ellipses, the interior on a jittered grid kept
    clear of the rims; triangles whose centroid lies in an ellipse are removed. ``cap_radius``
    lifts the disc onto a sphere of that radius (z up, faces counter-clockwise seen from +z).
    Returns ``(V, F, rims)`` with ``rims`` the vertex indices of each hole's rim.
    """
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, int(2 * np.pi * R / h), endpoint=False)
    pts = [np.stack([R * np.cos(t), R * np.sin(t)], 1)]
    rims = []
    start = len(pts[0])
    for cx, cy, a, b in holes:
        per = np.pi * (3 * (a + b) - np.sqrt((3 * a + b) * (a + 3 * b)))  # Ramanujan
        s = np.linspace(0, 2 * np.pi, max(12, int(per / (0.8 * h))), endpoint=False)
        pts.append(np.stack([cx + a * np.cos(s), cy + b * np.sin(s)], 1))
        rims.append(np.arange(start, start + len(s)))
        start += len(s)
    g = np.arange(-R, R + h, h)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2) + rng.uniform(-0.2, 0.2, (g.size**2, 2)) * h
    keep = np.linalg.norm(xy, axis=1) < R - 0.6 * h
    for cx, cy, a, b in holes:
        # clear of the rim by ~0.6 h along the normal (scaled ellipse test)
        keep &= ((xy[:, 0] - cx) / (a + 0.6 * h)) ** 2 + ((xy[:, 1] - cy) / (b + 0.6 * h)) ** 2 > 1
    P = np.concatenate(pts + [xy[keep]])
    F = Delaunay(P).simplices.astype(np.int64)
    c = P[F].mean(1)
    inside = np.zeros(len(F), bool)
    for cx, cy, a, b in holes:
        inside |= ((c[:, 0] - cx) / a) ** 2 + ((c[:, 1] - cy) / b) ** 2 < 1
    F = F[~inside]
    e1, e2 = P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]]
    cw = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    F[cw] = F[cw][:, ::-1]
    z = np.zeros(len(P)) if cap_radius is None else np.sqrt(cap_radius**2 - (P**2).sum(1))
    return np.column_stack([P, z]), F, rims


def similarity_residual(A, B):
    """RMS residual of the best similarity (rotation, scale, shift) taking 2D points A to B, over B's size."""
    a, b = A - A.mean(0), B - B.mean(0)
    U, S, Vt = np.linalg.svd(a.T @ b)
    R = U @ Vt
    s = S.sum() / (a**2).sum()
    return float(np.sqrt(((s * a @ R - b) ** 2).sum(1).mean()) / np.sqrt((b**2).sum(1).mean()))


def test_holey_disc_fixture_is_what_it_claims():
    from femtools.geometry.topology import mesh_stats

    V, F, rims = holey_disc()
    s = mesh_stats(V, F)
    assert s.n_boundary_loops == 4 and s.n_components == 1 and s.euler_characteristic == 1 - 3 and s.is_clean
    assert sorted(map(len, s.boundary_loops[1:])) == sorted(map(len, rims))


@pytest.mark.parametrize("cap_radius", [None, 110.0])
def test_disc_with_holes_unwraps_bijectively_in_vertex_order(cap_radius):
    V, F, rims = holey_disc(cap_radius=cap_radius)
    r = unwrap_disc(V, F)
    assert r.method == "lscm" and r.solver == "lscm" and not r.fallback_reason and not r.repair_reason
    assert r.bijective and r.n_flipped == 0 and r.n_boundary_intersections == 0 and r.max_covering == 1
    assert r.n_holes == 3 and sorted(map(len, r.holes)) == sorted(map(len, rims))
    # vertex order kept: one UV per donor vertex, the donor's own faces, nothing split
    assert r.uv.shape == (len(V), 2) and (r.faces == F).all() and (r.vertex_map == np.arange(len(V))).all()
    assert len(r.fill_uv) == 3 and len(r.fill_faces) == sum(map(len, rims)) and r.n_fill_flipped == 0
    d = r.distortion["conformal"]
    if cap_radius is None:
        # a planar mesh has an exact conformal map (a similarity): LSCM finds it, the fill changes nothing
        assert d["max"] < 1 + 1e-6
        assert similarity_residual(V[:, :2], r.uv) < 1e-6
    else:
        assert d["median"] < 1.05 and d["p95"] < 1.1 and d["max"] < 1.5
        assert np.corrcoef(V[:, 0], r.uv[:, 0])[0, 1] > 0.99  # the frontal view, up to the cap's bulge
    # no overlaps and holes empty: random points are covered at most once, hole centres never
    rng = np.random.default_rng(1)
    counts = covering_count(r.uv, r.faces, rng.uniform(0, 1, size=(4000, 2)))
    assert counts.max() == 1 and (counts == 1).sum() > 1000
    assert (covering_count(r.uv, r.faces, r.fill_uv) == 0).all()
    # each hole's UV area is its share of the layout, as in 3D (area ratios near 1)
    holes = r.hole_summaries()
    assert [h["n_rim_vertices"] for h in holes] == [len(h_) for h_ in r.holes]
    lay_area = np.abs(signed_uv_areas(r.uv, r.faces)).sum()
    area3 = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()
    for (cx, cy, a, b), h in zip(sorted(HOLES, key=lambda e: -(e[2] + e[3])), holes):
        assert h["uv_area"] / lay_area == pytest.approx(np.pi * a * b / area3, rel=0.15 if cap_radius else 0.05)


def test_holes_are_empty_in_the_mask_but_for_the_margin():
    from scipy import ndimage

    from femtools.uv.bake import pixel_centres, rasterize

    V, F, _ = holey_disc()
    r = unwrap_disc(V, F)
    R = rasterize(r.uv, r.faces, 256, dilation_px=3)
    C = pixel_centres(256, 256).reshape(-1, 2)
    in_hole = (covering_count(np.concatenate([r.uv, r.fill_uv]), r.fill_faces, C) > 0).reshape(256, 256)
    assert in_hole.sum() > 200
    assert not R.covered[in_hole].any()  # no donor triangle is rasterised inside a hole
    # inside a hole only the dilation margin (pixels within 3 px of a covered one) has values
    dist = ndimage.distance_transform_edt(~R.covered)
    assert (R.filled[in_hole] == (dist[in_hole] <= 3)).all()
    assert (~R.filled[in_hole]).sum() > 50


def _folding_lscm(real, n):
    """An LSCM that folds the layout: one inner vertex pushed far across its neighbours."""

    def lscm(Vf, Ff, rim):
        uv = real(Vf, Ff, rim).copy()
        v = np.setdiff1d(np.arange(n), rim)[n // 2]
        nb = np.unique(Ff[(Ff == v).any(1)])
        uv[v] = uv[v] + 3.0 * (uv[nb].mean(0) - uv[v]) + 2.5 * (uv[nb].max(0) - uv[nb].min(0))
        return uv

    return lscm


def test_lscm_repair_when_the_layout_folds(monkeypatch):
    """A folded LSCM layout is re-laid on a patch around the fold; the rest of the layout stays LSCM's."""
    from femtools.uv import unwrap as unwrap_mod

    V, F, _ = holey_disc(cap_radius=110.0)
    good = unwrap_disc(V, F)
    monkeypatch.setattr(unwrap_mod, "lscm", _folding_lscm(unwrap_mod.lscm, len(V)))
    broken = unwrap_disc(V, F, repair=False)
    assert not broken.bijective and broken.n_flipped > 0
    r = unwrap_disc(V, F)
    assert r.solver == "lscm+patch" and "flipped" in r.repair_reason and "patch" in r.repair_reason and r.bijective
    assert (r.vertex_map == np.arange(len(V))).all() and r.n_holes == 3
    # the patch comes back (nearly) where the unfolded LSCM layout has it, and the rest is LSCM's own
    # up to the similarity that upright / normalise apply: residuals ~1e-6 away from the fold
    assert similarity_residual(good.uv, r.uv) < 1e-4 < similarity_residual(good.uv, broken.uv)
    assert r.distortion["conformal"]["median"] < 1.05


def test_global_repair_when_no_patch_works(monkeypatch):
    from femtools.uv import unwrap as unwrap_mod

    V, F, _ = holey_disc(cap_radius=110.0)
    monkeypatch.setattr(unwrap_mod, "lscm", _folding_lscm(unwrap_mod.lscm, len(V)))
    monkeypatch.setattr(unwrap_mod, "repair_locally", lambda *a, **k: None)
    r = unwrap_disc(V, F)
    assert r.solver == "tutte+slim" and "Tutte embedding of the filled disc" in r.repair_reason and r.bijective
    assert r.distortion["conformal"]["median"] < 1.1


def test_tutte_reproduces_a_planar_mesh_and_slim_keeps_it_one_to_one():
    from femtools.uv.solvers import slim_conformal, tutte
    from femtools.uv.topology import donor_topology, fill_holes

    # mean-value weights reproduce linear functions: with the true rim, a planar mesh comes back exactly
    V, F, _ = holey_disc(h=5.0)
    topo = donor_topology(V, F)
    filled = fill_holes(V, F, topo.holes)
    uv = tutte(filled.V, filled.F, topo.outer, rim_uv=V[topo.outer, :2])
    assert np.abs(uv - filled.V[:, :2]).max() < 1e-9
    # on a cap with the rim on a circle: one-to-one, and SLIM keeps every triangle positive
    V, F, _ = holey_disc(cap_radius=90.0, h=5.0)
    topo = donor_topology(V, F)
    filled = fill_holes(V, F, topo.holes)
    uv0 = tutte(filled.V, filled.F, topo.outer)
    assert (signed_uv_areas(uv0, filled.F) > 0).all()
    assert np.allclose(np.linalg.norm(uv0[topo.outer], axis=1), 1.0)  # rim on the unit circle
    uv = slim_conformal(filled.V, filled.F, uv0, 5)
    assert (signed_uv_areas(uv, filled.F) > 0).all()
    s = jacobian_singular_values(filled.V, uv, filled.F)
    assert np.median(s[:, 0] / s[:, 1]) < 1.05


def test_fill_fans_are_wound_like_the_donor():
    from femtools.geometry.topology import mesh_stats
    from femtools.uv.topology import donor_topology, fill_holes

    V, F, _ = holey_disc(h=6.0)
    for faces in (F, F[:, ::-1]):  # either winding of the donor
        filled = fill_holes(V, faces, donor_topology(V, faces).holes)
        s = mesh_stats(filled.V, filled.F)
        assert s.n_boundary_loops == 1 and s.euler_characteristic == 1 and s.n_inconsistent_edges == 0
        assert (filled.V[: len(V)] == V).all() and (filled.F[: len(F)] == faces).all()
        assert filled.n_vertices == len(V) and filled.n_faces == len(F) and len(filled.V) == len(V) + 3


def test_annulus_is_a_disc_with_one_hole():
    n, h = 24, 5
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    V = np.array([[50 * np.cos(a), 10.0 * k, 50 * np.sin(a)] for k in range(h) for a in t])
    F = []
    for k in range(h - 1):
        for i in range(n):
            a, b, c, d = k * n + i, k * n + (i + 1) % n, (k + 1) * n + i, (k + 1) * n + (i + 1) % n
            F += [[a, c, b], [b, c, d]]
    r = unwrap_disc(V, np.array(F), name="cyl.mat")
    assert r.method == "lscm" and r.n_holes == 1 and r.bijective and len(r.uv) == len(V)


def test_two_components_fall_back_to_xatlas_with_a_reason():
    V, F = cap(8, 6)
    V2 = np.concatenate([V, V + [300.0, 0, 0]])
    F2 = np.concatenate([F, F + len(V)])
    r = unwrap_disc(V2, F2)
    assert r.method == "xatlas" and r.solver == "xatlas"
    assert "2 connected components" in r.fallback_reason and "not a disc" in r.fallback_reason
    assert r.summary()["fallback_reason"] == r.fallback_reason and r.bijective and r.n_charts >= 2
    assert (r.vertex_map[r.faces] == F2).all()


def test_closed_mesh_falls_back_to_xatlas():
    V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float) * 50
    F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    r = unwrap_disc(V, F)
    assert r.method == "xatlas" and "closed" in r.fallback_reason and r.n_flipped == 0


def test_handle_falls_back_to_xatlas():
    """A torus with a hole cut in it: one component and one rim, but a handle."""
    n1, n2 = 16, 10
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n1, endpoint=False), np.linspace(0, 2 * np.pi, n2, endpoint=False))
    V = np.stack([(60 + 20 * np.cos(v)) * np.cos(u), (60 + 20 * np.cos(v)) * np.sin(u), 20 * np.sin(v)], -1).reshape(-1, 3)
    idx = np.arange(n1 * n2).reshape(n2, n1)
    a, b = idx, np.roll(idx, -1, 1)
    c, d = np.roll(idx, -1, 0), np.roll(np.roll(idx, -1, 0), -1, 1)
    F = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    r = unwrap_disc(V, np.delete(F, [0, n1 * n2], axis=0))  # one quad's two triangles out: a rim
    assert r.method == "xatlas" and "handles: 1" in r.fallback_reason


@pytest.mark.parametrize("problem, match", [
    ("nonmanifold_edge", "1 non-manifold edges"),
    ("nonmanifold_vertex", "non-manifold vertices"),
    ("duplicate", "1 duplicate faces"),
    ("winding", "wound in opposite directions"),
])
def test_bad_donors_are_refused_clearly(problem, match):
    V, F = cap(6, 5)
    if problem == "nonmanifold_edge":
        # a third face on an inner edge, to a new vertex above it
        e = F[10, :2]
        V = np.concatenate([V, [V[e].mean(0) + [0, 0, 20.0]]])
        F = np.concatenate([F, [[e[1], e[0], len(V) - 1]]])
    elif problem == "nonmanifold_vertex":
        # a second cap sharing only the first one's corner vertex 0 (a bow tie)
        n = len(V)
        V = np.concatenate([V, V[1:] * [-1, -1, 1] + 2 * V[0] * [1, 1, 0]])  # half a turn about vertex 0
        F2 = F + n - 1
        F2[F == 0] = 0
        F = np.concatenate([F, F2])
    elif problem == "duplicate":
        F = np.concatenate([F, F[:1, [1, 2, 0]]])
    else:
        F = F.copy()
        F[7] = F[7, ::-1]
    # duplicate faces are caught by the mesh validator, the rest by the topology check
    prefix = "" if problem == "duplicate" else "donor with no UV-able surface: .*"
    with pytest.raises(InputError, match=rf"bad.mat: {prefix}{match}"):
        unwrap_disc(V, F, name="bad.mat")


@pytest.mark.parametrize("method", ["lscm", "xatlas"])
def test_unused_vertices_take_their_nearest_vertex_uv(method):
    """A donor cropped by deleting faces keeps vertices no face uses: the layout of the rest is unchanged."""
    V, F, _ = holey_disc(h=6.0)
    extra = np.array([[0.5, 0.2, 3.0], [-24.0, 21.5, 1.0]])  # one over the disc, one in a hole (off its centre)
    V2 = np.concatenate([extra, V])  # unused vertices first: every index shifts
    F2 = F + len(extra)
    ref = unwrap_disc(V, F, method=method)
    r = unwrap_disc(V2, F2, method=method)
    assert r.n_unreferenced == 2 and r.summary()["n_unreferenced"] == 2 and r.bijective
    assert (r.vertex_map[r.faces] == F2).all()
    assert np.allclose(r.uv[: len(ref.uv)] if method == "xatlas" else r.uv[2:], ref.uv)
    near = np.argmin(((V[None] - extra[:, None]) ** 2).sum(-1), axis=1)
    got = r.uv[np.searchsorted(r.vertex_map, [0, 1])] if method == "lscm" else r.uv[len(ref.uv):]
    assert np.allclose(got, ref.uv[near] if method == "lscm" else ref.uv[np.argmax(ref.vertex_map[:, None] == near,
                                                                                   axis=0)])
    if method == "lscm":
        assert [len(h) for h in r.holes] == [len(h) for h in ref.holes]
        assert all((h2 == h + 2).all() for h, h2 in zip(ref.holes, r.holes))
        # donor vertices shift by 2, and so do the hole centres appended after them
        assert (r.fill_faces == ref.fill_faces + 2).all()
