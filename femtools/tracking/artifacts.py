"""The ``track`` stage's artifact contract: its file names and :func:`read_track`.

Layout of an output::

    OUT/track.json          the record (marker): summary, identity, level, gaps, the inputs
    OUT/tracks.npz          per-frame arrays (keys in :data:`TRACK_KEYS`, shapes in docs/tracking.md)
    OUT/frames.jsonl        one JSON object per frame (FrameTrack.record): parameters, status,
                            energies, timings
    OUT/options.json        provenance
    OUT/meshes/NNNNNN.ply   optional: the posed mesh of each fitted frame (colour camera, mm)
    OUT/track.glb           the rig at the track's identity with the track as a glTF animation
                            (morph weights and head pose per frame: femtools.tracking.track_glb)
    OUT/overlay.mp4 | .gif  the fit drawn over the RGB (MP4 with imageio-ffmpeg, else GIF)
    OUT/qa/index.html       the report: trajectories, residuals, timings, overlay frames, the 3-D view

Other code reads an output only through :func:`read_track`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["TRACK_FILES", "TRACK_JSON", "TRACK_KEYS", "mesh_name", "TrackOutput", "read_track"]

TRACK_FILES = {"record": "track.json", "arrays": "tracks.npz", "frames": "frames.jsonl", "options": "options.json",
               "meshes": "meshes", "glb": "track.glb", "report": "qa/index.html", "video_mp4": "overlay.mp4", "video_gif": "overlay.gif"}
#: the stage's marker
TRACK_JSON = TRACK_FILES["record"]
#: keys every ``tracks.npz`` holds (``albedo_coeffs`` too when the build has albedo)
TRACK_KEYS = ("frame", "status", "gap", "R", "rotvec", "t", "beta", "sh", "landmark_rms_px", "depth_rms_mm",
              "depth_fraction", "n_landmarks", "n_depth_pairs", "iterations", "energy", "timings_ms", "alpha",
              "identity_frames")


def mesh_name(frame: int) -> str:
    """``meshes/000012.ply``."""
    return f"{TRACK_FILES['meshes']}/{int(frame):06d}.ply"


@dataclass(frozen=True)
class TrackOutput:
    """A ``femtools track`` output as read back by :func:`read_track`.

    Attributes
    ----------
    directory : Path
    meta : dict
        ``track.json``.
    arrays : dict of str -> ndarray
        ``tracks.npz``.
    frames : list of dict
        ``frames.jsonl``, one dict per frame.
    video : Path or None
    meshes : list of Path
    """

    directory: Path
    meta: dict
    arrays: dict
    frames: list
    video: Path | None
    meshes: list

    @property
    def summary(self) -> dict:
        return self.meta.get("summary", {})


def read_track(directory: str | os.PathLike) -> TrackOutput:
    """Read and check a ``femtools track`` output.

    Raises
    ------
    InputError
        Naming the folder when it is not a track output, or the file that is missing or bad.
    """
    from ..stage import open_output

    d, meta = open_output(directory, TRACK_JSON, "track")
    p = d / TRACK_FILES["arrays"]
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(p, f"missing or not a readable .npz ({exc})") from None
    missing = [k for k in TRACK_KEYS if k not in arrays]
    if missing:
        raise InputError(p, f"lacks {', '.join(missing)}")
    n = len(arrays["frame"])
    jl = d / TRACK_FILES["frames"]
    try:
        lines = [json.loads(s) for s in jl.read_text(encoding="utf-8").splitlines() if s.strip()]
    except (OSError, ValueError) as exc:
        raise InputError(jl, f"missing or not JSON lines ({exc})") from None
    if len(lines) != n:
        raise InputError(jl, f"has {len(lines)} lines for {n} frames in {TRACK_FILES['arrays']}")
    video = next((d / TRACK_FILES[k] for k in ("video_mp4", "video_gif") if (d / TRACK_FILES[k]).is_file()), None)
    meshes = sorted((d / TRACK_FILES["meshes"]).glob("*.ply")) if (d / TRACK_FILES["meshes"]).is_dir() else []
    return TrackOutput(directory=d, meta=meta, arrays=arrays, frames=lines, video=video, meshes=meshes)
