"""``femtools track BUILD SEQUENCE OUT``: expression tracking of one RGB-D sequence (paper III-B).

Steps: ``read`` (the build's levels, the sequence and its landmarks), ``identity`` (K keyframes
when asked; the first-frame identity is fitted by the tracker on the first trackable frame),
``track`` (every frame; optional meshes and the overlay video are written as frames go),
``write`` (``tracks.npz``, ``frames.jsonl``, ``track.json``) and ``report``. A sequence without
landmarks (none given) gets them from the detector on the way (:mod:`.detect_on_the_way`): they are
written to ``landmarks.csv`` with the detector's name and versions, and ``track.json`` records
``"landmarks"``: detected, searches, box reuses, detections per second. Files and reader:
:mod:`.artifacts`. The output folder is swapped in whole when the stage finishes.

A track whose status is not ``ok`` (:data:`~.track.TRACK_STATUSES`: ``failed``, too few frames
fitted; ``stopped`` at an unreadable frame with ``bad_frames="stop"``) is written all the same,
with its status and reason in ``track.json``; the CLI then exits with :data:`EXIT_STATUS`.

:func:`track_job` is the entry point of ``femtools batch``: one manifest job, a loaded build.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..atomic import json_ready, write_bytes, write_json, write_text
from ..fitting.build import BUILD_FOLDERS
from ..stage import StageResult, run_stage
from .artifacts import TRACK_FILES, TRACK_JSON, mesh_name
from .options import TrackOptions

__all__ = ["TrackStageResult", "track_stage", "track_job", "STEPS", "EXIT_STATUS", "MAX_WARNED_BAD_FRAMES"]

STEPS = ("read", "identity", "track", "write", "report")
#: exit status of ``femtools track`` by the track's status: as ``femtools fit``'s, 4 when the output
#: was written but is not a usable result (a diverged fit), 2 when bad input stopped it (a frame
#: that cannot be read), 5 when the identity's whole fit was unreliable (as fit's), 0 for a track
EXIT_STATUS = {"ok": 0, "failed": 4, "stopped": 2, "unreliable": 5}
#: the landmarks found on the way (module docstring)
LANDMARKS_FILE = "landmarks.csv"
#: bad frames warned one by one; the rest in one line (all are listed in track.json)
MAX_WARNED_BAD_FRAMES = 5


@dataclass(frozen=True)
class TrackStageResult(StageResult):
    """What :func:`track_stage` wrote (``out_dir``, ``seconds``, ``warnings`` from the base).

    Attributes
    ----------
    paths : dict of str -> Path
        ``record``, ``arrays``, ``frames``, ``options``, ``report``, ``video`` (or None),
        ``meshes`` (a folder or None).
    track : dict
        :meth:`TrackResult.summary`.
    """

    paths: dict
    track: dict

    def summary(self) -> dict:
        return {**self.track, "warnings": list(self.warnings)}

    @property
    def status(self) -> str:
        """The track's status (``ok``, ``failed``, ``stopped``)."""
        return self.track["status"]

    @property
    def reason(self) -> str:
        """Why the status is not ``ok`` (``""`` when it is)."""
        return self.track.get("reason", "")


def _fps(sequence) -> float:
    """Frame rate from the first two timestamps (10 when unknown), for the video."""
    try:
        a, b = sequence[0].timestamp, sequence[1].timestamp
        if a is not None and b is not None and b > a:
            return float(np.clip(1.0 / (b - a), 1.0, 60.0))
    except (IndexError, TypeError):
        pass
    return 10.0


