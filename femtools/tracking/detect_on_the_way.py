"""Landmarks found on the way for ``femtools track`` on a sequence without landmarks.

When the sequence's first frame has no landmarks, none are given, ``options.detect.enabled`` is on
and the ``detect`` extra is installed, :func:`track_landmarks` gives a :class:`TrackLandmarks`;
:func:`~.track.track` hands each frame through :meth:`TrackLandmarks.attach` before the tracker
sees it. The face is searched on the first frame (and after a lost frame); each next frame's box
comes from the previous fit's projection: the rig's inner-landmark vertices posed by the previous
:class:`~.tracker.FrameTrack` and projected by the frame's colour camera
(:class:`femtools.rgbd.detect_sequence.SequenceDetector`). Keyframes, read before the tracking
loop, are searched (:meth:`TrackLandmarks.searching`) and keep those landmarks in the loop.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..rgbd.detect_sequence import SequenceDetector

__all__ = ["TrackLandmarks", "track_landmarks"]


def track_landmarks(sequence, options) -> TrackLandmarks | None:
    """A :class:`TrackLandmarks` when ``sequence`` needs landmarks detected (module docstring),
    else None (a sequence without them then fails as before, naming the extra).

    Parameters
    ----------
    sequence : FrameSequence or sequence of Frame
    options : TrackOptions
    """
    if not options.detect.enabled or len(sequence) == 0:
        return None
    try:
        first = sequence[0]
    except InputError:
        return None  # the tracking loop reports the unreadable frame
    if first.landmarks is not None:
        return None
    from ..rgbd.detect import DetectorNotInstalledError, detector_info

    try:
        info = detector_info()
    except DetectorNotInstalledError:
        return None
    return TrackLandmarks(options.detect, info)


class TrackLandmarks:
    """Detect the landmarks of a tracked sequence frame by frame (module docstring).

    Parameters
    ----------
    options : DetectOptions
    info : dict
        :func:`femtools.rgbd.detect.detector_info`.

    Attributes
    ----------
    found : dict of int -> (68, 2) float64 px
        The landmarks of each frame a face was found in, by frame number.
    detector : SequenceDetector
    """

    def __init__(self, options, info: dict):
        self.options, self.info = options, info
        self.detector = SequenceDetector(options)
        self.found: dict[int, np.ndarray] = {}

    def attach(self, frame, tracker, previous):
        """``frame`` with its landmarks found (unchanged when it has some, or when no face is found:
        the tracker then marks it lost).

        Parameters
        ----------
        frame : Frame
        tracker : Tracker
            Its ``rig`` (set once a frame was fitted) poses the previous fit.
        previous : FrameTrack or None
            The previous frame's result.
        """
        from ..rgbd.detect import frame_pixels, image_source

        if frame.landmarks is not None:
            return frame
        if frame.index not in self.found:
            lost = previous is not None and (not previous.fitted or previous.status == "lost")
            got = self.detector(frame_pixels(frame), source=image_source(frame), search=lost,
                                predicted=self._projection(frame, tracker, previous))
            if got is None:
                return frame
            self.found[frame.index] = got.points
        return frame.with_landmarks(self.found[frame.index], "ibug68")

    @staticmethod
    def _projection(frame, tracker, previous) -> np.ndarray | None:
        """(49, 2) px: the previous fit's inner landmarks in ``frame``'s colour camera, or None."""
        rig = tracker.rig
        if previous is None or rig is None or not previous.fitted or previous.status == "lost":
            return None
        X = rig.shape(previous.beta, rows=rig.landmarks) @ np.asarray(previous.R).T + previous.t
        return frame.color_camera.project(X)

    def searching(self, sequence):
        """``sequence`` whose frames without landmarks get them by a whole-frame search (the
        keyframes of a keyframe identity, read before tracking); the frames keep them later."""
        from ..rgbd.detect import frame_pixels, image_source
        from ..rgbd.frame import FrameSequence

        numbers = list(getattr(sequence, "numbers", range(len(sequence))))

        def load(n: int):
            fr = sequence[numbers.index(n)]
            if fr.landmarks is not None:
                return fr
            if fr.index not in self.found:
                got = self.detector(frame_pixels(fr), source=image_source(fr), search=True)
                if got is None:
                    return fr
                self.found[fr.index] = got.points
            return fr.with_landmarks(self.found[fr.index], "ibug68")

        return FrameSequence(numbers, load, source=getattr(sequence, "source", "sequence"))

    def nothing_found(self, source) -> InputError:
        """The error of a sequence in none of whose frames a face was found."""
        return InputError(source, f"no landmarks were given and the detector found no usable face in any of the "
                                  f"{self.detector.n_search + self.detector.n_box} frames searched (the last: "
                                  f"{self.detector.problem or 'no face found'})")

    def summary(self) -> dict:
        """The track summary's figures: the detector, the searches and box reuses, the rate."""
        d = self.detector.summary()
        return {"detected": f"dlib {self.info['dlib']}", "searched": d["searched"], "box_reused": d["box_reused"],
                "no_face": d["no_face"], "detections_per_s": d["detections_per_s"]}

    def record(self) -> dict:
        """JSON-ready: the detector (name, versions, licence), the file and the counts."""
        return {"detected": True, **self.info, "file": "landmarks.csv", "scheme": "ibug68",
                "frames_with_face": len(self.found), **self.detector.summary()}

    def landmark_track(self):
        """The landmarks found, as a :class:`~femtools.rgbd.landmarks2d.LandmarkTrack` (None: none)."""
        from ..rgbd.landmarks2d import LandmarkTrack

        if not self.found:
            return None
        n = sorted(self.found)
        return LandmarkTrack(frames=np.array(n), points=np.stack([self.found[k] for k in n]), scheme="ibug68",
                             source="landmarks.csv")
