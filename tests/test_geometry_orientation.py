"""femtools.geometry.orientation: the winding check every mesh reader makes (issue 17, item 17)."""

from __future__ import annotations

import numpy as np
import pytest

from femtools.geometry.orientation import (
    OrientationWarning,
    face_orientation,
    orient_outward,
    reverse_faces,
)


def uv_sphere(n_lat: int = 12, n_lon: int = 24, r: float = 90.0, lat_max: float = np.pi, z_scale: float = 1.0):
    """Triangles of a sphere (or, with ``lat_max < pi``, a cap about +z), wound outward (CCW from outside).

    Latitude is measured from +z; ``lat_max`` below pi leaves the sphere open round -z (a head
    open at the neck is the same shape turned); ``z_scale`` flattens it towards a face mask.
    """
    closed = lat_max >= np.pi
    lat = np.linspace(0.0, lat_max, n_lat + 1)[1:-1 if closed else None]
    lon = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    rings = np.stack([np.sin(lat)[:, None] * np.cos(lon), np.sin(lat)[:, None] * np.sin(lon),
                      z_scale * np.cos(lat)[:, None] * np.ones_like(lon)], axis=-1).reshape(-1, 3)
    V = np.vstack([[0.0, 0.0, z_scale], rings] + ([[0.0, 0.0, -z_scale]] if closed else [])) * r
    idx = 1 + np.arange(len(lat) * n_lon).reshape(len(lat), n_lon)
    nxt = np.roll(idx, -1, axis=1)
    F = [np.stack([np.zeros(n_lon, int), idx[0], nxt[0]], axis=1)]  # the fan round +z
    for i in range(len(lat) - 1):  # a quad (a, b / d, c) per band, split in two
        a, b, c, d = idx[i], nxt[i], nxt[i + 1], idx[i + 1]
        F += [np.stack([a, d, c], axis=1), np.stack([a, c, b], axis=1)]
    if closed:
        F.append(np.stack([idx[-1], np.full(n_lon, len(V) - 1), nxt[-1]], axis=1))
    return V, np.concatenate(F).astype(np.int64)


def _signed_volume(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


@pytest.mark.parametrize("shape", ["closed sphere", "face cap", "head open at the neck", "flat face mask"])
def test_both_windings_are_told_apart(shape):
    V, F = {"closed sphere": lambda: uv_sphere(),
            "face cap": lambda: uv_sphere(lat_max=np.pi / 3, z_scale=0.6),
            "head open at the neck": lambda: uv_sphere(lat_max=0.8 * np.pi),
            "flat face mask": lambda: uv_sphere(lat_max=np.pi / 2, z_scale=0.02)}[shape]()
    if shape == "closed sphere":
        assert _signed_volume(V, F) > 0  # the fixture itself is outward
    out = face_orientation(V, F)
    inward = face_orientation(V, reverse_faces(F))
    assert out.outward is True and inward.outward is False, (out, inward)
    assert inward.volume == pytest.approx(-out.volume) and inward.forward == pytest.approx(-out.forward)
    # the measure that decides is the one that can: volume on a closed head, +z on a flat mask
    if shape in ("closed sphere", "head open at the neck"):
        assert out.method == "volume" and abs(out.forward) < 0.4
    if shape == "flat face mask":
        assert out.method == "forward" and out.forward > 0.9


def test_quads_and_mixed_polygons(grid):
    V, Q = grid[0], grid[1]  # a flat grid of CCW quads, normals +z
    assert face_orientation(V, Q).outward is True
    assert face_orientation(V, reverse_faces(Q)).outward is False
    mixed = [Q[0], Q[1][:3], np.array([Q[1][0], Q[1][2], Q[1][3]]), *Q[2:]]
    assert face_orientation(V, mixed).outward is True
    assert face_orientation(V, reverse_faces(mixed)).outward is False


def test_reverse_keeps_the_first_corner_and_is_an_involution(grid):
    Q = grid[1]
    R = reverse_faces(Q)
    assert np.array_equal(R[:, 0], Q[:, 0]) and np.array_equal(R[0], Q[0][[0, 3, 2, 1]])
    assert np.array_equal(reverse_faces(R), Q)
    T = np.array([[0, 1, 2], [2, 3, 4]])
    assert np.array_equal(reverse_faces(T), T[:, [0, 2, 1]])  # BFM 2009's historical swap
    mixed = (np.array([0, 1, 2]), np.array([0, 1, 2, 3, 4]))
    back = reverse_faces(reverse_faces(mixed))
    assert isinstance(back, tuple) and all(np.array_equal(a, b) for a, b in zip(back, mixed))


def test_undetermined_is_kept_without_warning(recwarn):
    V = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])  # one degenerate triangle: no area
    o = orient_outward(V, np.array([[0, 1, 2]]), name="flat.mat")
    assert o.orientation.outward is None and not o.flipped and np.array_equal(o.faces, [[0, 1, 2]])
    assert face_orientation(V, np.zeros((0, 3), int)).method == "undetermined"
    assert not [w for w in recwarn if issubclass(w.category, OrientationWarning)]


