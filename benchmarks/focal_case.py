"""Synthetic colour-only photos of known focal length, for ``bench_focal.py`` and
``tests/test_fitting_focal.py``.

A photo is what ``femtools synth-frames`` renders (its face and light draws,
:mod:`femtools.rgbd.synth_frames_sample`; its head pose, shading, silhouette contour landmarks and
landmark projection, :mod:`femtools.rgbd.synth_frames_render`), but in a camera of our choosing
(``synth-frames`` renders the Kinect's) and without depth. The face size in the image is set by
the distance: the head centre at ``z = f W / face_px`` with ``W`` the mean face's width between
its outermost contour landmarks, mm.
"""

from __future__ import annotations

import numpy as np


def face_width_mm(inputs) -> float:
    """Width of the mean face between the front vertices of its outer contour lines, mm."""
    m = inputs.model
    V = m.synthesize(m.mu_alpha, m.mu_beta)
    V = V if inputs.level_to_full is None else V[inputs.level_to_full]
    front = np.array([c[0] for c in inputs.semantics.contours])
    return float(np.ptp(V[front, 0]))


def photo_camera(focal_px: float, width: int = 640, height: int = 480):
    """A camera of focal ``focal_px`` (fx = fy) with the principal point at the image centre."""
    from femtools.geometry.camera import Camera

    return Camera(fx=focal_px, fy=focal_px, cx=(width - 1) / 2, cy=(height - 1) / 2, width=width, height=height)


def render_photo(inputs, camera, *, yaw_deg: float, face_px: float, seed: int, noise_px: float = 0.0,
                 pitch_deg: float = 0.0):
    """One colour-only photo and its truth.

    Parameters
    ----------
    inputs : femtools.rgbd.synth_frames.BuildInputs
        :func:`femtools.rgbd.synth_frames.read_build` of a build.
    camera : Camera
        The true camera.
    yaw_deg, pitch_deg : float
        Head turn (synth-frames' convention).
    face_px : float
        Face width in the image at yaw 0, px.
    seed : int
        Face, light and landmark-noise draws.
    noise_px : float
        Landmark noise standard deviation, px (of this image).

    Returns
    -------
    frame : Frame
        Depth all NaN, landmarks ``inner49_contour17``.
    V_model : (n_full, 3) float64
        True full-resolution vertices, mm, model frame.
    pose : Pose
        True model-to-camera pose.
    """
    from femtools.geometry.raycast import Renderer
    from femtools.geometry.silhouette import silhouette_vertices
    from femtools.rgbd.frame import Frame
    from femtools.rgbd.synth_frames_options import SynthFramesOptions
    from femtools.rgbd.synth_frames_render import SCHEME, project_landmarks
    from femtools.rgbd.synth_frames_sample import head_pose, sample_face, sample_light, streams

    o = SynthFramesOptions()
    rng = streams(seed, 1)[0]
    m = inputs.model
    face = sample_face(rng["face"], m, inputs.albedo.n_components, o.faces)
    light = sample_light(rng["light"], o.light)
    V_full = m.synthesize(face["alpha"], face["beta"])
    V = V_full if inputs.level_to_full is None else V_full[inputs.level_to_full]
    mean = m.synthesize(m.mu_alpha, m.mu_beta)
    centre = (mean if inputs.level_to_full is None else mean[inputs.level_to_full]).mean(axis=0)
    z = camera.fx * face_width_mm(inputs) / float(face_px)
    pose = head_pose(pitch_deg, yaw_deg, 0.0, np.array([0.0, 0.0, z]), centre)
    ren = Renderer(camera, inputs.F)
    col = ren.render(V, pose, albedo=inputs.albedo.synthesize(face["albedo_coeffs"]), coeffs=light["coeffs"],
                     background=o.color.background)
    Vc = pose.apply(V)
    visible = ren.visible_vertices(V, pose)
    lm = np.asarray(inputs.semantics.landmarks, np.int64)
    contour = silhouette_vertices(Vc, col.vertex_normals, visible, inputs.semantics.contours,
                                  grazing_cos=o.landmarks.grazing_cos)
    uv, _ = project_landmarks(camera, Vc, np.concatenate([np.where(visible[lm], lm, -1), contour]))
    uv = uv + rng["landmarks"].normal(0.0, noise_px, uv.shape)
    uv[~camera.inside(uv)] = np.nan
    frame = Frame(rgb=np.clip(col.color, 0, 1), depth=np.full(camera.shape, np.nan), color_camera=camera,
                  depth_camera=camera, landmarks=uv, landmark_scheme=SCHEME, source=f"photo(seed={seed})",
                  max_missing_landmarks=1.0)
    return frame, V_full, pose


def with_focal(frame, focal_px: float):
    """``frame`` with a wrong (or any) focal length in its camera: the fit's start."""
    from dataclasses import replace

    from femtools.geometry.camera import Camera

    c = frame.color_camera
    cam = Camera(fx=focal_px, fy=focal_px * c.fy / c.fx, cx=c.cx, cy=c.cy, width=c.width, height=c.height)
    return replace(frame, color_camera=cam, depth_camera=cam)