def track_stage(build, sequence: str | os.PathLike, out_dir: str | os.PathLike, options: TrackOptions | None = None,
                *, landmarks: str | os.PathLike | None = None, camera=None,
                progress: Callable[..., None] | None = None) -> TrackStageResult:
    """Run ``femtools track`` (module docstring).

    Parameters
    ----------
    build : path-like or FitBuild
        A finished ``femtools build`` folder, or one already opened (``femtools batch`` opens it
        once per worker).
    sequence : path-like
        Any sequence :func:`.sequence.open_sequence` reads.
    out_dir : path-like
        Created or replaced as a whole; a non-empty folder that is not a track output is refused.
    options : TrackOptions, optional
    landmarks : path-like, optional
        A landmark file to use instead of the sequence's own.
    camera : Camera or CameraOverride, optional
        The colour camera replacing the source's (:mod:`femtools.rgbd.camera_options`).
    progress : callable(done, total, label), optional

    Raises
    ------
    InputError
        A build or sequence that cannot be read (naming the file), frames of changing size, no
        trackable frame. Nothing is written then.
    """
    from .detect_on_the_way import track_landmarks
    from .report import track_report, track_scene, view_level
    from .texture_fuse import TrackTexture
    from .track import _identity, track

    with run_stage("track", out_dir, options, TrackOptions, marker=TRACK_JSON, what="track output", steps=STEPS,
                   progress=progress) as run:
        o = run.options
        with run.step("read"):
            fb, seq = _read(run, build, sequence, landmarks, camera)
            marks = track_landmarks(seq, o) if landmarks is None else None
        with run.step("identity"):
            identity = _identity(fb, marks.searching(seq) if marks is not None else seq, o)
        outputs = _FrameOutputs(run, fb, seq)
        texture = TrackTexture(run, fb, len(seq))  # the fused texture (texture_fuse); refuses a build without uv
        with run.step("track"):
            result = track(fb, seq, o, identity=identity, on_frame=texture.chain(outputs), progress=progress, detector=marks)
            video_path = outputs.video.close() if outputs.video is not None else None
        with run.step("write"):
            summary, arrays = _write(run, result, fb.directory, sequence, video_path.name if video_path else None)
            texture_paths = texture.write(run)
            from .track_glb import write_track_glb

            glb = write_track_glb(run.tmp / TRACK_FILES["glb"], fb.directory, result, outputs.stamps, outputs.camera,
                                  _fps(seq), texture=run.tmp / "texture.png" if "texture" in texture_paths else None)
        with run.step("report"):
            shown = view_level(fb, result.level)
            scene = track_scene(shown, arrays, outputs.stamps, outputs.camera, video=outputs.video, fps=_fps(seq))
            run.write_report(track_report(summary, arrays, result.identity.summary(), outputs.snapshots,
                                          video=video_path.name if video_path else None, gaps=result.gaps,
                                          bad_frames=result.bad_frames, scene=scene, view_level_name=shown.name))
    paths = {k: run.final(TRACK_FILES[k]) for k in ("record", "arrays", "frames", "options", "report")}
    paths["video"] = run.final(video_path.name) if video_path else None
    paths.update(texture_paths)
    paths["meshes"] = run.final(TRACK_FILES["meshes"]) if o.meshes != "none" else None
    paths["glb"] = run.final(TRACK_FILES["glb"]) if glb is not None else None
    if "landmarks" in result.extra and result.extra["landmarks"].found:
        paths["landmarks"] = run.final(LANDMARKS_FILE)
    return TrackStageResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings), paths=paths,
                            track=summary)


def _read(run, build, sequence, landmarks, camera=None):
    """The ``read`` step: the build (only the levels the options use, unless already opened) and
    the sequence, recorded as the stage's inputs. Returns ``(FitBuild, FrameSequence)``."""
    from ..fitting.build import FULL, load_fit_build
    from ..rgbd.open import open_sequence

    o = run.options
    # the whole one-frame fit of the identity frame runs over every level
    levels = None if (o.identity == "first" and o.identity_source == "fit") else \
        [o.level] + ([FULL] if o.meshes == "full" else []) + \
        ([o.keyframe_level] if o.identity == "keyframes" and o.keyframe_level else [])
    fb = build if hasattr(build, "levels") else load_fit_build(build, levels=levels)
    seq = open_sequence(sequence, landmarks=landmarks, camera=camera)
    run.inputs.update({f"build_{p}": fb.directory / p for p in BUILD_FOLDERS if (fb.directory / p).is_dir()})
    run.inputs["sequence"] = sequence
    if landmarks is not None:
        run.inputs["landmarks"] = landmarks
    return fb, seq


class _FrameOutputs:
    """What the stage writes as frames are tracked (the ``on_frame`` of :func:`.track.track`):
    a mesh per fitted frame (``meshes``), the overlay video's frames (``video``, at most
    ``video_max_frames`` spread over the sequence) and three cropped overlay snapshots for the
    report.

    Parameters
    ----------
    run : the stage's run (:func:`femtools.stage.run_stage`)
        Its options and temporary folder.
    fb : FitBuild
    seq : FrameSequence

    Attributes
    ----------
    video : OverlayVideo or None
    snapshots : list of (str, bytes, str)
        Name, PNG and caption of each snapshot.
    """

    def __init__(self, run, fb, seq):
        from .report import OverlayVideo

        self.run, self.fb, self.o = run, fb, run.options
        self.video = OverlayVideo(run.tmp, _fps(seq)) if self.o.video else None
        n = len(seq)
        self.shown = set(np.linspace(0, n - 1, min(self.o.video_max_frames, n)).round().astype(int).tolist())
        self.snap_at = set(np.linspace(0, n - 1, min(3, n)).round().astype(int).tolist())
        self.snapshots, self._renderer = [], None
        self.stamps, self.camera = {}, None  # for track.glb's animation
        if self.o.meshes != "none":
            (run.tmp / TRACK_FILES["meshes"]).mkdir()

    def __call__(self, i, frame, ft, tracker) -> None:
        from ..mesh.ply import write_ply
        from .report import overlay_image, png_of

        o, video = self.o, self.video
        self.stamps[ft.frame], self.camera = frame.timestamp, frame.color_camera
        if o.meshes != "none" and ft.fitted:
            lvl = self.fb.full if o.meshes == "full" else tracker.level
            write_ply(self.run.tmp / mesh_name(ft.frame), ft.vertices(lvl.model, tracker.identity.alpha),
                      lvl.model.faces)
        if (video is not None and i in self.shown) or i in self.snap_at:
            r = self._renderer_for(frame, tracker)
            if video is not None and i in self.shown:
                video.add(overlay_image(frame, ft, tracker.rig, renderer=r), frame=ft.frame)
            if i in self.snap_at:
                img = overlay_image(frame, ft, tracker.rig, renderer=r, crop=True)
                self.snapshots.append((f"overlay_{ft.frame:06d}", png_of(img), f"frame {ft.frame}: {ft.status}"
                                       + (f" ({ft.reason})" if ft.reason else "")
                                       + "; the fit blended over the RGB, landmarks yellow"))

    def _renderer_for(self, frame, tracker):
        """The overlay's renderer, made again when the colour camera changes."""
        from ..geometry.raycast import Renderer

        r = self._renderer
        if r is None or r.camera != frame.color_camera:
            r = self._renderer = Renderer(frame.color_camera, tracker.level.model.faces, nthreads=1)
        return r


