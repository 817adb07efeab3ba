"""``track(build, sequence, options) -> TrackResult``: a whole sequence, offline (paper III-B).

The identity is fitted first (on the first trackable frame, or on K keyframes spread over the
sequence, :mod:`.keyframes`), then every frame goes through one :class:`~.tracker.Tracker`.
:class:`TrackResult` keeps every :class:`~.tracker.FrameTrack` and stacks them into arrays
(:meth:`TrackResult.arrays`, what ``tracks.npz`` holds).

A frame that cannot be read (``InputError`` from its reader: a corrupt PNG, a truncated depth
file) is skipped as a gap and listed in :attr:`TrackResult.bad_frames` (``bad_frames="skip"``),
or ends the track there with the frames before it kept (``"stop"``). :attr:`TrackResult.status`
says whether the track is usable: ``ok``; ``failed`` when no frame, or fewer than
``min_tracked_fraction`` of the sequence's frames, was fitted, or the identity's whole fit
(``identity_source="fit"``) diverged; ``stopped`` at a bad frame; ``unreliable`` when that fit was
(:mod:`femtools.fitting.checks`: a term dropped out, or the data disagree), every frame then
tracking an identity that may not be the person's.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import closing
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import InputError
from ..geometry.rotations import matrix_rotvec
from .detect_on_the_way import track_landmarks
from .identity import Identity
from .options import TrackOptions
from .tracker import STATUSES, Tracker

__all__ = ["TrackResult", "track", "ENERGY_TERMS", "TIMING_KEYS", "TRACK_STATUSES"]

#: energy blocks recorded per frame (NaN when a frame had none of a term)
ENERGY_TERMS = ("landmarks", "depth", "color", "prior_exp", "smooth_beta", "smooth_pose")
#: per-frame timings recorded, ms (``read``: waiting for the frame's decoding, not part of tracking)
TIMING_KEYS = ("read", "associate", "rigid", "solve", "lighting", "color", "total")
#: status of a whole track (module docstring)
TRACK_STATUSES = ("ok", "failed", "stopped", "unreliable")


@dataclass(frozen=True, eq=False)
class TrackResult:
    """A tracked sequence.

    Attributes
    ----------
    frames : tuple of FrameTrack
    identity : Identity
    level : str
        The level tracked.
    n_vertices : int
        Its vertex count.
    gaps : tuple of (int, int)
        Missing frame-number ranges of the source (tracked across).
    read_ms : tuple of float
        Decoding time of each frame (not part of the tracking time).
    identity_seconds : float
    source : str
    bad_frames : tuple of dict
        Frames that could not be read: ``frame`` (number), ``file``, ``problem``; not in
        :attr:`frames` (the next frame's ``gap`` counts them).
    n_source : int
        Frames the source lists (bad ones included, frames after a stop too).
    status : str
        One of :data:`TRACK_STATUSES`.
    reason : str
        Why the status is not ``ok`` (``""`` when it is).
    """

    frames: tuple
    identity: Identity
    level: str
    n_vertices: int
    gaps: tuple = ()
    read_ms: tuple = ()
    identity_seconds: float = 0.0
    source: str = ""
    extra: dict = field(default_factory=dict)
    bad_frames: tuple = ()
    n_source: int = 0
    status: str = "ok"
    reason: str = ""

    def counts(self) -> dict:
        """Frames per status."""
        return {s: sum(f.status == s for f in self.frames) for s in STATUSES}

    def tracking_seconds(self) -> float:
        """Seconds of per-frame tracking, the identity fit and frame decoding excluded."""
        return sum(f.timings.get("total", 0.0) for f in self.frames) / 1e3

    def fps(self) -> float:
        s = self.tracking_seconds()
        return len(self.frames) / s if s > 0 else float("nan")

    def arrays(self) -> dict:
        """Per-frame arrays (``tracks.npz``; keys and shapes in docs/tracking.md)."""
        N = len(self.frames)
        fr = self.frames
        K = fr[0].beta.shape[0] if N else 0
        nb = fr[0].sh.shape[0] if N else 4
        out = {
            "frame": np.array([f.frame for f in fr], np.int64),
            "status": np.array([STATUSES.index(f.status) for f in fr], np.int8),
            "gap": np.array([f.gap for f in fr], np.int64),
            "R": np.stack([f.R for f in fr]) if N else np.zeros((0, 3, 3)),
            "rotvec": np.stack([matrix_rotvec(f.R) if f.fitted else np.full(3, np.nan) for f in fr]) if N else np.zeros((0, 3)),
            "t": np.stack([f.t for f in fr]) if N else np.zeros((0, 3)),
            "beta": np.stack([f.beta for f in fr]) if N else np.zeros((0, K)),
            "sh": np.stack([f.sh if f.sh.shape[0] == nb else np.full((nb, 3), np.nan) for f in fr]) if N
            else np.zeros((0, nb, 3)),
            "landmark_rms_px": np.array([f.landmark_rms_px for f in fr]),
            "depth_rms_mm": np.array([f.depth_rms_mm for f in fr]),
            "depth_fraction": np.array([f.depth_fraction for f in fr]),
            "n_landmarks": np.array([f.n_landmarks for f in fr], np.int64),
            "n_depth_pairs": np.array([f.n_depth_pairs for f in fr], np.int64),
            "iterations": np.array([f.iterations for f in fr], np.int64),
            "energy": np.array([[f.energy.get(k, np.nan) for k in ENERGY_TERMS] for f in fr]).reshape(N, -1),
            "timings_ms": np.array([[self.read_ms[i] if i < len(self.read_ms) else np.nan] +
                                    [f.timings.get(k, np.nan) for k in TIMING_KEYS[1:]] for i, f in enumerate(fr)]
                                   ).reshape(N, -1),
            "alpha": np.asarray(self.identity.alpha),
            "identity_frames": np.array(self.identity.frames, np.int64),
        }
        if self.identity.albedo_coeffs is not None:
            out["albedo_coeffs"] = np.asarray(self.identity.albedo_coeffs)
        return out

    def summary(self) -> dict:
        """JSON-ready headline figures."""
        c = self.counts()
        fitted = [f for f in self.frames if f.fitted]

        def med(xs):
            return float(np.nanmedian(xs)) if len(xs) and np.isfinite(xs).any() else None
        total = [f.timings.get("total", 0.0) for f in self.frames]
        return {"status": self.status, **({"reason": self.reason} if self.reason else {}),
                "frames": len(self.frames), "tracked": c["tracked"], "reinit": c["reinit"], "lost": c["lost"],
                "bad_frames": len(self.bad_frames), "source_frames": self.n_source,
                "gaps": len(self.gaps), "missing_frames": int(sum(b - a + 1 for a, b in self.gaps)),
                "level": self.level, "vertices": self.n_vertices, "identity": self.identity.method,
                "identity_frames": [int(x) for x in self.identity.frames],
                "identity_seconds": round(self.identity_seconds, 3),
                "fps": round(self.fps(), 2) if np.isfinite(self.fps()) else None,
                "ms_per_frame_median": round(float(np.median(total)), 3) if total else None,
                "read_ms_median": round(float(np.median(self.read_ms)), 3) if self.read_ms else None,
                "landmark_rms_px_median": med(np.array([f.landmark_rms_px for f in fitted])),
                "depth_rms_mm_median": med(np.array([f.depth_rms_mm for f in fitted])),
                **({"landmarks": self.extra["landmarks"].summary()} if "landmarks" in self.extra else {})}


def _read_or_none(sequence, q: int):
    """Frame ``q``, or None when it cannot be read (the tracking loop deals with it by ``bad_frames``)."""
    try:
        return sequence[q]
    except InputError:
        return None


def _trackable(frame, min_landmarks: int) -> bool:
    from ..fitting.init import inner_landmarks

    if frame is None or frame.landmarks is None:
        return False
    try:
        return int(np.isfinite(inner_landmarks(frame)).all(axis=1).sum()) >= min_landmarks
    except InputError:
        return False


def keyframe_frames(sequence, k: int, min_landmarks: int = 6) -> list:
    """``k`` trackable frames spread evenly over ``sequence``: each chosen position, or the next
    trackable frame after it (frames are read once each at most)."""
    from .keyframes import select_keyframes

    n = len(sequence)
    chosen, used = [], set()
    for p in select_keyframes(n, k):
        q = p
        while q < n and (q in used or not _trackable(_read_or_none(sequence, q), min_landmarks)):
            q += 1
        if q < n:
            used.add(q)
            chosen.append(sequence[q])
    if not chosen:
        raise InputError(getattr(sequence, "source", "sequence"), f"no frame has {min_landmarks} valid inner "
                                                                  "landmarks: nothing to fit the identity on")
    return chosen


def _identity(build, sequence, o: TrackOptions) -> Identity | None:
    if o.identity == "first":
        return None  # the tracker fits it on the first trackable frame
    from .keyframes import fit_identity_keyframes

    level = build.level(o.keyframe_level or o.level)  # a finer level refines the keyframes' identity
    return fit_identity_keyframes(level, keyframe_frames(sequence, o.keyframes, o.lost.min_landmarks), o)


def track(build, sequence, options: TrackOptions | None = None, *, identity: Identity | None = None,
          progress: Callable[..., None] | None = None, on_frame: Callable | None = None,
          prefetch: bool = True, detector=None) -> TrackResult:
    """Track every frame of a sequence (module docstring).

    Parameters
    ----------
    build : FitBuild
    sequence : FrameSequence, sequence of Frame, or path-like
        A path is opened with :func:`.sequence.open_sequence`.
    options : TrackOptions or None
    identity : Identity or None
        Use this identity instead of fitting one.
    progress : callable(done, total, label), optional
    prefetch : bool
        Decode the next frame in a second thread while the current one is tracked (the
        per-frame ``read`` time is then the wait for it, else the decoding).
    on_frame : callable(position, frame, FrameTrack, tracker), optional
        Called after each frame (the stage writes meshes and video frames from it; the
        tracker's ``rig`` and ``identity`` are set once a frame was fitted).
    detector : TrackLandmarks, optional
        Landmarks found on the way (:mod:`.detect_on_the_way`); default: one when the sequence has
        no landmarks and ``options.detect`` allows (:func:`~.detect_on_the_way.track_landmarks`).
        Kept as :attr:`TrackResult.extra` ``["landmarks"]`` (its counts in the summary).

    Returns
    -------
    TrackResult
        With its ``status``: ``failed`` or ``stopped`` are results too (the frames tracked are kept).

    Raises
    ------
    InputError
        No frame could be fitted (none has enough landmarks, or every one before a stop was
        unreadable), or frames of changing size or out of order.
    """
    from ..rgbd.open import open_sequence
    from ..stage import resolve_options

    o = resolve_options(options, TrackOptions)
    if not hasattr(sequence, "__getitem__"):
        sequence = open_sequence(sequence)
    marks = detector if detector is not None else track_landmarks(sequence, o)
    if identity is None:
        identity = _identity(build, marks.searching(sequence) if marks is not None else sequence, o)
    tracker = Tracker(build, o, identity=identity)
    tracks, read_ms, bad = [], [], []
    stop = None
    n = len(sequence)
    numbers = getattr(sequence, "numbers", range(n))
    with closing(_frames(sequence, prefetch)) as frames:
        for i, frame, ms in frames:
            if isinstance(frame, InputError):
                bad.append({"frame": int(numbers[i]), "file": frame.path, "problem": frame.problem})
                if o.bad_frames == "stop":
                    stop = frame
                    break
                if progress is not None:
                    progress(i + 1, n, f"frame {numbers[i]} unreadable, skipped")
                continue
            read_ms.append(ms)
            if marks is not None:
                frame = marks.attach(frame, tracker, tracks[-1] if tracks else None)
            ft = tracker.push(frame)
            tracks.append(ft)
            if on_frame is not None:
                on_frame(i, frame, ft, tracker)
            if progress is not None:
                progress(i + 1, n, f"frame {frame.index}")
    source = getattr(sequence, "source", "sequence")
    if tracker.identity is None:
        raise _nothing_tracked(source, stop, bad, n, o, marks)
    status, reason = _status(tracks, n, bad, stop, o, tracker.identity)
    return TrackResult(frames=tuple(tracks), identity=tracker.identity, level=tracker.level.name,
                       n_vertices=tracker.level.n_vertices, gaps=tuple(getattr(sequence, "gaps", ())),
                       read_ms=tuple(read_ms), identity_seconds=float(tracker.identity.seconds),
                       source=str(source), bad_frames=tuple(bad), n_source=n, status=status, reason=reason,
                       extra={"landmarks": marks} if marks is not None else {})


def _nothing_tracked(source, stop, bad: list, n: int, o: TrackOptions, marks) -> InputError:
    """The error of a sequence of which no frame was tracked: why."""
    if stop is not None:
        return stop  # nothing was tracked before it: nothing to keep
    if bad:
        first = f"the first {bad[0]['file']}: {bad[0]['problem']}"
        return InputError(source, f"nothing was tracked: every frame is unreadable ({first})" if len(bad) == n
                          else f"nothing was tracked: {len(bad)} of {n} frames are unreadable ({first}) and no "
                               f"other has {o.lost.min_landmarks} valid inner landmarks")
    if marks is not None and not marks.found:
        return marks.nothing_found(source)
    return InputError(source, f"no frame has {o.lost.min_landmarks} valid inner landmarks: nothing was tracked")


def _frames(sequence, prefetch: bool):
    """Yield ``(position, frame or its reader's InputError, read ms)`` for every position.

    The next frame is decoded in a second thread while this one is tracked (PNG decoding
    releases the GIL): on 2 cores the sequence then costs about max(decode, track) per frame.
    """
    n = len(sequence)

    def get(i):
        try:
            return sequence[i]
        except InputError as exc:  # a bad frame is the caller's to skip or stop at
            return exc

    pool = ThreadPoolExecutor(max_workers=1) if prefetch and n > 1 else None
    try:
        pending = pool.submit(get, 0) if pool is not None else None
        for i in range(n):
            t1 = time.perf_counter()
            frame = pending.result() if pool is not None else get(i)
            ms = (time.perf_counter() - t1) * 1e3
            if pool is not None and i + 1 < n:
                pending = pool.submit(get, i + 1)
            yield i, frame, ms
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def _status(tracks, n: int, bad: list, stop, o: TrackOptions, identity: Identity) -> tuple[str, str]:
    """The track's status and reason (module docstring)."""
    fit = identity.info.get("status")  # only an identity from the whole fit has one
    if fit == "diverged":
        return "failed", f"the identity's fit of frame {identity.frames[0]} diverged: {identity.info.get('reason', '')}"
    if stop is not None:
        return "stopped", (f"unreadable frame {bad[-1]['frame']} ({stop}): the {len(tracks)} frames "
                           "before it are kept (--bad-frames skip would track on)")
    fitted = sum(f.status != "lost" for f in tracks)
    if fitted == 0:
        return "failed", f"no frame was tracked or re-initialised: all {len(tracks)} frames tracked are lost" + \
            (f", {len(bad)} unreadable" if bad else "")
    if fitted < o.min_tracked_fraction * n:
        return "failed", (f"only {fitted} of {n} frames tracked or re-initialised ({fitted / max(n, 1):.0%}); at "
                          f"least {o.min_tracked_fraction:.0%} needed (--min-tracked-fraction)")
    if fit == "unreliable":
        return "unreliable", f"the identity's fit of frame {identity.frames[0]} is unreliable: {identity.info.get('reason', '')}"
    return "ok", ""
