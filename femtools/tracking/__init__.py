"""Expression tracking over RGB-D sequences (paper III-B): identity and albedo fixed, pose,
expression and lighting per frame.

- :mod:`.options`: ``TrackOptions`` and its steps' options (terms, lost-frame detection), every
  default in one place;
- :mod:`.rig`: the tracked level contracted with the identity (linear in ``beta``), per-vertex
  depth and colour lookups;
- :mod:`.problem`: the per-frame residual blocks (landmarks, depth, colour, priors, temporal
  prior) with analytic Jacobians;
- :mod:`.tracker`: :class:`~.tracker.Tracker`, the streaming form (``push(frame) -> FrameTrack``),
  lost-frame detection and re-initialisation;
- :mod:`.identity`, :mod:`.keyframes`, :mod:`.schur`: the identity from the first frame or from
  K keyframes jointly (block-arrow normal equations, Schur complement);
- :mod:`.track`: ``track(build, sequence, options) -> TrackResult`` (any sequence
  :func:`femtools.rgbd.open.open_sequence` reads, with its landmarks);
- :mod:`.stage`, :mod:`.artifacts`, :mod:`.report`: ``femtools track`` and its files.

Submodules are imported on use; this package imports nothing heavy.
"""
