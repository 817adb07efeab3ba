"""The HTML report of ``femtools fit``: the headline figures, one table row per level, and the
figures of :mod:`.fit_figures`, all computed at the full model and the full-size frame."""

from __future__ import annotations

import numpy as np

__all__ = ["fit_report", "all_landmarks", "fitted_landmarks", "depth_residual_image", "energy_record",
           "appearance_round_starts", "energy_segments", "ENERGY_CAPTION"]

#: what the energy figure shows, under it in the report
ENERGY_CAPTION = (
    "Energy of each stage and level along the solver's steps, the stages side by side in the order they ran, "
    "each relative to its first energy (given above it; each stage minimises its own energy). Each line is one "
    "round: the depth pairs, contour picks and colour samples are made anew at a round's start and the energy is of those, so a "
    "round may start above where the previous one ended; within a round every accepted step lowers it. "
    "Lighting/albedo with the automatic robust scale (2 x the median residual, re-estimated at every "
    "reweighting): each linear solve is at a scale of its own, a lone point, not comparable with its "
    "neighbours; the joint steps share the scale of the alternation's end and form one line.")


def all_landmarks(frame) -> np.ndarray:
    """The frame's landmarks as ``(66, 2)`` px in the ``inner49_contour17`` order (NaN: missing):
    the 49 inner ones and the 17 contour ones as the fit reads them."""
    from .contours import contour_landmarks
    from .init import inner_landmarks

    return np.vstack([inner_landmarks(frame), contour_landmarks(frame)])


def fitted_landmarks(level, frame, fit, *, renderer=None) -> tuple[np.ndarray, np.ndarray]:
    """Projections of the fitted model's 49 landmark vertices and of the 17 contour lines'
    silhouette vertices at the fit (``(66, 2)`` px, NaN where a line has no candidate), and the
    silhouette vertex of each line (``(17,)``, -1: none). ``renderer``: a
    :class:`~femtools.geometry.raycast.Renderer` of the colour camera and the level's faces to
    reuse (its scene is built once per mesh)."""
    from ..geometry.camera import Pose
    from ..geometry.raycast import Renderer
    from ..geometry.silhouette import silhouette_vertices
    from ..geometry.surface import vertex_normals

    V = level.model.synthesize(fit.alpha, fit.beta)
    X = V @ fit.R.T + fit.t
    cam = frame.color_camera
    vis = (renderer or Renderer(cam, level.faces)).visible_vertices(V, Pose(fit.R, fit.t))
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


def appearance_round_starts(appearance) -> list[int]:
    """Where the lighting/albedo energies stop being comparable, as indices into
    ``AppearanceFit.energy_history`` (each solve of the alternation, then the joint steps).

    With a fixed robust scale (``robust_scale > 0``) or the linear loss, every energy is of one
    function, so one segment. With the automatic scale, each solve's energy is at the scale of
    its own residuals: one segment per solve, the last of the alternation starting the joint
    steps' segment (they hold the scale of their start, which is where the alternation ended).
    """
    o = appearance.options
    if o.robust_scale > 0 or o.loss == "linear":
        return [0]
    return list(range(2 * appearance.passes))


def energy_record(fit) -> list[dict]:
    """The energies of every level and stage, as ``fit.json`` records them.

    Returns
    -------
    list of dict, one per level
        ``level``; ``stage1`` and ``photometric`` (None if it did not run): each block's cost
        (``chi^2 / 2``, name -> float) at each round's start and after each accepted LM step;
        ``appearance`` (None if it did not run): the energy after each solve (float);
        ``round_starts``: per stage, the indices where a new round (new association, or a new
        robust scale, :func:`appearance_round_starts`) begins.
    """
    out = []
    for lv in fit.levels:
        a, p = lv.appearance, lv.photometric
        out.append({"level": lv.level, "stage1": [dict(h) for h in lv.stage1.energy_history],
                    "appearance": None if a is None else [float(e) for e in a.energy_history],
                    "photometric": None if p is None else [dict(h) for h in p.energy_history],
                    "round_starts": {"stage1": list(lv.stage1.round_starts),
                                     "appearance": None if a is None else appearance_round_starts(a),
                                     "photometric": None if p is None else list(p.round_starts)}})
    return out


