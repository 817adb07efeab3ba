"""Open any RGB-D source femtools reads (issue 6) as a sequence or one frame, with its 2-D
landmarks, by what the path holds. The fit, track and batch stages all open their inputs here.

- a generic frame folder (``intrinsics.json``; :func:`femtools.rgbd.folder.read_folder`), its
  ``landmarks.csv|json``, one iBUG ``.pts`` per frame beside the images or in ``landmarks/``
  (``000012.pts``), or the file given;
- a Biwi sequence folder (``depth.cal``; :func:`femtools.rgbd.biwi.read_biwi`), which has no
  landmarks of its own: the file given, a ``landmarks.csv|json`` beside the frames, or one
  ``.pts`` per frame (``frame_00012.pts``, iBUG 1-based, converted on read);
- a FaceWarehouse TrainingPose ``.poses`` file (:func:`femtools.rgbd.facewarehouse_poses.read_poses`,
  with its ``pose_<j>.land`` when present);
- a ``femtools synth-frames`` output holding one sequence (its ``seq_000`` folder).

Any fraction of missing landmarks is accepted when opening (the readers' 25 % limit would refuse
a whole sequence for one poor frame): the fitter checks its own frame (at least 6 valid inner
landmarks), the tracker flags a frame with too few as lost. A sequence reader keeps its
frame-number gaps (:attr:`FrameSequence.gaps`).
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["open_sequence", "open_frame", "with_landmarks"]


def with_landmarks(sequence, track):
    """``sequence`` with the landmarks of ``track`` (a LandmarkTrack) attached by frame number.

    Frames the track does not list keep their own landmarks (or none). Any fraction of
    missing points is accepted: a frame with too few is the tracker's to flag.
    """
    from .frame import FrameSequence

    pos = {int(f): i for i, f in enumerate(track.frames)}

    def load(n: int):
        fr = sequence.frame(n)
        if n not in pos:
            return fr
        return replace(fr, landmarks=track.points[pos[n]], landmark_scheme=track.scheme, max_missing_landmarks=1.0)

    return FrameSequence(sequence.numbers, load, source=sequence.source)


def _pts_track(folder: Path):
    from .landmarks2d import LandmarkTrack, read_landmarks2d

    files = sorted(folder.glob("*.pts"))
    if not files:
        return None
    tracks = [read_landmarks2d(p, max_missing=1.0) for p in files]
    frames = np.concatenate([t.frames for t in tracks])
    return LandmarkTrack(frames=frames, points=np.concatenate([t.points for t in tracks]), scheme=tracks[0].scheme,
                         source=str(folder))


def _landmark_file(folder: Path):
    for name in ("landmarks.csv", "landmarks.json"):
        if (folder / name).is_file():
            return folder / name
    return None


def open_sequence(path: str | os.PathLike, *, landmarks: str | os.PathLike | None = None):
    """A lazy :class:`~femtools.rgbd.frame.FrameSequence` of any supported sequence (module docstring).

    Parameters
    ----------
    path : path-like
    landmarks : path-like, optional
        A landmark file (``.csv``, ``.json``) to use instead of the sequence's own.

    Raises
    ------
    InputError
        Naming the path when it is none of the supported layouts, or (through the readers) the
        bad file.
    """
    from .landmarks2d import read_landmarks2d

    p = Path(path)
    if not p.exists():
        raise InputError(p, "sequence not found")
    # the folder and synth-frames readers take the landmark file themselves: read it here only for
    # the others
    def given():
        return read_landmarks2d(landmarks, max_missing=1.0) if landmarks is not None else None

    if p.is_file():
        if p.suffix.lower() != ".poses":
            raise InputError(p, "is a file but not a FaceWarehouse .poses sequence; give a frame folder, a Biwi "
                                "sequence folder, a .poses file or a synth-frames output")
        from .facewarehouse_poses import read_poses

        seq = read_poses(p, max_missing=1.0)  # its own .land too: frames a given track omits keep theirs
        track = given()
        return with_landmarks(seq, track) if track is not None else seq
    if (p / "intrinsics.json").is_file():
        from .folder import read_folder

        if landmarks is None and _landmark_file(p) is None:
            # a landmark file per frame (iBUG .pts, e.g. from another detector) beside the images
            # or in landmarks/, matched by the frame number in the file name
            per_frame = _pts_track(p) or (_pts_track(p / "landmarks") if (p / "landmarks").is_dir() else None)
            if per_frame is not None:
                return with_landmarks(read_folder(p, max_missing=1.0), per_frame)
        return read_folder(p, landmarks=landmarks, max_missing=1.0)
    if (p / "depth.cal").is_file():
        from .biwi import read_biwi

        seq = read_biwi(p)
        track = given()
        if track is None:
            own = _landmark_file(p)
            track = read_landmarks2d(own, max_missing=1.0) if own is not None else _pts_track(p)
        if track is None:
            raise InputError(p, "Biwi sequence without landmarks: give a landmark file (--landmarks), put "
                                "landmarks.csv or one .pts per frame beside the frames, or run "
                                "`femtools landmarks detect`")
        return with_landmarks(seq, track)
    if (p / "synth_frames.json").is_file():
        from .synth_frames_artifacts import read_synth_frames

        out = read_synth_frames(p)
        if len(out.sequences) != 1:
            names = ", ".join(str(s.frames_dir) for s in out.sequences)
            raise InputError(p, f"holds {len(out.sequences)} sequences; track one of them: {names}")
        s = out.sequences[0]
        return s.frames(landmarks=landmarks) if landmarks is not None else s.frames()
    raise InputError(p, "is not a sequence femtools reads: no intrinsics.json (frame folder), depth.cal (Biwi), "
                        "synth_frames.json (synth-frames output), nor a .poses file")


def open_frame(path: str | os.PathLike, *, index: int | None = None, landmarks: str | os.PathLike | None = None):
    """One frame of a source: frame number ``index``, or the first frame when None.

    Raises
    ------
    InputError
        Naming the source when it has no frame ``index`` (listing the range it has).
    """
    seq = open_sequence(path, landmarks=landmarks)
    if len(seq) == 0:
        raise InputError(path, "holds no frames")
    if index is None:
        return seq[0]
    if int(index) not in seq.numbers:
        raise InputError(path, f"has no frame {index}; frames {seq.numbers[0]}..{seq.numbers[-1]} "
                               f"({len(seq)} frames)")
    return seq.frame(int(index))
