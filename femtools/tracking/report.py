"""Figures, the overlay video and the HTML report of ``femtools track``.

- :func:`trajectory_figure`: the pose (rotation relative to the first fitted frame, degrees;
  translation, mm) and the first expression weights over the frame numbers, with re-initialised
  and lost frames marked;
- :func:`residual_figure`: the landmark and depth RMS and the per-frame tracking time;
- :class:`OverlayVideo`: each frame beside its fit (:func:`overlay_image`: the observed and the
  fitted landmarks on the RGB; the fitted mesh, shaded with the identity's albedo under the
  frame's lighting, over the RGB), with a status border (green tracked, orange re-initialised,
  red lost); MP4 through imageio-ffmpeg when installed, else an animated GIF (Pillow, 128-colour
  palette frames kept until the end);
- :func:`track_scene`: the 3-D view (:class:`femtools.reporting.viewer3d.Scene`): the tracked
  level's mesh at the track's identity, coloured by its albedo, animated by the per-frame
  expression and pose at the frames' timestamps, in the colour camera's axes with its frustum;
  ``viewer/track.js`` keeps it in step with the overlay video;
- :func:`track_report`: the page.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..geometry.rotations import matrix_rotvec

__all__ = ["trajectory_figure", "residual_figure", "OverlayVideo", "overlay_image", "track_report", "track_scene",
           "video_backend", "VIEW_MAX_VERTICES", "TRACK_JS"]

_STATUS_RGB = {"tracked": (40, 200, 60), "reinit": (255, 150, 0), "lost": (230, 30, 30)}
#: the 3-D view's finest level: its float32 expression targets (n x K_exp x 3 x 4 bytes, base64 4/3)
#: stay a few MB up to here (4000 vertices, the paper's 25 targets: 1.6 MB); a finer tracked level is shown on
#: the finest pyramid level at or below it
VIEW_MAX_VERTICES = 4500
#: the report script keeping the 3-D view and the overlay video in step
TRACK_JS = Path(__file__).resolve().parents[1] / "reporting" / "viewer" / "track.js"


def _fig(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, facecolor="white")
    return buf.getvalue()


def _marks(ax, frames, status):
    for code, colour in ((1, "orange"), (2, "red")):
        for f in frames[status == code]:
            ax.axvline(f, color=colour, lw=0.8, alpha=0.6)


def trajectory_figure(arrays: dict, n_beta: int = 6) -> bytes:
    """Pose and expression trajectories over the frame numbers (PNG)."""
    f, st = arrays["frame"], arrays["status"]
    R, t, beta = arrays["R"], arrays["t"], arrays["beta"]
    fitted = np.isfinite(t).all(axis=1)
    ang = np.full((len(f), 3), np.nan)
    if fitted.any():
        R0 = R[np.flatnonzero(fitted)[0]]
        ang[fitted] = np.degrees([matrix_rotvec(Ri @ R0.T) for Ri in R[fitted]])
    fig = _fig(11.0, 3.2)
    axes = fig.subplots(1, 3)
    for ax, data, labels, title, unit in (
            (axes[0], ang, ("x", "y", "z"), "rotation since the first frame", "deg (rotation vector)"),
            (axes[1], t, ("x", "y", "z"), "translation", "mm"),
            (axes[2], beta[:, :n_beta], [f"beta {k}" for k in range(min(n_beta, beta.shape[1]))],
             "expression weights", "")):
        for k, lab in enumerate(labels):
            ax.plot(f, data[:, k], lw=1.3, label=lab)
        _marks(ax, f, st)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("frame", fontsize=9)
        ax.set_ylabel(unit, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, frameon=False)
    return _png(fig)


def residual_figure(arrays: dict) -> bytes:
    """Landmark RMS, depth RMS and tracking time per frame (PNG)."""
    f, st = arrays["frame"], arrays["status"]
    tm = arrays["timings_ms"]
    fig = _fig(11.0, 3.0)
    axes = fig.subplots(1, 3)
    for ax, y, title, unit in ((axes[0], arrays["landmark_rms_px"], "landmark RMS", "px"),
                               (axes[1], arrays["depth_rms_mm"], "depth RMS (visible vertices)", "mm"),
                               (axes[2], tm[:, -1], "tracking time", "ms per frame")):
        ax.plot(f, y, lw=1.3, marker="o" if len(f) <= 60 else None, ms=2.5)
        _marks(ax, f, st)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("frame", fontsize=9)
        ax.set_ylabel(unit, fontsize=9)
        ax.grid(True, alpha=0.3)
    return _png(fig)


def video_backend() -> str:
    """``"mp4"`` when imageio-ffmpeg is installed, else ``"gif"``."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return "gif"
    return "mp4"


