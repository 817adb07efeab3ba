"""Fitting the model to RGB-D frames (paper section III-A): one frame at a time, ``femtools fit``.

The path of one frame, top down (docs/ARCHITECTURE.md, "One frame through the fitter", names every step):

- :mod:`.fit_stage`: the stage (``fit.json``, the textured OBJ, ``fit_job`` for batch);
  :mod:`.artifacts`: its files and ``read_fit``; :mod:`.fit_report` and :mod:`.fit_figures`: its report.
- :mod:`.fit`: ``fit_frame -> FitResult``, the level schedule coarse to fine (``FitOptions`` in
  :mod:`.fit_options`, re-exported);
  :mod:`.checks`: when the data disagree or a term drops out (status ``unreliable``).
- :mod:`.build`: ``load_fit_build``, every level's model, semantics, albedo and UVs, opened once;
  :mod:`.frame_pyramid`: the image of each level.
- Stage 1, pose + identity + expression from landmarks, contours and depth:
  :mod:`.landmarks_depth` (``fit_landmarks_depth -> StageFit``), :mod:`.init` (the rigid start),
  :mod:`.core_rows` (the core's rows the terms gather, cached per model), :mod:`.energies`
  (residual blocks with analytic Jacobians), :mod:`.params` (the parameter
  layout; rotations are :mod:`femtools.geometry.rotations`), :mod:`.association` (depth pairs), :mod:`.contours` (the contour picks
  from the parameters, by :mod:`femtools.geometry.silhouette`'s rule); :mod:`.rounds` (the round
  loop: associate, then LM, test convergence; stage 1's, stage 5's, the tracker's and the keyframes'; the LM it runs is
  :mod:`femtools.solvers.lm`).
- Stages 3-4, SH lighting and albedo: :mod:`.appearance` (alternation), :mod:`.appearance_linear`
  (the linear solves), :mod:`.appearance_joint` (both jointly by the one LM), :mod:`.appearance_pixels`
  (``face_samples``: the one sample path of the face's pixels).
- Stage 5, photometric refinement: :mod:`.photometric`, :mod:`.photometric_samples`.

Submodules are imported on use; this package imports nothing heavy.
"""
