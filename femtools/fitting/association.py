"""Depth for the fits: normals of the depth map, projective association with rejection.

The point-to-plane term of :mod:`.energies` compares model points with measured depth points
``q`` along a plane normal ``n``; this module finds the pairs once per round:

- :class:`DepthMap`: the frame's depth prepared once (normals by finite differences,
  :func:`depth_normals`; points in the colour camera). The depth stays in its own camera.
- :func:`associate_pixels` (default): each measured depth pixel with the model point its ray
  hits (the model ray-cast in the depth camera, KinectFusion's projective association), a
  barycentric combination of a triangle's corners.
- :func:`associate`: each visible model vertex with the depth where it projects (bilinear or
  nearest pixel).
- :func:`associate_depth`: the one dispatcher of the fits (stage 1, the photometric refinement,
  the keyframe identity): the posed model's visibility in the depth camera, then one of the two
  by ``terms.depth_association``.
- Rejection beyond ``max_distance_mm`` (point-to-plane) and ``max_normal_angle_deg``
  (:func:`femtools.geometry.surface.reject_pairs`); :func:`subsample_pairs` thins dense pairs.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from ..geometry.camera import Camera, Pose

__all__ = ["DepthMap", "DepthPairs", "depth_normals", "associate", "associate_pixels", "associate_depth",
           "subsample_pairs"]


def depth_normals(points: np.ndarray, *, step: int = 1) -> np.ndarray:
    """Unit normals of an organised point map by central differences, facing the camera.

    KinectFusion's normal: on the pixel grid the neighbours are known, so ``n = (P[i, j+s] -
    P[i, j-s]) x (P[i+s, j] - P[i-s, j])`` costs two subtractions per pixel, where a point-cloud
    estimator (Open3D's PCA over k nearest neighbours) needs a neighbour search.

    Parameters
    ----------
    points : (h, w, 3) float64, mm
        Camera-frame points (:meth:`Camera.backproject_depth`), NaN where depth is missing.
    step : int
        Neighbour offset in pixels.

    Returns
    -------
    (h, w, 3) float64
        Oriented so that ``n . P < 0`` (towards the camera centre); NaN where the pixel or a
        neighbour is missing and on the image border.
    """
    P = np.asarray(points, dtype=np.float64)
    s = int(step)
    N = np.full(P.shape, np.nan)
    du = P[s:-s, 2 * s:] - P[s:-s, : -2 * s]
    dv = P[2 * s:, s:-s] - P[: -2 * s, s:-s]
    n = np.cross(du, dv)
    with np.errstate(invalid="ignore", divide="ignore"):
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        flip = np.einsum("ijk,ijk->ij", n, P[s:-s, s:-s]) > 0
    n[flip] *= -1.0
    n[np.isnan(P[s:-s, s:-s, 2])] = np.nan  # a hole between measured neighbours has no normal
    N[s:-s, s:-s] = n
    return N


#: DepthMap.from_frame's cache: (id of the frame, step) -> (weakref to the frame, (depth, depth camera,
#: transform), checksum, map); an entry goes when its frame does
_MAPS: dict = {}
_MAPS_LOCK = threading.Lock()


@dataclass(frozen=True, eq=False)
class DepthMap:
    """A frame's depth prepared once for projective association.

    The depth stays in its own camera (no resampling into the colour image, which would move
    every sample by up to half a pixel): model vertices are projected into the depth camera.

    Attributes
    ----------
    camera : Camera
        The depth camera.
    color_to_depth : Pose
        Colour-camera to depth-camera coordinates (the inverse of ``frame.depth_to_color``).
    depth : (h, w) float64, mm
        The depth image, NaN missing.
    points : (h * w, 3) float64, mm
        Back-projected pixel centres in the colour camera, NaN missing.
    normals : (h * w, 3) float64
        Unit normals of the pixels (:func:`depth_normals`) in colour-camera axes; NaN where
        undefined.
    n_valid : int
        Pixels with a measurement.
    """

    camera: Camera
    color_to_depth: Pose
    depth: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    n_valid: int

    @classmethod
    def from_frame(cls, frame, *, normal_step: int = 1) -> "DepthMap":
        """Normals by finite differences of the back-projected depth, moved into colour axes.

        The map is kept while its frame lives (at most 8 frames): one fit would otherwise make the
        map of its frame in every stage of a level, at a cost that counts at 640x480 (BENCHMARKS.md,
        "fit", speed of an evaluation). It is made anew when
        the frame's depth, depth camera or transform is another object, or the depth's checksum
        changed (an array written in place; a :class:`~femtools.rgbd.frame.Frame`'s is read-only)."""
        import weakref
        import zlib

        key = (id(frame), int(normal_step))
        # ~1 ms at 640x480
        crc = zlib.crc32(np.ascontiguousarray(frame.depth).view(np.uint8))
        state = (frame.depth, frame.depth_camera, frame.depth_to_color)
        with _MAPS_LOCK:
            hit = _MAPS.get(key)
        if hit is not None and hit[0]() is frame and all(a is b for a, b in zip(hit[1], state)) and hit[2] == crc:
            return hit[3]
        dm = cls._make(frame, normal_step)

        def forget(_ref, key=key):
            with _MAPS_LOCK:
                _MAPS.pop(key, None)

        try:
            ref = weakref.ref(frame, forget)
        except TypeError:  # not weak-referenceable: not kept
            return dm
        with _MAPS_LOCK:
            if key not in _MAPS and len(_MAPS) >= 8:
                _MAPS.pop(next(iter(_MAPS)))
            _MAPS[key] = (ref, state, crc, dm)
        return dm

    @classmethod
    def _make(cls, frame, normal_step: int) -> "DepthMap":
        cam = frame.depth_camera
        P = cam.backproject_depth(frame.depth)
        N = depth_normals(P, step=normal_step).reshape(-1, 3)
        to_c = frame.depth_to_color
        return cls(camera=cam, color_to_depth=to_c.inverse(), depth=np.asarray(frame.depth, np.float64),
                   points=to_c.apply(P.reshape(-1, 3)), normals=N @ to_c.R.T,
                   n_valid=int(np.isfinite(frame.depth).sum()))

    def lookup(self, X: np.ndarray, how: str = "bilinear") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Depth points and normals where colour-camera points ``X (k, 3)`` project in the depth image.

        ``how="bilinear"``: the depth interpolated at the exact projection (all four neighbours
        measured), back-projected along the point's own ray, so the depth point and the vertex
        differ only along the ray; ``"nearest"``: the nearest pixel's back-projected centre
        (offset sideways by up to half a pixel footprint, ~3.5 mm at 160x120 and 1 m, which on a
        curved face biases a point-to-plane residual). The normal is the nearest pixel's.

        Returns
        -------
        q : (k, 3) float64, mm
            Depth points in the colour camera, NaN where none.
        n : (k, 3) float64
            Their depth normals (colour axes), NaN where undefined.
        pixel : (k,) int64
            Nearest depth pixel (flat), -1 outside the image.
        """
        cam, D = self.camera, self.depth
        h, w = cam.shape
        Xd = self.color_to_depth.apply(X)
        uv = cam.projection(Xd)[0]
        inside = cam.inside(uv)
        uv0 = np.where(inside[:, None], uv, 0.0)
        pix = np.floor(uv0[:, 1] + 0.5).astype(np.int64) * w + np.floor(uv0[:, 0] + 0.5).astype(np.int64)
        pix = np.where(inside, pix, -1)
        n = np.where(inside[:, None], self.normals[np.maximum(pix, 0)], np.nan)
        if how == "nearest":
            z = np.where(inside, D.reshape(-1)[np.maximum(pix, 0)], np.nan)
            r, c = np.divmod(np.maximum(pix, 0), w)
            uvq = np.column_stack([c, r]).astype(np.float64)
        else:
            c0 = np.clip(np.floor(uv0[:, 0]).astype(np.int64), 0, w - 2)
            r0 = np.clip(np.floor(uv0[:, 1]).astype(np.int64), 0, h - 2)
            fu = np.clip(uv0[:, 0] - c0, 0.0, 1.0)[:, None]
            fv = np.clip(uv0[:, 1] - r0, 0.0, 1.0)[:, None]
            z4 = np.stack([D[r0, c0], D[r0, c0 + 1], D[r0 + 1, c0], D[r0 + 1, c0 + 1]], axis=1)
            wts = np.hstack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv])
            z = np.where(inside, np.einsum("ij,ij->i", z4, wts), np.nan)  # NaN if any neighbour is
            uvq = uv0
        q = self.color_to_depth.inverse().apply(cam.backproject(uvq, z))
        return q, n, pix

    def in_front(self, X: np.ndarray, margin_mm: float) -> np.ndarray:
        """Whether the measured depth lies more than ``margin_mm`` in front of colour-camera points
        ``X (k, 3)`` mm, i.e. something the model does not hold (a hand, a cup, hair) covers them:
        ``(k,) bool``, False where the depth is missing or the point projects off the depth image.
        The nearest depth pixel is read (an occluder's edge need not be interpolated)."""
        cam = self.camera
        h, w = cam.shape
        Xd = self.color_to_depth.apply(np.asarray(X, np.float64))
        uv = cam.projection(Xd)[0]
        inside = cam.inside(uv)
        uv0 = np.where(inside[:, None], uv, 0.0)
        r = np.clip(np.floor(uv0[:, 1] + 0.5).astype(np.int64), 0, h - 1)
        c = np.clip(np.floor(uv0[:, 0] + 0.5).astype(np.int64), 0, w - 1)
        z = self.depth[r, c]
        with np.errstate(invalid="ignore"):
            return inside & np.isfinite(z) & (z < Xd[:, 2] - float(margin_mm))


@dataclass(frozen=True, eq=False)
class DepthPairs:
    """Depth correspondences of one association.

    Attributes
    ----------
    vertex : (j, c) int64
        Model vertices of each pair's model point: ``c = 1`` (a vertex) or 3 (a triangle's corners).
    bary : (j, c) float64
        Weights of those vertices (the model point is ``sum_c bary X[vertex]``).
    q : (j, 3) float64, mm
        Depth point (colour camera).
    n : (j, 3) float64
        Unit plane normal of the residual (colour camera), fixed until the next association.
    pixel : (j,) int64
        Nearest depth-camera pixel (flat) of each pair.
    n_candidates : int
        Visible vertices that found a depth point (before rejection).
    """

    vertex: np.ndarray
    bary: np.ndarray
    q: np.ndarray
    n: np.ndarray
    pixel: np.ndarray
    n_candidates: int

    def __len__(self) -> int:
        return int(self.vertex.shape[0])

    @property
    def keys(self) -> np.ndarray:
        """``(j,) int64``: what identifies a pair from one association to the next, its depth pixel
        (pixel association, ``c = 3``) or its vertex (vertex association, ``c = 1``)."""
        return self.vertex[:, 0] if self.vertex.shape[1] == 1 else self.pixel


def associate(depth: DepthMap, vertex: np.ndarray, X: np.ndarray, N: np.ndarray, *, max_distance_mm: float,
              max_normal_angle_deg: float, normals: str = "model", lookup: str = "bilinear") -> DepthPairs:
    """Projective association of posed model vertices with the depth map, with rejection.

    Parameters
    ----------
    depth : DepthMap
    vertex : (k,) int64
        Model vertex ids of the candidates (the visible ones).
    X : (k, 3) float64, mm
        Their positions in the colour camera.
    N : (k, 3) float64
        Their unit normals in the colour camera.
    max_distance_mm, max_normal_angle_deg : float
        Rejection (:func:`femtools.geometry.surface.reject_pairs`): the point-to-plane distance,
        and the angle between the model and depth normals.
    normals : {"model", "depth"}
        Which normal the residual uses.
    lookup : {"bilinear", "nearest"}
        :meth:`DepthMap.lookup`.

    Returns
    -------
    DepthPairs
    """
    from ..geometry.surface import reject_pairs

    q, nd, pix = depth.lookup(X, lookup)
    ok = np.isfinite(q[:, 2])
    n = nd if normals == "depth" else N
    with np.errstate(invalid="ignore"):
        r = np.abs(np.einsum("ij,ij->i", n, X - q))
    keep = ok & reject_pairs(np.where(ok, r, np.nan), N, np.nan_to_num(nd), max_distance_mm=max_distance_mm,
                             max_normal_angle_deg=max_normal_angle_deg)
    return DepthPairs(vertex=np.asarray(vertex, np.int64)[keep, None], bary=np.ones((int(keep.sum()), 1)), q=q[keep],
                      n=np.ascontiguousarray(n[keep]), pixel=pix[keep], n_candidates=int(ok.sum()))


def associate_pixels(depth: DepthMap, hits, F: np.ndarray, X: np.ndarray, *, max_distance_mm: float,
                     max_normal_angle_deg: float, normals: str = "model") -> DepthPairs:
    """Projective association the other way round (KinectFusion's): each measured depth pixel with
    the model point its ray hits.

    The model is ray-cast in the depth camera (:meth:`Renderer.cast`); the model point of a pixel
    is the barycentric combination of its hit triangle's corners, on the pixel's own ray like the
    depth point, so the residual has neither the sideways offset of a vertex lookup nor the chord
    error of interpolated depth (both grow with the pixel footprint on a curved face).

    Parameters
    ----------
    depth : DepthMap
    hits : RenderResult
        The cast of the posed model in ``depth.camera`` (model-to-depth pose).
    F : (m, 3) int64
        The model's faces.
    X : (n, 3) float64, mm
        All posed model vertices in the colour camera.
    max_distance_mm, max_normal_angle_deg, normals
        As :func:`associate`; the model normal is the interpolated one of the hit.

    Returns
    -------
    DepthPairs
        With ``c = 3`` corners per pair.
    """
    from ..geometry.surface import reject_pairs

    pix = np.asarray(hits.pixels, np.int64)
    q = depth.points[pix]
    ok = np.isfinite(q[:, 2])
    pix, q = pix[ok], q[ok]
    corners = F[np.asarray(hits.hit_face)[ok]]
    bary = np.asarray(hits.hit_bary, np.float64)[ok]
    P = np.einsum("jc,jcd->jd", bary, X[corners])
    N = np.asarray(hits.hit_normal)[ok] @ depth.color_to_depth.R  # depth axes -> colour axes
    nd = depth.normals[pix]
    n = nd if normals == "depth" else N
    with np.errstate(invalid="ignore"):
        r = np.abs(np.einsum("ij,ij->i", n, P - q))
    keep = reject_pairs(r, N, np.nan_to_num(nd), max_distance_mm=max_distance_mm,
                        max_normal_angle_deg=max_normal_angle_deg)
    return DepthPairs(vertex=corners[keep], bary=bary[keep], q=q[keep], n=np.ascontiguousarray(n[keep]),
                      pixel=pix[keep], n_candidates=int(ok.sum()))


def associate_depth(depth: DepthMap, renderer, model, V: np.ndarray, R: np.ndarray, t: np.ndarray, terms,
                    max_distance_mm: float) -> DepthPairs:
    """The depth pairs of a posed model: the fits' one projective association (module docstring).

    Parameters
    ----------
    depth : DepthMap
    renderer : Renderer
        The ray-cast renderer of ``model.faces`` in ``depth.camera``
        (:class:`femtools.geometry.raycast.Renderer`).
    model : BilinearModel
        Its ``faces (m, 3) int64``.
    V : (n, 3) float64, mm
        The model's vertices (model frame) at the current ``alpha, beta``.
    R : (3, 3) float64
        Model-to-colour-camera rotation.
    t : (3,) float64, mm
    terms : FitTermsOptions
        ``depth_association`` (``"pixel"``: :func:`associate_pixels` on the cast; ``"vertex"``:
        :func:`associate` on the front-facing visible vertices), ``depth_lookup``,
        ``depth_normals``, ``depth_max_normal_angle_deg``.
    max_distance_mm : float, mm
        The point-to-plane rejection gate.

    Returns
    -------
    DepthPairs
    """
    from ..geometry.surface import vertex_normals

    pose_d = depth.color_to_depth.compose(Pose(R, t))
    rej = dict(max_distance_mm=max_distance_mm, max_normal_angle_deg=terms.depth_max_normal_angle_deg,
               normals=terms.depth_normals)
    if terms.depth_association == "pixel":
        return associate_pixels(depth, renderer.cast(V, pose_d), model.faces, V @ R.T + t, **rej)
    vis = np.flatnonzero(renderer.visible_vertices(V, pose_d, front_facing=True))
    N = vertex_normals(V, model.faces)[vis] @ R.T
    return associate(depth, vis, V[vis] @ R.T + t, N, lookup=terms.depth_lookup, **rej)


def subsample_pairs(pairs: DepthPairs, k: int) -> tuple[DepthPairs, float]:
    """At most (and about) ``k`` of the pairs, chosen by their depth pixel, and ``n_all / n_kept``.

    Neighbouring pixels of a 640x480 face carry nearly the same constraint; a subsample keeps the
    spatial coverage at a fraction of the Jacobian's rows and core rows. A pixel is kept when a
    fixed hash of its index falls below ``k / n``: the same pixels are kept from one association
    to the next (an even spacing over the pair list shifts whenever one pair comes or goes, and a
    fit whose pairs change every round did not meet its motion test and used up its photometric
    rounds; BENCHMARKS.md, "fit", measured and not kept).
    """
    n = len(pairs)
    if k <= 0 or n <= k:
        return pairs, 1.0
    # Knuth's multiplicative hash of the pixel index, as a fraction in [0, 1)
    score = ((pairs.pixel.astype(np.uint64) * np.uint64(2654435761)) % np.uint64(2 ** 32)) / 2.0 ** 32
    i = np.flatnonzero(score < k / n)
    if i.size > k:  # at most k: drop the highest scores
        i = np.sort(i[np.argsort(score[i], kind="stable")[:k]])
    if i.size == 0:
        i = np.array([int(np.argmin(score))])
    sub = DepthPairs(vertex=pairs.vertex[i], bary=pairs.bary[i], q=pairs.q[i], n=pairs.n[i], pixel=pairs.pixel[i],
                     n_candidates=pairs.n_candidates)
    return sub, n / len(i)
