"""The numerical cores below every stage that fits: numpy and scipy only, no stage or file code.

- :mod:`.losses`: the robust losses of ``scipy.optimize.least_squares`` (``rho``, ``rho'``, IRLS
  weights) and their names, declared once (:data:`~.losses.LOSSES`, the options' ``Loss`` type);
- :mod:`.lm`: residual and Gram blocks, normal equations, and the one Levenberg-Marquardt every
  fit uses (landmark/depth/photometric fits, tracking, the bilinear projection, the keyframe
  identity through its Schur-complement ``linear_solve``, the joint appearance fit);
- :mod:`.rigid`: Umeyama's least-squares similarity (registration's landmark fit, the fit's
  rigid start, the projection's initial pose).

Rotations and pose Jacobians are geometry (:mod:`femtools.geometry.rotations`).
"""
