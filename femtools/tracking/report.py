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
- :func:`track_report`: the page.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..geometry.rotations import matrix_rotvec

__all__ = ["trajectory_figure", "residual_figure", "OverlayVideo", "overlay_image", "track_report", "video_backend"]

_STATUS_RGB = {"tracked": (40, 200, 60), "reinit": (255, 150, 0), "lost": (230, 30, 30)}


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
    """

    def __init__(self, directory: Path, fps: float, backend: str | None = None):
        self.backend = backend or video_backend()
        self.path = Path(directory) / f"overlay.{self.backend}"
        self.fps = float(fps)
        self.n = 0
        self._writer = None
        self._gif: list = []

    def add(self, image: np.ndarray) -> None:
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


def track_report(summary: dict, arrays: dict, identity: dict, snapshots: list, *, video: str | None = None,
                 gaps=(), bad_frames=()):
    """The ``femtools track`` report (:class:`femtools.reporting.Report`)."""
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
    if video:
        rep.add_link(f"overlay video ({video})", f"../{video}")
    for name, png, caption in snapshots:
        rep.add_image(name, png, caption)
    return rep


def png_of(image: np.ndarray) -> bytes:
    """PNG bytes of a ``uint8`` image."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()
