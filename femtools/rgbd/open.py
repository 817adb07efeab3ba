"""Open any RGB-D source femtools reads (issue 6) as a sequence or one frame, with its 2-D
landmarks, by what the path holds. The fit, track and batch stages all open their inputs here.

- a generic frame folder (``intrinsics.json``; :func:`femtools.rgbd.folder.read_folder`), its
  ``landmarks.csv|json``, one iBUG ``.pts`` per frame beside the images or in ``landmarks/``
  (``000012.pts``), or the file given;
- a Biwi sequence folder (``depth.cal``; :func:`femtools.rgbd.biwi.read_biwi`), which has no
  landmarks of its own: the file given, a ``landmarks.csv|json`` beside the frames, or one
  ``.pts`` per frame (``frame_00012_rgb.pts`` or ``frame_00012.pts``, iBUG 1-based, converted on
  read);
- a FaceWarehouse TrainingPose ``.poses`` file (:func:`femtools.rgbd.facewarehouse_poses.read_poses`,
  with its ``pose_<j>.land`` when present);
- a ``femtools synth-frames`` output holding one sequence (its ``seq_000`` folder);
- a TUM RGB-D folder (``rgb.txt`` and ``depth.txt``; :func:`femtools.rgbd.tum.read_tum`), with its
  ``landmarks.csv|json`` or one ``.pts`` per frame beside the lists or in ``landmarks/``;
- a RealSense ``.bag`` recording (:func:`femtools.rgbd.rsbag.read_bag`), landmarks given.
- a photo (PNG, JPEG, ...; :func:`femtools.rgbd.photos.read_image`) or a folder of photos and
  nothing else of the layouts above (:func:`~femtools.rgbd.photos.read_image_folder`: frame
  numbers 0..n-1 in natural name order), colour only, with the landmarks given, the folder's
  ``landmarks.csv|json``, or an iBUG ``.pts`` named like each photo (``img.jpg``, ``img.pts``)
  beside it or in ``landmarks/``;
- a video file (``.mp4 .mov .avi .mkv .m4v .webm``; :func:`femtools.rgbd.video.read_video`),
  colour only, with the landmarks given or its ``<stem>.landmarks.csv|json`` beside it, and the
  camera of its ``<stem>.intrinsics.json`` when there is one.

Every source takes a ``camera`` (:mod:`femtools.rgbd.camera_options`) replacing its colour camera.

Per-frame ``.pts`` files are matched to frames only by those names
(:data:`~femtools.rgbd.landmarks2d.PTS_FRAME_NAME`); another ``.pts`` there is refused, naming it.
A ``.pts`` given as the landmark file holds one image's landmarks, whatever its name: the frame
:func:`open_frame` opens takes them, and :func:`open_sequence` refuses them for a sequence of more
than one frame. Landmark frame numbers that match none of the sequence's, a frame the landmark file
lacks (:func:`open_frame`) or landmarks all missing are refused naming the landmark file, not an
image.

Any fraction of missing landmarks is accepted when opening (the readers' 25 % limit would refuse
a whole sequence for one poor frame): the fitter checks its own frame (at least 6 valid inner
landmarks), the tracker flags a frame with too few as lost. A sequence reader keeps its
frame-number gaps (:attr:`FrameSequence.gaps`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["open_sequence", "open_frame", "with_landmarks"]


def with_landmarks(sequence, track):
    """``sequence`` with the landmarks of ``track`` (a LandmarkTrack) attached by frame number.

    Frames the track does not list keep their own landmarks (or none); one image's landmarks
    (``track.single``) go to every frame. Any fraction of missing points is accepted: a frame
    with too few is the tracker's to flag.
    """
    from .frame import FrameSequence

    def load(n: int):
        fr = sequence.frame(n)
        L = track.for_frame(n)
        if L is None:
            return fr
        return replace(fr, landmarks=L, landmark_scheme=track.scheme, landmark_contour=track.contour,
                       max_missing_landmarks=1.0)

    return FrameSequence(sequence.numbers, load, source=sequence.source)


@dataclass(frozen=True)
class _Marks:
    """A sequence's landmarks and the files they came from (for messages that name the file)."""

    track: object  # LandmarkTrack
    files: dict | None = None  # per-frame .pts: frame number -> file

    def name(self, n: int) -> str:
        """The file holding frame ``n``'s landmarks, as messages name it."""
        if self.files is not None:
            return str(self.files.get(n, self.track.source))
        return self.track.source if self.track.single else f"{self.track.source} (frame {n})"


