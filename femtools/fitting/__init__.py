"""Fitting the model to RGB-D frames (paper section III-A): one frame at a time.

- :mod:`.contours`: the silhouette vertex on each of the 17 face-contour lines (the rule the
  fitter's contour term and ``femtools synth-frames``' contour landmarks share).
- :mod:`.energies`, :mod:`.init`, :mod:`.landmarks_depth`: stage 1, pose + identity + expression
  from the inner landmarks and the depth (residual blocks with analytic Jacobians, the rigid
  start, ``fit_landmarks_depth -> StageFit``).

Submodules are imported on use; this package imports nothing heavy.
"""
