"""The build report's model explorer: one pyramid level, its shape synthesised in the browser.

The page moves the first ``K`` identity, ``L`` expression and ``M`` albedo components on sliders,
in units of each prior's standard deviation (``alpha = mu_alpha + sum_k a_k sigma_alpha_k e_k``,
likewise ``beta``; albedo coefficients as :meth:`~femtools.transfer.albedo.AlbedoModel.synthesize`).
With ``A = [mu_alpha, sigma_alpha_0 e_0, ...]`` and ``B = [mu_beta, sigma_beta_0 e_0, ...]`` the
bilinear face ``C x2 alpha x3 beta`` (:meth:`~femtools.model.BilinearModel.synthesize`) is exactly

    S = sum_{p <= K, q <= L} wa_p wb_q F[p, q],   F[p, q] = C x2 A_p x3 B_q,   wa = (1, a), wb = (1, b)

so the page receives the ``(1 + K)(1 + L)`` vertex fields ``F`` (:func:`contraction_fields`)
instead of the core and sums them (``femtools/reporting/viewer/explorer.js``). Fields whose
measured float16 rounding, times their largest slider weight, still keeps the sum within
:data:`HALF_BUDGET_MM` ship as float16, the others as float32 (:func:`half_fields`).

The level (:func:`choose_level`): the finest level of at most :data:`MAX_TARGET` vertices (the
issue's "4K or 2K") whose explorer keeps the whole report under :data:`REPORT_BUDGET_BYTES`;
the coarsest level when none does. Per-vertex data comes onto the level through the pyramid:
the level's carried albedo, segments and semantics, and the registration's full-resolution
distances taken at ``level_to_full`` (a level's vertices are rows of the full model).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..reporting.viewer3d import VIEWER_DIR, Scene

__all__ = ["EXPLORER_SCRIPT", "VIEWER_NAME", "ExplorerData", "contraction_fields", "recombine", "half_fields",
           "explorer_data", "explorer_layers", "explorer_scene", "choose_level"]

#: the explorer's UI, copied into the report's viewer/ folder
EXPLORER_SCRIPT = VIEWER_DIR / "explorer.js"
#: the viewer's name in the build report (``window.femtoolsViewers[VIEWER_NAME]``)
VIEWER_NAME = "explorer"
#: sliders per kind: identity, expression, albedo components (fewer when the model has fewer)
N_IDENTITY, N_EXPRESSION, N_ALBEDO = 8, 6, 6
#: slider range, in prior standard deviations either side of the prior mean
SLIDER_SIGMAS = 3.0
#: the worst-case float16 rounding error allowed over all slider settings, mm (the test asks 1e-3)
HALF_BUDGET_MM = 5e-4
#: the whole build report's size the level choice keeps under, bytes
REPORT_BUDGET_BYTES = 10_000_000
#: the finest level the explorer may use, vertices (larger levels redraw slower for little gain)
MAX_TARGET = 4000
#: offset of landmarks and contour lines off the surface along the normals, mm (not hidden in it)
LIFT_MM = 0.4


def contraction_fields(model, n_identity: int, n_expression: int) -> np.ndarray:
    """The ``(1 + K, 1 + L, n, 3) float64`` mm fields ``C x2 A_p x3 B_q`` of the module docstring.

    Parameters
    ----------
    model : BilinearModel
        A level's (or the full) model.
    n_identity, n_expression : int
        ``K`` and ``L``, clipped to the model's dimensions.
    """
    K, L = min(int(n_identity), model.id_dims), min(int(n_expression), model.exp_dims)
    A = np.vstack([model.mu_alpha, np.diag(model.sigma_alpha)[:K]])
    B = np.vstack([model.mu_beta, np.diag(model.sigma_beta)[:L]])
    core = np.asarray(model.core, dtype=np.float64)
    out = np.einsum("pa,abn->pbn", A, core)
    out = np.einsum("qb,pbn->pqn", B, out)
    return out.reshape(K + 1, L + 1, model.n_vertices, 3)


def recombine(fields: np.ndarray, a, b) -> np.ndarray:
    """``sum_pq wa_p wb_q fields[p, q]`` with ``wa = (1, a)``, ``wb = (1, b)``: ``(n, 3)`` mm.

    ``a (K,)`` and ``b (L,)`` are slider values in prior standard deviations; what explorer.js
    computes, here for the tests.
    """
    wa = np.concatenate([[1.0], np.asarray(a, dtype=np.float64)])
    wb = np.concatenate([[1.0], np.asarray(b, dtype=np.float64)])
    return np.einsum("p,q,pqnc->nc", wa, wb, fields)


def half_fields(fields: np.ndarray, *, sigmas: float = SLIDER_SIGMAS,
                budget_mm: float = HALF_BUDGET_MM) -> tuple[np.ndarray, float]:
    """Which fields may ship as float16: ``(mask (1+K, 1+L) bool, bound_mm)``.

    Each field's float16 rounding error is measured (``max |f16(F) - f32(F)|``) and weighted by
    its largest slider weight (``1``, ``sigmas`` or ``sigmas**2``); the smallest are taken while
    their sum, a bound on the error of any slider setting, stays within ``budget_mm``.
    """
    P, Q = fields.shape[:2]
    f32 = fields.astype(np.float32)
    err = np.abs(f32.astype(np.float16).astype(np.float64) - f32).reshape(P, Q, -1).max(axis=2)
    err[~np.isfinite(err)] = np.inf  # beyond float16's range
    weight = np.outer(np.where(np.arange(P) > 0, sigmas, 1.0), np.where(np.arange(Q) > 0, sigmas, 1.0))
    cost = (err * weight).ravel()
    mask = np.zeros(P * Q, dtype=bool)
    total = 0.0
    for j in np.argsort(cost, kind="stable"):
        if total + cost[j] > budget_mm:
            break
        mask[j], total = True, total + cost[j]
    return mask.reshape(P, Q), float(total)


@dataclass(frozen=True, eq=False)
class ExplorerData:
    """What the explorer of one level shows (arrays on the level's ``n`` vertices).

    Attributes
    ----------
    level : int
        The pyramid target (the level's folder ``level_<target>``).
    faces : (m, 3) int64
    fields : (1 + K, 1 + L, n, 3) float64, mm
        :func:`contraction_fields`; ``fields[0, 0]`` is the prior-mean face.
    half : (1 + K, 1 + L) bool
        Fields shipped as float16 (:func:`half_fields`), with ``half_bound_mm`` their worst error.
    albedo_mean : (n, 3) float64 or None
        RGB in [0, 1]; None when the level carries no albedo.
    albedo_fields : (M, n, 3) float64 or None
        Component ``m`` times its standard deviation (one slider step of one sigma).
    landmarks : (49,) int64 or None
    contours : tuple of (k_i,) int64
    segment_labels : (n,) int or None
    segment_names : tuple of str
    distances : dict of str -> (n,) float64, mm
        Each registration step's per-vertex distance to the donor, at the level's vertices.
    within_mm : float
        The registration's rejection distance: beyond it a vertex has no counterpart (grey).
    heat_cap_mm : float or None
        The heat maps' one colour cap: the register stage's own (``shared_clim`` of the steps'
        full-resolution distances), so the colours match its figures; None without heat maps.
    """

    level: int
    faces: np.ndarray
    fields: np.ndarray
    half: np.ndarray
    half_bound_mm: float
    albedo_mean: np.ndarray | None
    albedo_fields: np.ndarray | None
    landmarks: np.ndarray | None
    contours: tuple
    segment_labels: np.ndarray | None
    segment_names: tuple
    distances: dict
    within_mm: float
    heat_cap_mm: float | None = None

    @property
    def dims(self) -> tuple[int, int, int]:
        """``(K, L, M)``: identity, expression and albedo sliders."""
        M = 0 if self.albedo_fields is None else len(self.albedo_fields)
        return self.fields.shape[0] - 1, self.fields.shape[1] - 1, M


def _registration(register_dir: Path | None, level_to_full: np.ndarray, n_full: int) -> tuple[dict, float, float | None]:
    """Each step's distances at the level's vertices, the rejection distance and the heat maps'
    cap (no registration: ``{}, 3.0, None``).

    Raises
    ------
    InputError
        Naming a distance file that is not one value per full-resolution vertex.
    """
    if register_dir is None or not (Path(register_dir) / "registration.json").is_file():
        return {}, 3.0, None
    from ..atomic import load_npy, read_json
    from ..errors import InputError
    from ..registration.artifacts import STEP_NAMES, read_register
    from ..registration.figures import shared_clim

    reg = read_register(register_dir)
    out, full = {}, []
    for step in STEP_NAMES:
        p = reg.step_path(step, "distance")
        if p.is_file():
            d = load_npy(p)
            if d.shape != (n_full,) or not np.issubdtype(d.dtype, np.number):
                raise InputError(p, f"holds {d.dtype} {d.shape}, expected one distance per model vertex ({n_full},): "
                                    "rerun `femtools build --force`")
            full.append(np.asarray(d, dtype=np.float64))
            out[step] = full[-1][level_to_full]
    opts = read_json(reg.directory / "options.json") if (reg.directory / "options.json").is_file() else {}
    within = float((opts.get("options") or {}).get("laplacian_max_distance_mm", 3.0) if isinstance(opts, dict) else 3.0)
    return out, within, (shared_clim(full, within_mm=within)[1] if full else None)


def explorer_data(pyramid, target: int, register_dir: Path | None = None, *, n_identity: int = N_IDENTITY,
                  n_expression: int = N_EXPRESSION, n_albedo: int = N_ALBEDO) -> ExplorerData:
    """The explorer's data of level ``target`` of ``pyramid`` (:func:`~femtools.pyramid.artifacts.read_pyramid`).

    Parameters
    ----------
    pyramid : PyramidOutput
    target : int
        A level of the pyramid.
    register_dir : path or None
        The build's registration (its heat maps); None or absent: no heat maps.
    n_identity, n_expression, n_albedo : int
        Sliders of each kind (clipped to what the model and the albedo have).
    """
    lvl = pyramid.level(target)
    model = lvl.model()
    fields = contraction_fields(model, n_identity, n_expression)
    half, bound = half_fields(fields)
    mean = comps = labels = None
    names: tuple = ()
    if lvl.has("albedo"):
        t = lvl.transfer()
        M = min(int(n_albedo), t.albedo.n_components)
        mean = np.clip(np.asarray(t.albedo.mean, dtype=np.float64), 0.0, 1.0)
        basis = np.asarray(t.albedo.basis[:, :M], dtype=np.float64) * np.asarray(t.albedo.std[:M])
        comps = basis.T.reshape(M, model.n_vertices, 3)
        if t.segment_labels is not None:
            labels, names = np.asarray(t.segment_labels, dtype=np.int64), tuple(t.segment_names)
    landmarks, contours = None, ()
    if lvl.has("semantics"):
        sem = lvl.semantics()
        landmarks, contours = np.asarray(sem.landmarks, dtype=np.int64), tuple(np.asarray(c) for c in sem.contours)
    l2f = np.asarray(lvl.level_map().level_to_full, dtype=np.int64)
    distances, within, cap = _registration(register_dir, l2f, pyramid.n_full_vertices or int(l2f.max()) + 1)
    return ExplorerData(level=int(target), faces=np.asarray(model.faces), fields=fields, half=half, half_bound_mm=bound,
                        albedo_mean=mean, albedo_fields=comps, landmarks=landmarks, contours=contours,
                        segment_labels=labels, segment_names=names, distances=distances, within_mm=within,
                        heat_cap_mm=cap)


def _segment_colors(labels: np.ndarray, n_names: int) -> np.ndarray:
    from matplotlib import colormaps

    table = (np.asarray(colormaps["tab20"](np.arange(max(n_names, 1)) % 20))[:, :3] * 255).astype(np.uint8)
    out = np.full((len(labels), 3), 158, dtype=np.uint8)  # no segment: grey
    ok = (labels >= 0) & (labels < n_names)
    out[ok] = table[labels[ok]]
    return out


def _heat_colors(data: ExplorerData) -> dict:
    """The registration's heat maps as vertex colours: the stage's colours (hot, one shared cap,
    grey without a counterpart, the above-cap colour)."""
    from matplotlib import colormaps

    from ..registration.figures import counterpart_mask
    from ..reporting.figures import ABOVE_CAP_COLOR, NO_COUNTERPART_COLOR

    if not data.distances:
        return {}
    distances, within_mm, hi = data.distances, data.within_mm, data.heat_cap_mm
    above = np.array([int(ABOVE_CAP_COLOR[i:i + 2], 16) for i in (1, 3, 5)], dtype=np.uint8)
    out = {}
    for step, d in distances.items():
        c = (np.asarray(colormaps["hot"](np.clip(np.nan_to_num(d) / hi, 0.0, 1.0)))[:, :3] * 255).astype(np.uint8)
        c[d > hi] = above
        c[~counterpart_mask(d, within_mm)] = np.round(np.asarray(NO_COUNTERPART_COLOR) * 255).astype(np.uint8)
        out[f"registration-{step}"] = c
    return out


def _polylines(contours: tuple) -> tuple[np.ndarray, np.ndarray]:
    """The contours' vertices one after the other and their ``(s, 2)`` segments (within a line)."""
    if not contours:
        return np.zeros(0, np.int64), np.zeros((0, 2), np.int64)
    verts = np.concatenate(contours).astype(np.int64)
    starts = np.cumsum([0, *[len(c) for c in contours]])
    segs = np.concatenate([np.stack([np.arange(s, e - 1), np.arange(s + 1, e)], axis=1)
                           for s, e in zip(starts[:-1], starts[1:])])
    return verts, segs


def explorer_layers(data: ExplorerData) -> dict:
    """The mesh's colour layers: ``segments`` and ``registration-<step>`` heat maps, ``(n, 3) uint8``."""
    layers = {}
    if data.segment_labels is not None:
        layers["segments"] = _segment_colors(data.segment_labels, len(data.segment_names))
    layers.update(_heat_colors(data))
    return layers


def explorer_scene(data: ExplorerData) -> Scene:
    """The viewer scene of the explorer: the mesh at the prior mean with its layers, the landmarks
    and contours, and the arrays explorer.js synthesises from (``explorer_*``)."""
    V = data.fields[0, 0]
    K, L, M = data.dims
    layers = explorer_layers(data)
    scene = Scene(height_px=560)
    scene.add_mesh("face", V, data.faces, colors=None if data.albedo_mean is None else data.albedo_mean,
                   layers=layers)
    if data.landmarks is not None:
        scene.add_points("landmarks", V[data.landmarks], color="#1f6fd0", size_px=6.0)
        scene.add_array("explorer_landmarks", data.landmarks, dtype="uint32")
    verts, segs = _polylines(data.contours)
    if len(verts):
        scene.add_lines("contours", V[verts], segs, color="#d0301f")
        scene.add_array("explorer_contours", verts, dtype="uint32")
    flat = data.fields.reshape((K + 1) * (L + 1), -1)
    half = data.half.ravel()
    scene.add_array("explorer_dims", np.array([K, L, M]), dtype="uint32")
    scene.add_array("explorer_half", half.astype(np.uint8), dtype="uint8")
    scene.add_array("explorer_fields32", flat[~half], dtype="float32")
    if half.any():
        scene.add_array("explorer_fields16", flat[half], dtype="float16")
    if M:
        # colours: float16's 5e-4 relative is far below one 8-bit step
        scene.add_array("explorer_albedo", np.concatenate([data.albedo_mean[None], data.albedo_fields]).reshape(M + 1, -1),
                        dtype="float16")
    scene.add_array("explorer_range", np.array([SLIDER_SIGMAS, LIFT_MM]), dtype="float32")
    return scene


def scene_bytes(scene: Scene) -> int:
    """Size of the scene's file ``viewer/scene_<name>.js`` in bytes."""
    return len(scene.to_js(VIEWER_NAME).encode("utf-8"))


def choose_level(pyramid, register_dir: Path | None, rest_bytes: int, *, budget_bytes: int = REPORT_BUDGET_BYTES,
                 max_target: int = MAX_TARGET) -> tuple[ExplorerData, Scene, int]:
    """The explorer of the level the module docstring's rule picks: ``(data, scene, scene_bytes)``.

    Parameters
    ----------
    pyramid : PyramidOutput
    register_dir : path or None
    rest_bytes : int
        The report's size without the explorer's scene (page, figures, viewer files).
    """
    targets = sorted(pyramid.levels, reverse=True)
    tried = [t for t in targets if t <= max_target] or targets[-1:]
    for t in tried:
        data = explorer_data(pyramid, t, register_dir)
        scene = explorer_scene(data)
        size = scene_bytes(scene)
        if rest_bytes + size <= budget_bytes or t == targets[-1]:
            return data, scene, size
    t = targets[-1]
    data = explorer_data(pyramid, t, register_dir)
    scene = explorer_scene(data)
    return data, scene, scene_bytes(scene)
