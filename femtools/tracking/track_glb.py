"""``track.glb``: the tracked person's rig with the track as a glTF animation.

The rig is ``fit.glb``'s (:func:`femtools.mesh.gltf.model_rig` at the track's identity ``alpha``,
full resolution, exact expression morph targets, metres) with the model atlas's UVs per face corner
(split at its seams, as ``fit.glb``), textured with the track's fused texture when one was made
(``texture.png``, :mod:`~femtools.tracking.texture_fuse`: its level's atlas shares the full atlas's
texture image), else with the PCA albedo of the track's albedo coefficients baked in that atlas. The animation holds, for every frame
tracked (status ``tracked`` or ``reinit``; lost frames are left out and interpolated across),
the morph weights ``beta - mu_beta`` and the head pose as the mesh node's rotation and
translation (glTF camera axes, the colour camera at the origin), at the frames' timestamps in
seconds from the first (frame numbers over the video's rate when a source has no timestamps).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["write_track_glb", "animated_frames"]


def animated_frames(result) -> list:
    """The frames of a :class:`~femtools.tracking.track.TrackResult` the animation holds (module docstring)."""
    return [f for f in result.frames if f.fitted and f.status != "lost" and np.isfinite(f.beta).all()
            and np.isfinite(f.R).all()]


def _times(frames, stamps: dict, fps: float) -> np.ndarray:
    """Seconds of each frame: its timestamp when every frame has one, else frame number / fps."""
    ts = [stamps.get(f.frame) for f in frames]
    if all(t is not None for t in ts) and np.all(np.diff(ts) > 0):
        return np.asarray(ts, dtype=np.float64)
    return np.array([f.frame for f in frames], dtype=np.float64) / fps


def _texture(build, coeffs):
    """The albedo texture ``(h, w, 3)`` of the track's coefficients, or None (no uv stage or albedo)."""
    from ..stage import BUILD_DIRS

    uv_dir = Path(build) / BUILD_DIRS["uv"]
    if coeffs is None or not (uv_dir / "uv.json").is_file():
        return None
    from ..transfer.sample import albedo_textures
    from ..uv.artifacts import read_uv

    return albedo_textures(read_uv(uv_dir), np.asarray(coeffs)[None])[0]


def _atlas(build_dir, model):
    """``(uv, faces_uv)`` of the build's model atlas per face corner, or ``(None, None)`` without a uv stage."""
    from ..stage import BUILD_DIRS
    from ..uv.artifacts import read_model_uv

    uv_dir = Path(build_dir) / BUILD_DIRS["uv"]
    if not (uv_dir / "uv.json").is_file():
        return None, None
    atlas = read_model_uv(uv_dir, model.n_vertices, atlas=True, faces=model.faces)
    return atlas.uv, atlas.faces_uv


def write_track_glb(path, build_dir, result, stamps: dict, camera=None, fps: float = 10.0, texture=None):
    """Write ``track.glb`` (module docstring), atomically.

    Parameters
    ----------
    path : path-like
    build_dir : path-like
        The build the track used (its full model, UVs and texture maps are read).
    result : TrackResult
    stamps : dict of int -> float or None
        Timestamp (s) of each frame number.
    camera : Camera, optional
        The colour camera (a glTF camera at the origin).
    fps : float
        Frame rate for a source without timestamps.
    texture : path-like, optional
        The track's fused texture (a PNG in the model atlas); default: the PCA albedo of the track's
        coefficients.

    Returns
    -------
    GlbInfo or None
        None when no frame was tracked (nothing to animate).
    """
    from ..fitting.rig_export import full_rig_inputs
    from ..mesh.gltf import Animation, Pose, model_rig, write_glb

    frames = animated_frames(result)
    if not frames:
        return None
    model, _ = full_rig_inputs(build_dir, "`femtools track`")
    uv, faces_uv = _atlas(build_dir, model)
    rig = model_rig(model, result.identity.alpha, frames[0].beta)
    tex = None if uv is None else texture if texture is not None else _texture(build_dir,
                                                                              result.identity.albedo_coeffs)
    anim = Animation(times=_times(frames, stamps, fps), weights=np.stack([f.beta for f in frames]) - rig.beta_reference,
                     R=np.stack([f.R for f in frames]), t=np.stack([f.t for f in frames]), name="track")
    return write_glb(path, rig, uv=uv if tex is not None else None, faces_uv=faces_uv if tex is not None else None,
                     texture=tex, pose=Pose(frames[0].R, frames[0].t),
                     camera=camera, animation=anim,
                     extras={"kind": "track", "alpha": np.asarray(result.identity.alpha).tolist(),
                             "frames": [int(f.frame) for f in frames], "level": result.level})