def energy_segments(energies: list[dict]) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """The energy figure's data: per level and stage, the total energy cut into its rounds.

    Parameters
    ----------
    energies : list of dict
        :func:`energy_record` (or ``fit.json``'s ``energies``; a record without ``round_starts``
        gives one segment per stage).

    Returns
    -------
    dict of str -> list of (steps (k,) int64, energy (k,) float64)
        ``"<level>: stage1"``, ``"<level>: lighting/albedo"``, ``"<level>: photometric"`` in the
        order the stages ran; the segments partition the stage's history in order, ``steps``
        counting from the stage's start.
    """
    panels = {}
    for lv in energies:
        starts = lv.get("round_starts") or {}
        for stage in ("stage1", "appearance", "photometric"):
            hist = lv.get(stage)
            if not hist:
                continue
            tot = np.array([float(h) if stage == "appearance" else sum(h.values()) for h in hist], dtype=np.float64)
            cuts = sorted({0, *(int(k) for k in (starts.get(stage) or ()) if 0 < int(k) < len(tot))}) + [len(tot)]
            label = "lighting/albedo" if stage == "appearance" else stage
            panels[f"{lv['level']}: {label}"] = [(np.arange(a, b), tot[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
    return panels


def _shaded(level, frame, fit, renderer):
    from ..geometry.camera import Pose

    V = level.model.synthesize(fit.alpha, fit.beta)
    alb = np.clip(fit.albedo(level.albedo), 0, 1) if fit.albedo_coeffs is not None else np.full((len(V), 3), 0.7)
    sh = fit.sh if fit.sh is not None else np.array([[1.0] * 3] + [[0.0] * 3] * 3)
    out = renderer.render(V, Pose(fit.R, fit.t), albedo=alb, coeffs=sh)
    h, w = frame.color_camera.shape
    mask = np.zeros(h * w, bool)
    mask[np.asarray(out.pixels, np.int64)] = True
    return np.clip(out.color, 0, 1), mask.reshape(h, w), out


def fit_report(build, frame, fit, *, texture=None):
    """The :class:`~femtools.reporting.report.Report` of one fit; ``texture``: the PNG of ``fit.obj``'s
    material (``texture.png`` or ``fit.png``), shown on the 3-D view's mesh (:mod:`.fit_view`)."""
    from ..geometry.raycast import Renderer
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
    # one scene of the fitted full mesh for the colour camera's images (the shaded fit, the landmarks'
    # visibility, the albedo)
    ren = Renderer(frame.color_camera, full.faces)
    shaded, mask, _ = _shaded(full, frame, fit, ren)
    rep.add_image("overlay", ff.overlay_figure(frame.rgb, shaded, mask), "the fit (full model) over the frame")
    P, _ = fitted_landmarks(full, frame, fit, renderer=ren)
    rep.add_image("landmarks", ff.landmark_figure(frame.rgb, all_landmarks(frame), P, mask),
                  "landmark residuals; contour model points are the silhouette vertices of the 17 lines")
    if np.isfinite(frame.depth).any():
        R, m = depth_residual_image(full, frame, fit)
        rep.add_image("depth_residual", ff.depth_residual_figure(R, m), "signed depth residual over the face region")
    if fit.sh is not None:
        alb = fit.albedo(full.albedo)
        from ..geometry.camera import Pose

        V = full.model.synthesize(fit.alpha, fit.beta)
        a_img = ren.render(V, Pose(fit.R, fit.t), albedo=np.clip(alb, 0, 1), coeffs=_unit_irradiance(len(fit.sh))).color
        rep.add_image("albedo_lighting", ff.appearance_figure(np.clip(a_img, 0, 1), fit.sh, mask),
                      "fitted albedo (unlit) and lighting")
    rep.add_image("energy", ff.energy_figure(energy_segments(energy_record(fit))), ENERGY_CAPTION)
    from .fit_view import VIEW_CAPTION, fit_scene

    rep.add_heading("3-D view")
    rep.add_viewer("fit", fit_scene(build, frame, fit, texture=texture), VIEW_CAPTION)
    return rep


def _unit_irradiance(nb: int) -> np.ndarray:
    """SH coefficients whose irradiance is 1 in every direction (to show the albedo unlit)."""
    from ..geometry import sh

    c = np.zeros((nb, 3))
    n = np.array([[0.0, 0.0, -1.0]])
    c[0] = 1.0 / float(sh.irradiance(n, np.eye(nb)[:, :1].repeat(3, axis=1))[0, 0])
    return c
