"""Video files (MP4, MOV, AVI, MKV, M4V, WebM) as lazy sequences of colour-only frames, via PyAV.

Opening a video reads its packets' timestamps without decoding them (the container's index
of the first video stream), and decodes the first frame to know that the file decodes at all.
A frame is decoded when it is accessed:

- one decoder stays open and decodes forward, so sequential access (a tracker's) decodes each
  frame once;
- random access seeks to the keyframe before the frame and decodes forward from there.

Frame numbers come from the presentation timestamps: ``round((pts - pts_0) * time_base *
frame_rate)`` (a frame the container lost shows as a gap, :attr:`FrameSequence.gaps`, with a
:class:`VideoWarning` at open); a variable-rate stream whose timestamps do not fall on the
rate's grid is numbered 0..n-1 in presentation order. Each frame keeps its timestamp, in
seconds (``pts * time_base``).

A frame whose packet does not decode (a corrupt frame) is, when accessed, a
:class:`VideoWarning` naming the file and the frame, and an InputError: ``femtools track``
skips it as a gap (``--bad-frames skip``, listed in ``track.json``), the other frames decode.

Videos carry no focal length: the camera is the default field of view of photos
(:func:`femtools.rgbd.photos.default_camera`) unless one is given. The rotation a phone stores
in a video's display matrix (a portrait video is coded on its side) is applied to every frame
(:func:`display_turns`), as players show it: the frames, their size and a camera given are the
upright video's.
"""

from __future__ import annotations

import os
import warnings
from fractions import Fraction
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry.camera import Camera
from .frame import FrameSequence
from .photos import DEFAULT_FOCAL_35MM, ColorFrame, default_camera

__all__ = ["read_video", "is_video_file", "display_turns", "VIDEO_SUFFIXES", "VideoWarning"]

#: Suffixes read as videos.
VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm")


class VideoWarning(UserWarning):
    """A video's frame could not be decoded, or frames are missing from the container."""


def is_video_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a file with a video's suffix (:data:`VIDEO_SUFFIXES`)."""
    p = Path(path)
    return p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES


def _errors():
    import av

    return (av.error.FFmpegError, ValueError, OSError)


def display_turns(frame) -> int:
    """Quarter turns counter-clockwise (0-3, for ``np.rot90``) that show a decoded ``av.VideoFrame``
    upright: its display matrix's rotation (a phone's portrait video is stored on its side with one),
    as FFmpeg's own players apply it; a rotation that is not a multiple of 90 deg is rounded to one."""
    return int(round(float(getattr(frame, "rotation", 0) or 0) / 90.0)) % 4


def _why(exc: BaseException) -> str:
    """FFmpeg's own words for ``exc``, without PyAV's ``[Errno N] ...: 'path'`` wrapping."""
    if getattr(exc, "strerror", None):
        return str(exc.strerror)
    return str(exc)


class _Decoder:
    """One open container and decoder of a video stream; ``frame(pts)`` decodes forward or seeks."""

    def __init__(self, path: Path, keyframes: np.ndarray):
        import av

        self.path = path
        try:
            self.container = av.open(str(path))
        except _errors() as exc:
            raise InputError(path, f"not a readable video ({_why(exc)})") from None
        self.stream = self.container.streams.video[0]
        self.stream.thread_type = "AUTO"
        self.errors = _errors()  # bound now: a generator closed at shutdown cannot import any more
        self.keyframes = keyframes  # sorted pts of the keyframes
        self.gen = None
        self.last = None  # pts of the last frame decoded
        self.pending = None  # (pts, frame) decoded past a frame that was missing

    def _frames(self):
        """Decoded ``(pts, VideoFrame)`` from the current position; a packet that fails is skipped."""
        try:
            for packet in self.container.demux(self.stream):
                try:
                    frames = self.stream.decode(packet)
                except self.errors:
                    continue  # a corrupt packet: its frame is the one the caller will not find
                for f in frames:
                    if f.pts is not None:
                        yield f.pts, f
        except self.errors:
            return  # the container is damaged from here on

    def _seek(self, pts: int) -> None:
        k = int(np.searchsorted(self.keyframes, pts, side="right")) - 1
        start = int(self.keyframes[max(k, 0)])
        try:
            self.container.seek(start, stream=self.stream, backward=True, any_frame=False)
        except self.errors:
            self.container.seek(0, stream=self.stream, backward=True)
        self.stream.codec_context.flush_buffers()
        self.gen, self.pending, self.last = self._frames(), None, None

    def frame(self, pts: int):
        """The decoded frame of presentation timestamp ``pts``, or None when it does not decode."""
        # forward from where the decoder is unless the frame is behind it or past the next keyframe
        if self.gen is None or self.last is None or pts <= self.last or \
                np.searchsorted(self.keyframes, self.last, side="right") < np.searchsorted(self.keyframes, pts,
                                                                                           side="right"):
            if self.pending is None or self.pending[0] != pts:
                self._seek(pts)
        if self.pending is not None:
            p, f = self.pending
            if p == pts:
                self.pending, self.last = None, p
                return f
            if p > pts:
                return None
            self.pending = None
        for p, f in self.gen:
            self.last = p
            if p == pts:
                return f
            if p > pts:
                self.pending = (p, f)
                return None
        self.gen = None
        return None