def _write(run, result, build_dir, sequence, video: str | None):
    """``tracks.npz``, ``frames.jsonl`` and ``track.json`` into ``run.tmp``; the warnings into
    ``run.warnings``. Returns ``(summary, arrays)``."""
    o = run.options
    arrays = result.arrays()
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_bytes(run.tmp / TRACK_FILES["arrays"], buf.getvalue())
    write_text(run.tmp / TRACK_FILES["frames"],
               "".join(json.dumps(json_ready(f.record()), allow_nan=False) + "\n" for f in result.frames))
    summary = result.summary()
    c = result.counts()
    if c["lost"]:
        run.warnings.append(f"{c['lost']} of {len(result.frames)} frames lost (flagged in frames.jsonl)")
    run.warnings.extend(_bad_frame_warnings(result.bad_frames, o.bad_frames))
    if result.gaps:
        run.warnings.append(f"{len(result.gaps)} gaps in the frame numbers "
                            f"({summary['missing_frames']} frames missing), tracked across")
    write_json(run.tmp / TRACK_JSON, json_ready({
        "status": result.status, "reason": result.reason, "summary": summary,
        "bad_frames": [{**b, "file": run.record(b["file"]) if b["file"] else None} for b in result.bad_frames],
        "identity": result.identity.summary(), "level": result.level,
        "n_vertices": result.n_vertices, "gaps": [list(g) for g in result.gaps],
        "build_dir": run.record(build_dir), "sequence": run.record(sequence), "video": video, "meshes": o.meshes,
        "warnings": run.warnings, "seconds": {**run.seconds, "elapsed": run.elapsed()},
        "landmarks": _write_landmarks(run, result)}))
    return summary, arrays


def _write_landmarks(run, result) -> dict:
    """``landmarks.csv`` of the landmarks found on the way; their record for ``track.json``."""
    marks = result.extra.get("landmarks")
    if marks is None:
        return {"detected": False}
    from ..rgbd.detect import landmark_comments
    from ..rgbd.landmarks2d import write_landmarks_csv

    found = marks.landmark_track()
    if found is not None:
        write_landmarks_csv(run.tmp / LANDMARKS_FILE, found, comments=landmark_comments(marks.info))
    return marks.record()


def _bad_frame_warnings(bad, policy: str) -> list[str]:
    """One warning per unreadable frame (the first :data:`MAX_WARNED_BAD_FRAMES`), then a count."""
    what = "skipped (a gap)" if policy == "skip" else "the track stopped there"
    out = [f"frame {b['frame']} unreadable, {what}: {b['file']}: {b['problem']}" for b in bad[:MAX_WARNED_BAD_FRAMES]]
    if len(bad) > MAX_WARNED_BAD_FRAMES:
        out.append(f"{len(bad) - MAX_WARNED_BAD_FRAMES} more unreadable frames skipped (all listed in track.json)")
    return out


def track_job(build, job: dict, out_dir: Path) -> dict:
    """One ``femtools batch`` job: track ``job["sequence"]`` into ``out_dir``.

    Parameters
    ----------
    build : FitBuild
        Opened once per worker (:func:`femtools.fitting.build.load_fit_build`).
    job : dict
        ``sequence`` (path), optional ``options`` (flat option names -> values or text, as
        ``--set``), ``landmarks`` (a landmark file) and the camera (``intrinsics``, ``fx``, ``fy``,
        ``cx``, ``cy``).
    out_dir : Path

    Returns
    -------
    dict
        :meth:`TrackStageResult.summary`.
    """
    from ..errors import InputError
    from ..options import build_options

    if not isinstance(job, dict) or "sequence" not in job:
        raise InputError("job", "a track job needs a 'sequence'")
    options = build_options(TrackOptions, dict(job.get("options") or {}))
    from ..rgbd.camera_options import CameraOverride

    return track_stage(build, job["sequence"], out_dir, options, landmarks=job.get("landmarks"),
                       camera=CameraOverride.from_job(job)).summary()