def _span(numbers) -> str:
    """``frame 2``, ``frames 5..8`` or ``3 frames in 0..9``, for messages."""
    n = sorted(int(x) for x in numbers)
    if len(n) == 1:
        return f"frame {n[0]}"
    if n[-1] - n[0] + 1 == len(n):
        return f"frames {n[0]}..{n[-1]}"
    return f"{len(n)} frames in {n[0]}..{n[-1]}"


def _pts_marks(folder: Path) -> _Marks | None:
    """One .pts per frame in ``folder``, matched by the documented names only."""
    from .landmarks2d import LandmarkTrack, pts_frame_number, read_pts

    files = sorted(p for p in folder.glob("*") if p.suffix.lower() == ".pts" and p.is_file())
    if not files:
        return None
    by_frame: dict[int, Path] = {}
    for p in files:
        n = pts_frame_number(p)
        if n is None:
            raise InputError(p, "is not named by its frame number, as a per-frame landmark file must be "
                                "(000012.pts, frame_00012_rgb.pts or frame_00012.pts): rename it, or give one "
                                "landmark file for the sequence with --landmarks")
        if n in by_frame:
            raise InputError(p, f"frame {n} has a second landmark file ({by_frame[n].name})")
        by_frame[n] = p
    points = [read_pts(p, scheme="ibug68", max_missing=1.0) for p in by_frame.values()]
    track = LandmarkTrack(frames=np.array(list(by_frame)), points=np.stack(points), scheme="ibug68",
                          source=str(folder))
    return _Marks(track, files=by_frame)


def _landmark_file(folder: Path):
    for name in ("landmarks.csv", "landmarks.json"):
        if (folder / name).is_file():
            return folder / name
    return None


def _own_marks(folder: Path, *pts_folders: Path) -> _Marks | None:
    """A folder's own landmarks: ``landmarks.csv|json``, else one .pts per frame."""
    from .landmarks2d import read_landmarks2d

    own = _landmark_file(folder)
    if own is not None:
        return _Marks(read_landmarks2d(own, max_missing=1.0))
    for d in pts_folders:
        if d.is_dir():
            m = _pts_marks(d)
            if m is not None:
                return m
    return None


def _no_marks(track):
    """An empty track of ``track``'s scheme: a reader then attaches no landmarks of its own."""
    from .landmarks2d import LandmarkTrack

    return LandmarkTrack(frames=np.zeros(0, np.int64), points=np.zeros((0,) + track.points.shape[1:]),
                         scheme=track.scheme, source=track.source)


def _image_suffixes():
    from .photos import IMAGE_SUFFIXES

    return IMAGE_SUFFIXES


def _video_suffixes():
    from .video import VIDEO_SUFFIXES

    return VIDEO_SUFFIXES


def _photo_pts(files) -> _Marks | None:
    """The iBUG ``.pts`` named like each photo (``img.jpg``, ``img.pts``; 300-W's layout), beside it
    or in ``landmarks/``; None when no photo has one."""
    from .landmarks2d import LandmarkTrack, read_pts

    by_frame: dict[int, Path] = {}
    for n, f in enumerate(files):
        for q in (f.with_suffix(".pts"), f.parent / "landmarks" / (f.stem + ".pts")):
            if q.is_file():
                by_frame[n] = q
                break
    if not by_frame:
        return None
    points = [read_pts(q, scheme="ibug68", max_missing=1.0) for q in by_frame.values()]
    track = LandmarkTrack(frames=np.array(list(by_frame)), points=np.stack(points), scheme="ibug68",
                          source=str(files[0].parent))
    return _Marks(track, files=by_frame)


def _photo_sequence(seq, files, given, marks):
    """A photo or folder of photos with its landmarks: those given, else the folder's
    ``landmarks.csv|json`` (frame numbers: the photos' positions in name order), else a ``.pts``
    per photo named like it."""
    if marks is None:
        folder = Path(files[0]).parent
        own = _landmark_file(folder) if len(files) > 1 or seq.source == str(folder) else None
        marks = _own_marks(folder) if own is not None else _photo_pts(files)
    if marks is None:
        return seq, None
    return with_landmarks(seq, marks.track), marks