def test_orient_outward_reverses_inward_faces_and_uv_with_a_warning_naming_the_file(grid, recwarn):
    V, Q, uv, Quv = grid
    kept = orient_outward(V, Q, faces_uv=Quv, name="/data/ok.obj")
    assert not kept.flipped and kept.faces is Q and kept.faces_uv is Quv and not recwarn.list
    with pytest.warns(OrientationWarning, match=r"^/data/shape_0\.obj: the quads face inward \(mean normal \. \+z -1\.00\)"):
        fixed = orient_outward(V, reverse_faces(Q), faces_uv=reverse_faces(Quv), name="/data/shape_0.obj",
                               what="quads")
    assert fixed.flipped and fixed.orientation.outward is False
    assert np.array_equal(fixed.faces, Q) and np.array_equal(fixed.faces_uv, Quv)  # corners still pair up
    assert fixed.orientation.to_dict() == {"outward": False, "volume": 0.0, "forward": -1.0, "method": "forward"}


def test_inputs_not_mutated(grid):
    V, Q = grid[0].copy(), reverse_faces(grid[1])
    V0, Q0 = V.copy(), Q.copy()
    with pytest.warns(OrientationWarning):
        orient_outward(V, Q, name="x")
    assert np.array_equal(V, V0) and np.array_equal(Q, Q0)


def test_orientation_warnings_collects_only_its_own(grid):
    import warnings

    from femtools.geometry.orientation import orientation_warnings

    with pytest.warns(UserWarning, match="something else"):
        with orientation_warnings() as found:
            orient_outward(grid[0], reverse_faces(grid[1]), name="a.h5")
            warnings.warn("something else", UserWarning)
    assert len(found) == 1 and found[0].startswith("a.h5: the polygons face inward")


def test_faces_wound_against_their_neighbours_are_turned_back(recwarn):
    V, F = uv_sphere(lat_max=np.pi / 3, z_scale=0.6)  # a face cap, outward
    odd = np.random.default_rng(3).random(len(F)) < 0.3
    mixed = F.copy()
    mixed[odd] = reverse_faces(F[odd])
    from femtools.geometry.orientation import incoherent_faces

    assert not incoherent_faces(F, len(V)).any()
    np.testing.assert_array_equal(incoherent_faces(mixed, len(V)), odd)  # the minority side
    o = orient_outward(V, mixed, name="mixed.h5", what="triangles")
    np.testing.assert_array_equal(o.faces, F)
    assert o.reoriented == odd.sum() and not o.flipped
    msgs = [str(w.message) for w in recwarn if issubclass(w.category, OrientationWarning)]
    assert msgs == [f"mixed.h5: {odd.sum()} of {len(F)} triangles are wound against their neighbours (an "
                    "inconsistent winding): reversed to agree with them"]
    # mostly inward and partly mixed: made coherent, then reversed as a whole
    inward = reverse_faces(mixed)
    with pytest.warns(OrientationWarning) as got:
        o = orient_outward(V, inward, name="x.mat")
    np.testing.assert_array_equal(o.faces, F)
    assert o.flipped and len(got) == 2 and "face inward" in str(got[1].message)


def test_a_moebius_strip_is_said_to_be_non_orientable():
    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], axis=1) * 80
    half = np.stack([np.cos(t / 2) * np.cos(t), np.cos(t / 2) * np.sin(t), np.sin(t / 2)], axis=1) * 10
    V = np.vstack([ring + half, ring - half])
    i = np.arange(24)
    j = (i + 1) % 24
    top, bot = i, i + 24
    # the last band joins top to bottom: the half twist
    nt, nb = np.where(j == 0, j + 24, j), np.where(j == 0, j, j + 24)
    F = np.concatenate([np.stack([top, bot, nb], 1), np.stack([top, nb, nt], 1)])
    with pytest.warns(OrientationWarning) as got:
        orient_outward(V, F, name="strip.h5")
    assert any("edges still join faces wound opposite ways (a non-orientable patch)" in str(w.message) for w in got)
