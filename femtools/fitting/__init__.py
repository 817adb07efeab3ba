"""Fitting the model to RGB-D frames (paper section III-A): one frame at a time.

- :mod:`.contours`: the silhouette vertex on each of the 17 face-contour lines (the rule the
  fitter's contour term and ``femtools synth-frames``' contour landmarks share).

Submodules are imported on use; this package imports nothing heavy.
"""