def _index(path: Path):
    """``(pts sorted, keyframe pts sorted, time_base, rate, width, height)`` from the packets only."""
    import av

    try:
        container = av.open(str(path))
    except _errors() as exc:
        raise InputError(path, f"not a readable video ({_why(exc)})") from None
    with container:
        if not container.streams.video:
            raise InputError(path, "holds no video frames (no video stream)")
        s = container.streams.video[0]
        pts, keys = [], []
        try:
            for packet in container.demux(s):
                t = packet.pts if packet.pts is not None else packet.dts
                if t is None or packet.size == 0 or packet.is_corrupt:
                    continue
                pts.append(t)
                if packet.is_keyframe:
                    keys.append(t)
        except _errors():
            pass  # a damaged tail: the frames indexed before it stay readable
        rate = s.average_rate or s.guessed_rate
        return (np.unique(np.asarray(pts, np.int64)), np.unique(np.asarray(keys, np.int64)),
                Fraction(s.time_base), Fraction(rate) if rate else None, s.codec_context.width,
                s.codec_context.height)


def _numbers(pts: np.ndarray, time_base: Fraction, rate: Fraction | None) -> np.ndarray:
    """Frame numbers on the frame-rate grid, or 0..n-1 where the timestamps are off it."""
    if rate is None or len(pts) < 2:
        return np.arange(len(pts))
    step = float(time_base * rate)
    x = (pts - pts[0]) * step
    n = np.rint(x).astype(np.int64)
    if np.abs(x - n).max() > 0.25 or (np.diff(n) <= 0).any():
        return np.arange(len(pts))
    return n


def read_video(path: str | os.PathLike, *, camera: Camera | None = None, camera_source: str = "given") -> FrameSequence:
    """A video file as a lazy sequence of colour-only frames (module docstring).

    Parameters
    ----------
    path : path-like
        MP4, MOV, AVI, MKV, M4V or WebM (anything FFmpeg decodes).
    camera : Camera, optional
        The colour camera (its size must be the video's); default: the default field of view.
    camera_source : str
        Where ``camera`` came from, as the fit's summary says it (``ColorFrame.camera_source``).

    Returns
    -------
    FrameSequence
        Of :class:`~femtools.rgbd.photos.ColorFrame`: rgb float64 [0, 1], depth all NaN,
        ``timestamp`` in seconds.

    Raises
    ------
    InputError
        Naming the file: not a readable video, no video stream, no video frames, no frame that
        decodes; on access, a frame that does not decode (with a :class:`VideoWarning`).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "video file not found")
    pts, keys, tb, rate, width, height = _index(path)
    if len(pts) == 0:
        raise InputError(path, "holds no video frames")
    if len(keys) == 0:
        keys = pts[:1]
    numbers = _numbers(pts, tb, rate)
    by_number = dict(zip(numbers.tolist(), pts.tolist()))
    decoder = _Decoder(path, keys)
    # decode forward to the first frame that decodes: a file none of whose frames decode is refused now
    first = next((f for n in numbers.tolist() if (f := decoder.frame(by_number[n])) is not None), None)
    if first is None:
        raise InputError(path, f"none of its {len(numbers)} video frames decodes")
    turns = display_turns(first)
    if turns % 2:
        width, height = height, width
    if camera is not None and camera.shape != (height, width):
        raise InputError(path, f"video is {width}x{height} (as displayed) but the camera given is "
                               f"{camera.width}x{camera.height}")
    how = camera_source if camera is not None else \
        f"default field of view ({DEFAULT_FOCAL_35MM:g} mm equivalent; a video records no focal length)"

    def load(n: int) -> ColorFrame:
        t = by_number[n]
        f = decoder.frame(t)
        if f is None:
            warnings.warn(VideoWarning(f"{path}: frame {n} (at {float(t * tb):.3f} s) does not decode; "
                                       "skipped as a gap"), stacklevel=2)
            raise InputError(path, f"frame {n} (at {float(t * tb):.3f} s) does not decode (a corrupt frame)")
        u8 = f.to_ndarray(format="rgb24")
        if turns:
            u8 = np.ascontiguousarray(np.rot90(u8, turns))
        h, w = u8.shape[:2]
        cam = camera if camera is not None else default_camera(w, h)
        return ColorFrame(rgb=np.divide(u8, 255.0, dtype=np.float64), depth=np.broadcast_to(np.float64(np.nan), (h, w)),
                          color_camera=cam, depth_camera=cam, index=n, timestamp=float(t * tb),
                          source=str(path), camera_source=how, rgb8=u8)

    decoder._seek(int(pts[0]))
    lost = [n for n in range(int(numbers[0]), int(numbers[-1]) + 1) if n not in by_number]
    if lost:
        warnings.warn(VideoWarning(f"{path}: {len(lost)} frame(s) missing from the container (frame {lost[0]}"
                                   f"{'' if len(lost) == 1 else f'..{lost[-1]}'}): gaps in the sequence"),
                      stacklevel=2)
    seq = FrameSequence(numbers.tolist(), load, source=path)
    seq.camera_source = how
    return seq