def _dots(u8, L, colour):
    h, w = u8.shape[:2]
    L = np.asarray(L)[np.isfinite(L).all(axis=1)]
    c = np.clip(np.round(L).astype(int), 0, [w - 1, h - 1])
    u8[c[:, 1], c[:, 0]] = colour


def overlay_image(frame, ft, rig, *, renderer=None, max_width: int = 480, crop: bool = False) -> np.ndarray:
    """One frame and its fit side by side, ``(h', 2 w', 3) uint8``: left the RGB with the observed
    landmarks (yellow) and the fitted model's landmark vertices projected (red); right the fitted
    mesh, shaded with the identity's albedo under the frame's lighting, over the RGB; a status
    border (module docstring). Scaled down by a whole factor to at most ``max_width`` px wide in
    all; with ``crop``, the face's box (its landmarks grown by half their extent), scaled up by a
    whole factor to at least 480 px wide in all."""
    from ..geometry.camera import Pose
    from ..geometry.raycast import Renderer
    from ..geometry.sh import ambient_directional

    rgb = np.array(frame.rgb, dtype=np.float64)
    h, w = rgb.shape[:2]
    fit = rgb.copy()
    model_lm = None
    if ft.fitted and rig is not None:
        r = renderer or Renderer(frame.color_camera, rig.faces, nthreads=1)
        albedo = rig.albedo if rig.albedo is not None else np.full((rig.n, 3), 0.7)
        sh = ft.sh if np.isfinite(ft.sh).all() else ambient_directional(0.5, (0, 0, -1), 0.5, 1)
        S = rig.shape(ft.beta)
        out = r.render(S, Pose(ft.R, ft.t), albedo=albedo, coeffs=sh)
        flat = fit.reshape(-1, 3)
        flat[out.pixels] = 0.15 * flat[out.pixels] + 0.85 * np.clip(out.hit_color, 0.0, 1.0)
        model_lm = frame.color_camera.project(S[rig.landmarks] @ ft.R.T + ft.t)
    left = (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    right = (np.clip(fit, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if frame.landmarks is not None:
        _dots(left, frame.landmarks, (255, 255, 0))
    if model_lm is not None:
        _dots(left, model_lm, (255, 40, 40))
    x0, x1, y0, y1 = 0, w, 0, h
    if crop and frame.landmarks is not None and np.isfinite(frame.landmarks).all(axis=1).any():
        L = np.asarray(frame.landmarks)
        L = L[np.isfinite(L).all(axis=1)]
        lo, hi = L.min(axis=0), L.max(axis=0)
        pad = 0.5 * (hi - lo).max() + 4
        x0, y0 = (np.maximum(np.floor(lo - pad), 0)).astype(int)
        x1, y1 = int(min(np.ceil(hi[0] + pad), w)), int(min(np.ceil(hi[1] + pad), h))
    both = np.concatenate([left[y0:y1, x0:x1], right[y0:y1, x0:x1]], axis=1)
    b = max(1, (x1 - x0) // 80)
    colour = _STATUS_RGB.get(ft.status, (128, 128, 128))
    both[:b], both[-b:], both[:, :b], both[:, -b:] = colour, colour, colour, colour
    if crop:
        k = int(np.ceil(480 / max(both.shape[1], 1)))
        return np.repeat(np.repeat(both, k, axis=0), k, axis=1) if k > 1 else both
    step = int(np.ceil(both.shape[1] / max_width))
    return both[::step, ::step] if step > 1 else both


class OverlayVideo:
    """Overlay frames written one by one to ``OUT/overlay.mp4`` or ``overlay.gif`` (module docstring).

    Parameters
    ----------
    directory : Path
        Where the video goes (the stage's temporary folder).
    fps : float
    backend : {"mp4", "gif"} or None
        None: :func:`video_backend`.

    Attributes
    ----------
    frames : list of int
        The frame number of each video frame, in order (when :meth:`add` is given it): the 3-D
        view maps the video's time ``i / fps`` to frame ``frames[i]``.
    """

    def __init__(self, directory: Path, fps: float, backend: str | None = None):
        self.backend = backend or video_backend()
        self.path = Path(directory) / f"overlay.{self.backend}"
        self.fps = float(fps)
        self.n = 0
        self._writer = None
        self._gif: list = []
        self.frames: list[int] = []

    def add(self, image: np.ndarray, frame: int | None = None) -> None:
        """Append ``image`` ``(h, w, 3) uint8`` (of frame number ``frame``) to the video."""
        if frame is not None:
            self.frames.append(int(frame))
        if self.backend == "mp4":
            if self._writer is None:
                import imageio.v2 as iio

                self._writer = iio.get_writer(self.path, fps=self.fps, codec="libx264", macro_block_size=2)
            self._writer.append_data(image)
        else:
            from PIL import Image

            # palette images are ~1/3 of RGB in memory; the GIF is assembled at the end
            self._gif.append(Image.fromarray(image).quantize(colors=128))
        self.n += 1

    def close(self) -> Path | None:
        if self.n == 0:
            return None
        if self._writer is not None:
            self._writer.close()
        elif self._gif:
            self._gif[0].save(self.path, save_all=True, append_images=self._gif[1:],
                              duration=max(20, int(round(1000.0 / self.fps))), loop=0)
            self._gif.clear()
        return self.path


def view_level(fb, name: str):
    """The level the 3-D view shows: the tracked level ``name`` up to :data:`VIEW_MAX_VERTICES`
    vertices, else the finest pyramid level at or below it (read from the build then)."""
    lvl = fb.level(name)
    if lvl.n_vertices <= VIEW_MAX_VERTICES:
        return lvl
    from ..fitting.build import load_fit_build
    from ..pyramid.artifacts import read_pyramid
    from ..stage import BUILD_DIRS

    fits = sorted((int(k) for k in read_pyramid(fb.directory / BUILD_DIRS["decimate"]).levels
                   if int(k) <= VIEW_MAX_VERTICES), reverse=True)
    if not fits:
        return lvl
    key = str(fits[0])
    return fb.levels[key] if key in fb.levels else load_fit_build(fb.directory, levels=[key]).level(key)


def _seconds(frames: np.ndarray, stamps: dict | None, fps: float) -> np.ndarray:
    """Seconds of each frame from the first: the timestamps when every frame has one and they
    increase, else frame number / ``fps`` (track.glb's rule, :mod:`.track_glb`)."""
    ts = [None if stamps is None else stamps.get(int(f)) for f in frames]
    if all(t is not None for t in ts) and np.all(np.diff(np.asarray(ts, dtype=np.float64)) > 0):
        s = np.asarray(ts, dtype=np.float64)
    else:
        s = np.asarray(frames, dtype=np.float64) / float(fps)
    return s - s[0]


def track_scene(level, arrays: dict, stamps: dict | None = None, camera=None, *, video: OverlayVideo | None = None,
                fps: float = 10.0):
    """The track's 3-D view: the sequence played on ``level`` (module docstring).

    Frame ``f`` shows ``base + sum_j (beta_f - mu_beta)_j T_j`` posed ``R_f x + t_f`` (colour
    camera axes, mm), with ``base``, ``T`` the exact float64 rig of the identity ``alpha``
    (:func:`femtools.mesh.gltf.model_rig`): what ``BilinearModel.synthesize(alpha, beta_f)`` is.
    Lost frames (and frames without a finite fit) are left out: the view holds the last tracked
    frame through them, as the viewer holds every frame until the next one's time.

    Parameters
    ----------
    level : FitLevel
        The level shown (:func:`view_level`).
    arrays : dict
        ``tracks.npz``'s arrays (``frame``, ``status``, ``R``, ``t``, ``beta``, ``alpha``, optional
        ``albedo_coeffs``).
    stamps : dict of int -> float or None, optional
        Timestamp (s) of each frame number.
    camera : Camera, optional
        The colour camera (drawn as a frustum; "view from camera" looks through it).
    video : OverlayVideo, optional
        The overlay video, when an MP4 whose frames were recorded: its frame -> view frame map.
    fps : float
        Frame rate for frames without timestamps.

    Returns
    -------
    Scene or None
        None when no frame was tracked.
    """
    from ..fitting.appearance_linear import albedo_vertices
    from ..mesh.gltf import model_rig
    from ..reporting.viewer3d import Scene
    from .tracker import STATUSES

    R, t, beta = (np.asarray(arrays[k], dtype=np.float64) for k in ("R", "t", "beta"))
    keep = (np.asarray(arrays["status"]) != STATUSES.index("lost")) & np.isfinite(R).all(axis=(1, 2)) \
        & np.isfinite(t).all(axis=1) & np.isfinite(beta).all(axis=1)
    if not keep.any():
        return None
    frames = np.asarray(arrays["frame"], dtype=np.int64)[keep]
    rig = model_rig(level.model, arrays["alpha"])
    colors = None
    if level.albedo is not None:
        colors = np.clip(albedo_vertices(level.albedo, arrays.get("albedo_coeffs")), 0.0, 1.0)
    scene = Scene(up=(0.0, -1.0, 0.0), front=(0.0, 0.0, -1.0))
    scene.add_mesh("face", rig.base, rig.faces, colors=colors, color=None if colors is not None else "#c8b4a0")
    # float32 targets: each T_j is a whole face (hundreds of mm), so float16's relative 5e-4 would
    # miss the 1e-3 mm check by far; float32 rounds to ~1e-5 mm, and VIEW_MAX_VERTICES keeps it small
    scene.set_animation("face", _seconds(frames, stamps, fps), rig.targets, beta[keep] - rig.beta_reference,
                        R=R[keep], t=t[keep], precision="float32")
    if camera is not None:
        # the frustum reaches the face (its median depth)
        scene.set_camera(camera.K, camera.width, camera.height, frustum_mm=max(abs(float(np.median(t[keep, 2]))), 50.0))
    if video is not None and video.backend == "mp4" and video.n and len(video.frames) == video.n:
        # video frame i (shown from i / fps) -> the view frame held at its frame number
        index = np.clip(np.searchsorted(frames, np.asarray(video.frames), side="right") - 1, 0, None)
        scene.add_array("video_index", index, dtype="uint32")
        scene.add_array("video_fps", np.array([video.fps]), dtype="float32")
    return scene


def track_report(summary: dict, arrays: dict, identity: dict, snapshots: list, *, video: str | None = None,
                 gaps=(), bad_frames=(), scene=None, view_level_name: str | None = None):
    """The ``femtools track`` report (:class:`femtools.reporting.Report`), with the 3-D view
    ``scene`` (:func:`track_scene`, on level ``view_level_name``) when given."""
    from ..reporting.report import Report

    rep = Report("Expression tracking (paper III-B)")
    rep.add_paragraph("Identity and albedo fixed, pose and expression per frame from landmarks and depth "
                      "(rigid step on the upper face first), SH lighting per frame. Frames re-initialised from "
                      "their landmarks are marked orange, lost frames red.")
    rep.add_key_values(summary, caption="summary")
    rep.add_key_values({k: v for k, v in identity.items() if not isinstance(v, (list, dict))} |
                       {"frames": ", ".join(str(x) for x in identity.get("frames", []))}, caption="identity")
    if gaps:
        rep.add_table([{"first missing": a, "last missing": b, "frames": b - a + 1} for a, b in gaps],
                      caption="gaps in the frame numbers (tracked across)")
    if bad_frames:
        rep.add_table([dict(b) for b in bad_frames], caption="frames that could not be read (left out: gaps)")
    rep.add_image("trajectories", trajectory_figure(arrays), "pose and expression trajectories")
    rep.add_image("residuals", residual_figure(arrays), "landmark and depth RMS, time per frame")
    tm = arrays["timings_ms"]
    from .track import TIMING_KEYS

    rows = [{"step": k, "median ms": float(np.nanmedian(tm[:, i])) if np.isfinite(tm[:, i]).any() else None,
             "p95 ms": float(np.nanpercentile(tm[:, i], 95)) if np.isfinite(tm[:, i]).any() else None}
            for i, k in enumerate(TIMING_KEYS)]
    rep.add_table(rows, caption="per-frame timings (read: decoding the frame, not part of tracking)")
    if scene is not None:
        _add_view(rep, scene, view_level_name, video)
    if video:
        rep.add_link(f"overlay video ({video})", f"../{video}")
    for name, png, caption in snapshots:
        rep.add_image(name, png, caption)
    return rep


def _add_view(rep, scene, level_name, video) -> None:
    """The 3-D view's heading, note and viewer (track.js plays it with an MP4 overlay video)."""
    info = scene.summary()
    anim = info["animation"]
    size_mb = len(scene.to_js("track").encode()) / 1e6
    rep.add_heading("3-D view")
    synced = video is not None and str(video).endswith(".mp4") and "video_index" in info.get("arrays", {})
    rep.add_paragraph(
        f"The tracked sequence on level {level_name or '?'} ({info['meshes']['face']['vertices']} vertices): "
        f"{anim['frames']} frames, {anim['targets']} expression targets at the track's identity, the pose per "
        "frame, in the colour camera's axes (mm). Lost frames are left out: the view holds the last tracked "
        "frame through them. "
        + ("The overlay video above it drives the view (play, pause, seek); the view's time slider seeks the "
           "video." if synced else "Play it with its own button and time slider.")
        + f" Scene data: {size_mb:.2f} MB.")
    rep.add_viewer("track", scene, caption="drag to orbit, scroll to zoom", scripts=[TRACK_JS])


def png_of(image: np.ndarray) -> bytes:
    """PNG bytes of a ``uint8`` image."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()
