"""Rendering one synthetic Kinect frame: cameras, per-sequence parameters, the frame synthesizer.

Used by :func:`femtools.rgbd.synth_frames.synth_frames_stage` (conventions in its module
docstring), the benchmark and the README figure.
"""

from __future__ import annotations

import numpy as np

from .synth_frames_options import SynthFramesOptions

__all__ = ["SCHEME", "cameras", "sequence_parameters", "project_landmarks", "FrameSynthesizer"]

#: landmark scheme of the frames: 49 inner landmarks, then the 17 contour points
SCHEME = "inner49_contour17"


def cameras(options: SynthFramesOptions):
    """``(colour Camera, depth Camera, depth_to_color Pose)`` of ``options`` (module docstring of
    :mod:`.synth_frames`)."""
    from scipy.spatial.transform import Rotation

    from ..geometry.camera import Camera, Pose

    base = Camera.kinect_v1()
    color = base.scaled(options.scale)
    f = options.depth.focal_px
    depth = Camera(fx=f, fy=f, cx=base.cx, cy=base.cy, width=base.width, height=base.height).scaled(options.scale)
    R = Rotation.from_rotvec(np.asarray(options.depth.to_color_deg, float), degrees=True).as_matrix()
    return color, depth, Pose(R, np.asarray(options.depth.to_color_mm, float))


def sequence_parameters(model, n_albedo: int, options: SynthFramesOptions, rngs: dict, camera,
                        centre_model: np.ndarray) -> list[dict]:
    """The per-frame parameters of one sequence (:mod:`.synth_frames_sample`).

    Returns
    -------
    list of dict
        Per frame: ``alpha, beta, albedo_coeffs, sh (nb, 3), light (dict), angles_deg (pitch,
        yaw, roll), head_centre_cam (3,), pose (Pose)``.
    """
    from .synth_frames_sample import gaussian_signal, head_pose, sample_face, sample_light, smooth_signal

    n, p = options.n_frames, options.pose
    half = np.array([camera.width, camera.height]) / 2.0
    if options.motion == "independent":
        faces = [sample_face(rngs["face"], model, n_albedo, options.faces) for _ in range(n)]
        lights = [sample_light(rngs["light"], options.light) for _ in range(n)]
        s = rngs["pose"].uniform(-1.0, 1.0, (6, n))
    else:
        face = sample_face(rngs["face"], model, n_albedo, options.faces)
        g = gaussian_signal(rngs["face"], n, options.fps, options.faces.frequency_hz, model.exp_dims)
        betas = model.mu_beta + options.faces.exp_scale * model.sigma_beta * g
        faces = [dict(face, beta=b) for b in betas]
        lights = [sample_light(rngs["light"], options.light)] * n
        s = np.stack([smooth_signal(rngs["pose"], n, options.fps, p.frequency_hz) for _ in range(6)])
    lo, hi = p.distance_mm
    out = []
    for i in range(n):
        angles = (p.pitch_deg * s[0, i], p.yaw_deg * s[1, i], p.roll_deg * s[2, i])
        z = 0.5 * (lo + hi) + 0.5 * (hi - lo) * s[3, i]
        uv_off = p.offset * half * s[4:6, i]
        centre = np.array([uv_off[0] / camera.fx * z, uv_off[1] / camera.fy * z, z])
        light = {k: v for k, v in lights[i].items() if k != "coeffs"}
        out.append({**faces[i], "sh": lights[i]["coeffs"], "light": light,
                    "angles_deg": np.array(angles), "head_centre_cam": centre,
                    "pose": head_pose(*angles, centre, centre_model)})
    return out


def _inside_convex(uv: np.ndarray, quad: np.ndarray) -> np.ndarray:
    """(k,) bool: points strictly inside a convex quadrilateral (corners in order); a hand-written
    sign test, as four cross products need no geometry library."""
    inside_pos = np.ones(len(uv), bool)
    inside_neg = np.ones(len(uv), bool)
    for a, b in zip(quad, np.roll(quad, -1, axis=0)):
        c = (b[0] - a[0]) * (uv[:, 1] - a[1]) - (b[1] - a[1]) * (uv[:, 0] - a[0])
        inside_pos &= c > 0
        inside_neg &= c < 0
    return inside_pos | inside_neg


