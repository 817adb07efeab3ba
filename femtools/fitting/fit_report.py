"""The HTML report of ``femtools fit``: the headline figures, one table row per level, and the
figures of :mod:`.fit_figures`, all computed at the full model and the full-size frame."""

from __future__ import annotations

import numpy as np

__all__ = ["fit_report", "all_landmarks", "fitted_landmarks", "depth_residual_image"]


def all_landmarks(frame) -> np.ndarray:
    """The frame's landmarks as ``(66, 2)`` px in the ``inner49_contour17`` order (NaN: missing):
    the 49 inner ones and the 17 contour ones as the fit reads them."""
    from .contours import contour_landmarks
    from .init import inner_landmarks

    return np.vstack([inner_landmarks(frame), contour_landmarks(frame)])


def fitted_landmarks(level, frame, fit) -> tuple[np.ndarray, np.ndarray]:
    """Projections of the fitted model's 49 landmark vertices and of the 17 contour lines'
    silhouette vertices at the fit (``(66, 2)`` px, NaN where a line has no candidate), and the
    silhouette vertex of each line (``(17,)``, -1: none)."""
    from ..geometry.camera import Pose
    from ..geometry.raycast import Renderer
    from ..geometry.silhouette import silhouette_vertices
    from ..geometry.surface import vertex_normals

    V = level.model.synthesize(fit.alpha, fit.beta)
    X = V @ fit.R.T + fit.t
    cam = frame.color_camera
    vis = Renderer(cam, level.faces).visible_vertices(V, Pose(fit.R, fit.t))
    N = vertex_normals(X, level.faces)
    sil = silhouette_vertices(X, N, vis, level.semantics.contours)
    P = np.full((66, 2), np.nan)
    P[:49] = cam.project(X[np.asarray(level.semantics.landmarks, np.int64)])
    ok = sil >= 0
    P[49:][ok] = cam.project(X[sil[ok]])
    return P, sil


def depth_residual_image(level, frame, fit) -> tuple[np.ndarray, np.ndarray]:
    """Signed depth residual ``model z - measured z`` (mm) per pixel of the depth camera, and the
    mask of pixels where the fitted face region is seen and depth was measured."""
    from ..geometry.camera import Pose
    from ..geometry.raycast import Renderer

    V = level.model.synthesize(fit.alpha, fit.beta)
    pose_d = frame.depth_to_color.inverse().compose(Pose(fit.R, fit.t))
    out = Renderer(frame.depth_camera, level.faces).cast(V, pose_d)
    from .appearance_pixels import face_pixel_mask

    h, w = frame.depth_camera.shape
    model_z = np.full(h * w, np.nan)
    model_z[np.asarray(out.pixels, np.int64)] = np.asarray(out.hit_depth)
    model_z = np.where(face_pixel_mask(level, out), model_z.reshape(h, w), np.nan)
    R = model_z - frame.depth
    return R, np.isfinite(R)


def _shaded(level, frame, fit):
    from ..geometry.camera import Pose
    from ..geometry.raycast import Renderer

    V = level.model.synthesize(fit.alpha, fit.beta)
    alb = np.clip(fit.albedo(level.albedo), 0, 1) if fit.albedo_coeffs is not None else np.full((len(V), 3), 0.7)
    sh = fit.sh if fit.sh is not None else np.array([[1.0] * 3] + [[0.0] * 3] * 3)
    out = Renderer(frame.color_camera, level.faces).render(V, Pose(fit.R, fit.t), albedo=alb, coeffs=sh)
    h, w = frame.color_camera.shape
    mask = np.zeros(h * w, bool)
    mask[np.asarray(out.pixels, np.int64)] = True
    return np.clip(out.color, 0, 1), mask.reshape(h, w), out


def fit_report(build, frame, fit):
    """The :class:`~femtools.reporting.report.Report` of one fit."""
    from ..reporting.report import Report
    from . import fit_figures as ff

    full = build.full
    rep = Report(f"femtools fit: {frame.source} frame {frame.index}")
    s = fit.summary()
    rep.add_paragraph(f"Status: {fit.status} ({fit.reason}). Active terms: {', '.join(fit.active_terms)}."
                      + ("" if "depth" in fit.active_terms else " No depth term: the frame has no depth or "
                         "use_depth is off, so the fit used landmarks, contours, priors and colour only."))
    rep.add_key_values({k: v for k, v in s.items() if k not in ("active_terms",)}, caption="headline figures")
    rows = []
    for lv in fit.levels:
        last = lv.last
        rows.append({"level": lv.level, "vertices": lv.n_vertices, "image": "x".join(map(str, lv.image_size)),
                     "stage 1 LM steps": lv.stage1.iterations, "stage 1": lv.stage1.reason,
                     "photometric": "-" if lv.photometric is None else lv.photometric.reason,
                     "landmark RMS (px, level image)": last.landmark_rms_px, "depth RMS (mm)": last.depth_rms_mm,
                     **{f"{k} (s)": v for k, v in lv.timings.items()}})
    rep.add_table(rows, caption="levels of the schedule, coarse to fine (parameters carry over unchanged)")
    shaded, mask, _ = _shaded(full, frame, fit)
    rep.add_image("overlay", ff.overlay_figure(frame.rgb, shaded, mask), "the fit (full model) over the frame")
    P, _ = fitted_landmarks(full, frame, fit)
    rep.add_image("landmarks", ff.landmark_figure(frame.rgb, all_landmarks(frame), P, mask),
                  "landmark residuals; contour model points are the silhouette vertices of the 17 lines")
    if np.isfinite(frame.depth).any():
        R, m = depth_residual_image(full, frame, fit)
        rep.add_image("depth_residual", ff.depth_residual_figure(R, m), "signed depth residual over the face region")
    if fit.sh is not None:
        alb = fit.albedo(full.albedo)
        from ..geometry.camera import Pose
        from ..geometry.raycast import Renderer

        V = full.model.synthesize(fit.alpha, fit.beta)
        a_img = Renderer(frame.color_camera, full.faces).render(V, Pose(fit.R, fit.t), albedo=np.clip(alb, 0, 1),
                                                                coeffs=_unit_irradiance(len(fit.sh))).color
        rep.add_image("albedo_lighting", ff.appearance_figure(np.clip(a_img, 0, 1), fit.sh, mask),
                      "fitted albedo (unlit) and lighting")
    hist = [{"level": lv.level, "stage1": list(lv.stage1.energy_history),
             "photometric": None if lv.photometric is None else list(lv.photometric.energy_history),
             "appearance": None if lv.appearance is None else list(lv.appearance.energy_history)} for lv in fit.levels]
    rep.add_image("energy", ff.energy_figure(hist), "energy of each stage and level along the solver's steps")
    return rep


def _unit_irradiance(nb: int) -> np.ndarray:
    """SH coefficients whose irradiance is 1 in every direction (to show the albedo unlit)."""
    from ..geometry import sh

    c = np.zeros((nb, 3))
    n = np.array([[0.0, 0.0, -1.0]])
    c[0] = 1.0 / float(sh.irradiance(n, np.eye(nb)[:, :1].repeat(3, axis=1))[0, 0])
    return c