def _open_video(p: Path, given, marks):
    """A video with its sidecars: ``<stem>.intrinsics.json`` (its camera, Open3D's JSON) and
    ``<stem>.landmarks.csv|json`` (its landmarks by frame number), as ``synth-frames --format mp4``
    writes them beside ``<stem>.mp4``; landmarks given replace the sidecar's."""
    from ..geometry.camera import Camera
    from .landmarks2d import read_landmarks2d
    from .video import read_video

    intrinsics = p.with_name(p.stem + ".intrinsics.json")
    seq = read_video(p, camera=Camera.read(intrinsics) if intrinsics.is_file() else None,
                     camera_source=f"from {intrinsics.name}")
    if marks is None:
        for suffix in (".landmarks.csv", ".landmarks.json"):
            own = p.with_name(p.stem + suffix)
            if own.is_file():
                marks = _Marks(read_landmarks2d(own, max_missing=1.0))
                break
    return (with_landmarks(seq, marks.track) if marks is not None else seq), marks


def _open(p: Path, given):
    """``(sequence, _Marks or None)`` of any layout; ``given``: the LandmarkTrack given, or None."""
    marks = _Marks(given) if given is not None else None
    if p.is_file() and p.suffix.lower() == ".bag":
        from .rsbag import read_bag

        seq = read_bag(p)
        return (with_landmarks(seq, given) if given is not None else seq), marks
    from .photos import is_image_file, is_image_folder
    from .video import is_video_file

    if is_image_file(p):
        from .frame import FrameSequence
        from .photos import read_image

        seq = FrameSequence([0], lambda n: read_image(p, index=n), source=p)
        return _photo_sequence(seq, (p,), given, marks)
    if is_image_folder(p):
        from .photos import read_image_folder

        seq = read_image_folder(p)
        return _photo_sequence(seq, seq.files, given, marks)
    if is_video_file(p):
        return _open_video(p, given, marks)
    if p.is_file():
        if p.suffix.lower() != ".poses":
            raise InputError(p, f"is a file femtools does not read; it reads photos ({', '.join(_image_suffixes())}), "
                                f"videos ({', '.join(_video_suffixes())}), FaceWarehouse .poses files, RealSense .bag "
                                "recordings, and folders: a frame folder, a Biwi sequence, a TUM RGB-D folder, a "
                                "folder of photos or a synth-frames output")
        from .facewarehouse_poses import read_poses

        seq = read_poses(p, max_missing=1.0)  # its own .land too: frames a given track omits keep theirs
        return (with_landmarks(seq, given) if given is not None else seq), marks
    if (p / "rgb.txt").is_file() and (p / "depth.txt").is_file():
        from .tum import read_tum

        seq = read_tum(p)
        if marks is None:
            marks = _own_marks(p, p, p / "landmarks")
        return (with_landmarks(seq, marks.track) if marks is not None else seq), marks
    if (p / "intrinsics.json").is_file():
        from .folder import read_folder

        if marks is None:
            # landmarks.csv|json, else a .pts per frame (e.g. from another detector) beside the
            # images or in landmarks/
            marks = _own_marks(p, p, p / "landmarks")
        if marks is not None and marks.track.single:
            # one image's landmarks: open_sequence refuses them for more than one frame, open_frame
            # gives them to the frame it opens
            return with_landmarks(read_folder(p, landmarks=_no_marks(given), max_missing=1.0), given), marks
        return read_folder(p, landmarks=marks.track if marks is not None else None, max_missing=1.0), marks
    if (p / "depth.cal").is_file():
        from .biwi import read_biwi

        seq = read_biwi(p)
        if marks is None:
            marks = _own_marks(p, p)
        if marks is None:
            raise InputError(p, "Biwi sequence without landmarks: give a landmark file (--landmarks), put "
                                "landmarks.csv or one .pts per frame beside the frames, or run "
                                "`femtools landmarks detect`")
        return with_landmarks(seq, marks.track), marks
    if (p / "synth_frames.json").is_file():
        from .synth_frames_artifacts import read_synth_frames

        out = read_synth_frames(p)
        if len(out.sequences) != 1:
            names = ", ".join(str(s.frames_dir) for s in out.sequences)
            raise InputError(p, f"holds {len(out.sequences)} sequences; track one of them: {names}")
        return _open(Path(out.sequences[0].frames_dir), given)
    raise InputError(p, "is not a sequence femtools reads: no intrinsics.json (frame folder), depth.cal (Biwi), "
                        "rgb.txt and depth.txt (TUM RGB-D), synth_frames.json (synth-frames output), nor photos "
                        "(a folder of images)")