def project_landmarks(camera, Vc: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The image positions of landmark vertices, missing where not visible or outside the image.

    Parameters
    ----------
    camera : femtools.geometry.camera.Camera
    Vc : (n, 3) float64, mm
        Vertices in the camera's frame.
    idx : (k,) int64
        A vertex per landmark, -1 where it is not visible (hidden, or no silhouette vertex).

    Returns
    -------
    uv : (k, 2) float64, px
        NaN where missing.
    idx : (k,) int64
        ``idx`` with -1 also where the projection falls outside the image (a copy).
    """
    idx = np.array(idx, dtype=np.int64)
    uv = np.full((len(idx), 2), np.nan)
    ok = idx >= 0
    uv[ok] = camera.project(Vc[idx[ok]])
    ok &= camera.inside(uv)
    uv[~ok] = np.nan
    idx[~ok] = -1
    return uv, idx


class FrameSynthesizer:
    """Renders frames of one build under one set of options (solver object: renderers built once).

    Parameters
    ----------
    inputs : femtools.rgbd.synth_frames.BuildInputs
    options : SynthFramesOptions
    """

    def __init__(self, inputs, options: SynthFramesOptions):
        import open3d  # noqa: F401  (loaded with the set-up, so the render timings are per frame only)

        from ..geometry.raycast import Renderer
        from ..semantics.schema import INNER49_GROUPS

        self.inputs, self.options = inputs, options
        self.color_camera, self.depth_camera, self.depth_to_color = cameras(options)
        self._to_depth = self.depth_to_color.inverse()
        n, F = inputs.n_render, inputs.F
        self.n = n
        F_all = F
        if options.occluder.enabled:
            F_all = np.vstack([F, [[n, n + 1, n + 2], [n, n + 2, n + 3]]])
        self._color = Renderer(self.color_camera, F_all)
        self._depth = Renderer(self.depth_camera, F_all)
        # landmark visibility is the face's own: the occluder hides landmarks only on request
        self._vis = Renderer(self.color_camera, F) if options.occluder.enabled else self._color
        self._mouth = np.asarray(inputs.semantics.landmarks)[np.array(INNER49_GROUPS) == "mouth"]
        self._landmark_idx = np.asarray(inputs.semantics.landmarks, dtype=np.int64)
        e = options.depth.edge_px
        self.edge_px = 0 if e == 0 else max(1, int(round(e * options.scale)))
        mean = inputs.model.synthesize(inputs.model.mu_alpha, inputs.model.mu_beta)
        #: the head centre (model frame): the centroid of the mean shape, the pose's pivot
        self.centre_model = mean.mean(axis=0)
        self._albedo_key, self._albedo_value = None, None

    def _albedo(self, coeffs: np.ndarray) -> np.ndarray:
        """Per-vertex albedo, kept while the coefficients repeat (a sequence has one person)."""
        key = np.asarray(coeffs, dtype=np.float64).tobytes()
        if self._albedo_key != key:
            self._albedo_key, self._albedo_value = key, self.inputs.albedo.synthesize(coeffs)
        return self._albedo_value

    def _occluder(self, Vc: np.ndarray) -> np.ndarray:
        """(4, 3) camera-frame corners, ordered so that the normal faces the camera."""
        o = self.options.occluder
        c = Vc[self._mouth].mean(axis=0)
        ray = c / np.linalg.norm(c)
        c = c - o.gap_mm * ray
        u = np.cross([0.0, 1.0, 0.0], ray)
        u /= np.linalg.norm(u)  # image right, perpendicular to the ray
        v = np.cross(ray, u)    # image down
        w, h = 0.5 * o.size_mm[0], 0.5 * o.size_mm[1]
        Q = np.array([c - w * u - h * v, c + w * u - h * v, c + w * u + h * v, c - w * u + h * v])
        if np.dot(np.cross(Q[1] - Q[0], Q[2] - Q[0]), ray) > 0:  # CCW seen from the camera
            Q = Q[::-1].copy()
        return Q

    def render(self, V_full: np.ndarray, p: dict, rngs: dict, *, index: int, timestamp: float,
               source: str = "synth-frames") -> dict:
        """One frame.

        Parameters
        ----------
        V_full : (n_full, 3) float64, mm
            ``model.synthesize(alpha, beta)`` of the frame (model frame).
        p : dict
            One entry of :func:`sequence_parameters`.
        rngs : dict
            The sequence's ``depth``, ``color`` and ``landmarks`` generators.

        Returns
        -------
        dict
            ``frame`` (Frame), ``truth`` (this frame's rows of ``parameters.npz``), ``vertices``
            ``(n_full, 3) float32`` colour camera frame, ``mask`` (h, w) bool (face pixels of
            the colour image), ``stats``.
        """
        from ..geometry.camera import Pose
        from ..geometry.silhouette import silhouette_vertices
        from .frame import Frame
        from .synth_frames_sensor import color_sensor, sensed_depth

        o, inp = self.options, self.inputs
        pose: Pose = p["pose"]
        V = V_full if inp.level_to_full is None else V_full[inp.level_to_full]
        A = self._albedo(p["albedo_coeffs"])
        Vc = pose.apply(V)
        occ = np.full((4, 3), np.nan)
        V_all, A_all = V, A
        if o.occluder.enabled:
            occ = self._occluder(Vc)
            V_all = np.vstack([V, pose.inverse().apply(occ)])
            A_all = np.vstack([A, np.tile(o.occluder.color, (4, 1))])
        # colour: shaded render, then the sensor
        col = self._color.render(V_all, pose, albedo=A_all, coeffs=p["sh"], background=o.color.background)
        rgb = color_sensor(col.color, rngs["color"], noise=o.color.noise)
        mask = np.zeros(self.color_camera.shape, bool).reshape(-1)
        mask[col.pixels[col.hit_face < len(inp.F)]] = True
        # depth: cast in the depth camera, holes, disparity noise and quantisation
        dep = self._depth.cast(V_all, self._to_depth.compose(pose))
        depth = sensed_depth(dep, rngs["depth"], o.depth, edge_px=self.edge_px)
        # landmarks: 49 inner vertices + 17 silhouette vertices, projected, visible only; or 17 fixed
        # vertices projected hidden or not (a 3-D annotation gives every point of its vertex list)
        visible = self._vis.visible_vertices(V, pose)
        if o.landmarks.contour == "fixed":
            contour = np.asarray(inp.contour_fixed, dtype=np.int64)
        else:
            contour = silhouette_vertices(Vc, col.vertex_normals[: self.n], visible, inp.semantics.contours,
                                          grazing_cos=o.landmarks.grazing_cos)
        inner = np.where(visible[self._landmark_idx], self._landmark_idx, -1)
        uv, idx = project_landmarks(self.color_camera, Vc, np.concatenate([inner, contour]))
        if o.occluder.enabled and o.occluder.hides_landmarks:
            hidden = _inside_convex(np.nan_to_num(uv, nan=-1e9), self.color_camera.project(occ))
            uv[hidden] = np.nan
            idx[hidden] = -1
        noisy = uv + rngs["landmarks"].normal(0.0, o.landmarks.noise_px * o.scale, uv.shape)
        noisy[~self.color_camera.inside(noisy)] = np.nan
        frame = Frame(rgb=rgb, depth=depth, color_camera=self.color_camera, depth_camera=self.depth_camera,
                      depth_to_color=self.depth_to_color, landmarks=noisy, landmark_scheme=SCHEME,
                      landmark_contour=o.landmarks.contour, index=index,
                      timestamp=timestamp, source=source, max_missing_landmarks=1.0)
        full_idx = idx if inp.level_to_full is None else np.where(idx >= 0, inp.level_to_full[np.maximum(idx, 0)], -1)
        truth = {"alpha": p["alpha"], "beta": p["beta"], "albedo_coeffs": p["albedo_coeffs"], "sh": p["sh"],
                 "R": pose.R, "t": pose.t, "angles_deg": p["angles_deg"], "head_centre_cam": p["head_centre_cam"],
                 "landmark_vertices": full_idx, "landmarks_true": uv, "landmarks": noisy, "occluder_cam": occ}
        n_hit = len(dep.pixels)
        stats = {"depth_kept": float(np.isfinite(depth).sum() / max(n_hit, 1)),
                 "landmarks_missing": int(np.isnan(noisy[:, 0]).sum())}
        return {"frame": frame, "truth": truth, "vertices": pose.apply(V_full).astype(np.float32), "mask":
                mask.reshape(self.color_camera.shape), "stats": stats}