def _read(path, landmarks):
    from .landmarks2d import read_landmarks2d

    p = Path(path)
    if not p.exists():
        raise InputError(p, "sequence not found")
    given = read_landmarks2d(landmarks, max_missing=1.0) if landmarks is not None else None
    return p, _open(p, given)


def _with_camera(sequence, camera):
    """``sequence`` with the camera given (:class:`~femtools.rgbd.camera_options.CameraOverride`)."""
    from .camera_options import CameraOverride
    from .frame import FrameSequence

    ov = CameraOverride.of(camera)
    if not ov:
        return sequence
    ov.check()
    if len(sequence):
        # the first frame now, so that intrinsics for another aspect ratio fail at open, not frame by frame
        try:
            first = sequence.frame(sequence.numbers[0])
        except InputError:
            first = None  # a frame that does not read is the reader's to report, when accessed
        if first is not None:
            ov.apply(first)
    out = FrameSequence(sequence.numbers, lambda n: ov.apply(sequence.frame(n)), source=sequence.source)
    out.camera_source = ov.describe()
    return out


def open_sequence(path: str | os.PathLike, *, landmarks: str | os.PathLike | None = None, camera=None):
    """A lazy :class:`~femtools.rgbd.frame.FrameSequence` of any supported sequence (module docstring).

    Parameters
    ----------
    path : path-like
    landmarks : path-like, optional
        A landmark file (``.csv``, ``.json``; a ``.pts`` for a one-frame sequence) to use instead
        of the sequence's own.
    camera : Camera or CameraOverride, optional
        The colour camera to use instead of the source's
        (:mod:`femtools.rgbd.camera_options`: scaled to each image of another size, the same
        aspect; the depth camera too when depth is registered to colour).

    Raises
    ------
    InputError
        Naming the path when it is none of the supported layouts, or (through the readers) the
        bad file; naming the landmark file when it holds one image's landmarks for a sequence of
        several frames, when its frame numbers match none of the sequence's, or when every
        landmark of the sequence's frames is missing.
    """
    from .landmarks2d import single_image_problem

    p, (seq, marks) = _read(path, landmarks)
    if marks is None:
        return _with_camera(seq, camera)
    track = marks.track
    if track.single:
        if len(seq) > 1:
            raise InputError(track.source, single_image_problem(p, len(seq)))
        return _with_camera(seq, camera)
    listed = np.isin(track.frames, np.asarray(seq.numbers, dtype=np.int64))
    if len(seq) and not listed.any():
        raise InputError(track.source, f"has the landmarks of {_span(track.frames)}, none of the frame numbers of "
                                       f"{p} ({_span(seq.numbers)})")
    if len(seq) and np.isnan(track.points[listed]).all():
        raise InputError(track.source, f"every landmark of the {int(listed.sum())} frames of {p} it lists is "
                                       "missing (NaN)")
    return _with_camera(seq, camera)


def open_frame(path: str | os.PathLike, *, index: int | None = None, landmarks: str | os.PathLike | None = None,
               camera=None):
    """One frame of a source: frame number ``index``, or the first frame when None.

    A ``.pts`` file given as ``landmarks`` (one image's landmarks) applies to that frame;
    ``camera`` as in :func:`open_sequence`.

    Raises
    ------
    InputError
        Naming the source when it has no frame ``index`` (listing the range it has); naming the
        landmark file when it has no landmarks for the frame, or all of them missing.
    """
    p, (seq, marks) = _read(path, landmarks)
    if len(seq) == 0:
        raise InputError(path, "holds no frames")
    n = seq.numbers[0] if index is None else int(index)
    if n not in seq.numbers:
        raise InputError(path, f"has no frame {index}; frames {seq.numbers[0]}..{seq.numbers[-1]} "
                               f"({len(seq)} frames)")
    if marks is not None:
        L = marks.track.for_frame(n)
        if L is None:
            what = "no .pts file" if marks.files is not None else "no landmarks"
            raise InputError(marks.track.source, f"has {what} for frame {n} (it lists {_span(marks.track.frames)})")
        if np.isnan(L).all():
            raise InputError(marks.name(n), f"all {len(L)} landmarks are missing (NaN)")
    fr = seq.frame(n)
    if camera is None:
        return fr
    from .camera_options import CameraOverride

    ov = CameraOverride.of(camera)
    ov.check()
    return ov.apply(fr) if ov else fr
