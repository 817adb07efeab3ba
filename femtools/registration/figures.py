"""Figures and the QA report of the registration (paper II-B, Fig. 2).

Per step: the registered mesh in red over the donor in white (Fig. 2a: a good fit shows as a
fine red/white mottling), a heat map of each vertex's distance to the donor surface in mm on a
colour scale shared by the three steps (Fig. 2b), and the mean / median / 95th percentile / max
table; plus the energy history of every step. With a known truth (test cases only) a table of the
correspondence error by step and region and its heat maps follow. Rendering (pyvista,
off-screen) is optional: where it is unavailable the report says why and keeps the tables and
plots.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from ..geometry.stats import distance_stats
from .results import StepResult

__all__ = ["shared_clim", "stats_rows", "energy_plot", "step_figures", "registration_report", "correspondence_rows",
           "counterpart_mask", "step_within_mm", "counterpart_stats"]

#: Views rendered for the overlays and heat maps.
VIEWS = ("front", "three_quarter")

#: Human-readable step titles, in pipeline order.
STEP_TITLES = {"landmarks": "Step 1: landmark fit", "dense": "Step 2: dense fit",
               "laplacian": "Step 3: Laplacian deformation"}


def counterpart_mask(distance_mm: np.ndarray, within_mm: float) -> np.ndarray:
    """Vertices with a counterpart on the donor: finite distance within the rejection distance.

    The others (a neck or ears beyond a face-only donor) are drawn grey and kept off the scale.
    """
    d = np.asarray(distance_mm, dtype=np.float64)
    return np.isfinite(d) & (d <= within_mm)


def step_within_mm(distance_mm: np.ndarray, within_mm: float = 3.0) -> float:
    """The counterpart distance of one step: the final rejection distance, or three times the
    step's median distance when that is larger (the dense step starts that loose, so an early
    step's face is not all grey)."""
    d = np.asarray(distance_mm, dtype=np.float64)
    d = d[np.isfinite(d)]
    return float(max(within_mm, 3.0 * np.median(d))) if d.size else float(within_mm)


def counterpart_stats(distance_mm: np.ndarray, within_mm: float = 3.0) -> dict:
    """Distance statistics over the vertices the heat maps colour: those with a counterpart.

    A model covering more than the donor (neck, ears beyond a face-only donor) keeps large
    distances where it has no counterpart; a mean over all vertices then says nothing of the
    fit. The mask is the heat maps' (:func:`counterpart_mask` at :func:`step_within_mm`).

    Parameters
    ----------
    distance_mm : (n,) float64, mm
        Each model vertex's distance to the donor surface after one step.
    within_mm : float
        The final rejection distance (``laplacian_max_distance_mm``).

    Returns
    -------
    dict
        :func:`~femtools.geometry.stats.distance_stats` of those vertices (``n``: how many),
        ``no_counterpart`` (int, the others) and ``within_mm`` (float, the step's threshold).
    """
    d = np.asarray(distance_mm, dtype=np.float64)
    within = step_within_mm(d, within_mm)
    mask = counterpart_mask(d, within)
    return {**distance_stats(d[mask]), "no_counterpart": int(mask.size - mask.sum()), "within_mm": within}


def shared_clim(distances: Sequence[np.ndarray], *, within_mm: float = 3.0, percentile: float = 99.0,
                floor_mm: float = 0.5) -> tuple[float, float]:
    """One colour range ``(0, hi)`` mm for the heat maps of all steps.

    ``hi`` is the largest ``percentile`` over the steps of the distances of vertices that have a
    counterpart (:func:`counterpart_mask`), at least ``floor_mm``: vertices without one cannot
    set the scale (the face would be uniformly black), and the steps are comparable on one scale.
    Values above ``hi`` are drawn in the heat map's above-cap colour, named in its legend.
    """
    from ..reporting.figures import robust_clim

    his = [robust_clim(d, counterpart_mask(d, within_mm), percentile=percentile, floor=floor_mm)[1]
           for d in distances]
    return 0.0, float(max([floor_mm, *his]))


def stats_rows(distances: Mapping[str, np.ndarray], *, within_mm: float = 3.0) -> list[dict]:
    """Rows of the per-step table: mean / median / p95 / max distance (mm) over the vertices
    with a counterpart (:func:`counterpart_stats`, as the heat maps), how many have none, the
    mean over all vertices and the overlap share.

    Parameters
    ----------
    distances : dict of step name -> (n,) float, mm
        Per-vertex distance to the donor surface after each step.
    within_mm : float
        Threshold of the ``within`` column (the share of vertices closer than it), the paper's
        3 mm outlier threshold by default, and the final rejection distance of the mask.
    """
    rows = []
    for name, d in distances.items():
        s = counterpart_stats(d, within_mm)
        finite = np.asarray(d)[np.isfinite(d)]
        rows.append({"step": STEP_TITLES.get(name, name), "mean (mm)": s["mean"], "median (mm)": s["median"],
                     "p95 (mm)": s["p95"], "max (mm)": s["max"], "rms (mm)": s["rms"],
                     "no counterpart (vertices)": s["no_counterpart"],
                     "mean, all vertices (mm)": distance_stats(d)["mean"],
                     f"within {within_mm:g} mm": float((finite <= within_mm).mean()) if finite.size else float("nan")})
    return rows


#: What each step minimises (they differ, so each gets its own panel and axis).
ENERGY_LABELS = {"landmarks": "eq. (4) on landmarks (mm\u00b2)", "dense": "eq. (4) on dense pairs (mm\u00b2)",
                 "laplacian": "Laplacian + pull energy (mm\u00b2)"}


def energy_plot(steps: Mapping[str, StepResult]) -> bytes:
    """Energy against iteration, one panel (own axis, log scale) per step, as PNG."""
    from ..reporting.plots import plot_panels

    panels = {STEP_TITLES.get(k, k): (np.arange(1, len(r.energy_history) + 1), np.asarray(r.energy_history))
              for k, r in steps.items() if len(r.energy_history)}
    ylabels = {STEP_TITLES.get(k, k): ENERGY_LABELS.get(k, "energy") for k in steps}
    return plot_panels(panels, xlabel="iteration (step 3: correspondence update)", ylabels=ylabels,
                       title="Registration energy per step (different objectives: one axis each)", logy=True)


def step_figures(V, F, donor_V, donor_F, distance_mm, clim, *, title: str, within_mm: float = 3.0,
                 size: tuple[int, int] = (420, 420)) -> tuple[bytes, bytes]:
    """``(overlay PNG, heat map PNG)`` of one step (Fig. 2a and 2b), two views each.

    Parameters
    ----------
    V : (n, 3) float64, mm
        Registered model vertices.
    F : (m, 3) int64
        Model triangles.
    donor_V : (p, 3) float64, mm
    donor_F : (q, 3) int64
    distance_mm : (n,) float64, mm
        Distance of each model vertex to the donor surface.
    clim : (lo, hi) mm
        Shared colour range (see :func:`shared_clim`).
    within_mm : float
        Vertices farther than this from the donor have no counterpart: drawn grey.
    """
    from ..reporting.figures import heat_map, overlay

    over = overlay(V, F, donor_V, donor_F, views=VIEWS, size=size, title=title)
    heat = heat_map(V, F, distance_mm, clim=clim, mask=counterpart_mask(distance_mm, within_mm), views=VIEWS,
                    size=size, title=f"{title}: distance to the donor (colour cap p99 = {clim[1]:.3g} mm)",
                    bar_title="mm", cap_label=f"> {clim[1]:.3g} mm (p99 cap)")
    return over, heat


def correspondence_rows(correspondence: Mapping) -> list[dict]:
    """Rows of the known-truth table: per step and region, the correspondence error (mm).

    Parameters
    ----------
    correspondence : dict of step name -> CorrespondenceQuality
    """
    from .quality import REGIONS

    rows = []
    for name, q in correspondence.items():
        for region in REGIONS:
            s = q.region_stats(region)
            rows.append({"step": STEP_TITLES.get(name, name), "region": region.replace("_", " "), "vertices": s["n"],
                         "mean (mm)": s["mean"], "median (mm)": s["median"], "p95 (mm)": s["p95"],
                         "tangential mean (mm)": s["tangential_mean"], "normal mean (mm)": s["normal_mean"]})
    return rows


def _correspondence_section(report, correspondence: Mapping, steps: Mapping, F, *, render: bool) -> None:
    """Table and shared-scale heat maps of the error against the known truth (testing only)."""
    from ..reporting.figures import heat_map

    report.add_heading("Correspondence error against the known truth (known-truth test case)")
    bnd = next(iter(correspondence.values())).boundary_mm
    report.add_paragraph(
        "This donor came with the true position of every model vertex, which only a test case built for "
        "it has (femtools cannot know the truth on real data). The error |registered - true| measures "
        "the correspondence itself: its tangential part is the mesh sliding along the donor surface, "
        f"which the surface distance above cannot see. Near boundary: within {bnd:g} mm of the rim or a "
        "hole of the region with a counterpart.")
    report.add_table(correspondence_rows(correspondence), caption="Correspondence error per step and region (mm)")
    if not render:
        return
    # One scale for all steps, set by the last step's p99: on the first steps' scale (several mm)
    # the sliding left after step 3 would not show; their larger errors take the above-cap colour.
    last = list(correspondence.values())[-1]
    hi = max(float(np.nanpercentile(last.error[last.regions["all"]], 99)), 0.5)
    for name, q in correspondence.items():
        title = STEP_TITLES.get(name, name)
        png = heat_map(steps[name].V, F, q.error, clim=(0.0, hi), mask=q.regions["all"], views=VIEWS,
                       size=(420, 420), title=f"{title}: correspondence error (colour cap: last step's p99 = "
                                                 f"{hi:.3g} mm)",
                       bar_title="mm", cap_label=f"> {hi:.3g} mm (cap)")
        report.add_image(f"{name}_correspondence", png,
                         caption=f"{title}: distance of each registered vertex to its true position, mm, "
                                 f"shared scale 0-{hi:.2f} mm (the last step's 99th percentile); blue: above it; "
                                 "grey: no true counterpart on the donor.")


def registration_report(
    steps: Mapping[str, StepResult],
    distances: Mapping[str, np.ndarray],
    F,
    donor_V,
    donor_F,
    *,
    info: Mapping[str, object] | None = None,
    render: bool = True,
    within_mm: float = 3.0,
    correspondence: Mapping | None = None,
):
    """The ``register`` stage's QA report (a :class:`femtools.reporting.Report`, not yet written).

    Parameters
    ----------
    steps : dict of step name -> StepResult
        In pipeline order (``landmarks``, ``dense``, ``laplacian``).
    distances : dict of step name -> (n,) float64, mm
        Per-vertex distance to the donor surface after each step.
    F : (m, 3) int64
        Model triangles.
    donor_V, donor_F : donor mesh (mm)
    info : dict, optional
        Key/value facts shown at the top (inputs, counts, timings).
    render : bool
        Render the overlays and heat maps (needs a pyvista off-screen backend).
    within_mm : float
        Threshold of the table's overlap column.
    correspondence : dict of step name -> CorrespondenceQuality, optional
        Error against a known truth (test cases only): a table by region and heat maps.
    """
    from ..reporting.render import rendering_available
    from ..reporting.report import Report

    report = Report("Registration to the albedo donor (paper II-B)")
    report.add_paragraph(
        "The bilinear model is brought onto the donor in three steps: a landmark fit of pose and "
        "identity, a dense parametric fit on closest-point pairs, and a non-rigid Laplacian "
        "deformation. Distances are from each model vertex to the donor surface; vertices outside "
        "the donor (neck, ears, back of the head) keep large distances by design.")
    if info:
        report.add_key_values(dict(info), caption="Inputs and run")
    report.add_heading("Distance to the donor surface per step")
    report.add_table(stats_rows(distances, within_mm=within_mm),
                     caption="Per-vertex distance to the donor (mm), over the vertices with a counterpart (those "
                             "the heat maps colour); the vertices without one and the mean over all vertices follow")
    summary = []
    for name, r in steps.items():
        summary.append({"step": STEP_TITLES.get(name, name), "iterations": r.iterations, "converged": r.converged,
                        "final energy (mm\u00b2)": r.energy_history[-1] if r.energy_history else None,
                        "seconds": r.stats.get("seconds")})
    report.add_table(summary, caption="Convergence")
    report.add_image("energy", energy_plot(steps), caption="Energy per iteration of each step (log scale).")
    ok, why = rendering_available() if render else (False, "rendering disabled by option")
    within = {k: step_within_mm(d, within_mm) for k, d in distances.items()}
    clim = shared_clim([d for d in distances.values()], within_mm=max(within.values()))
    if correspondence:
        _correspondence_section(report, correspondence, steps, F, render=ok)
    if not ok:
        report.add_paragraph(f"Mesh figures skipped: {why}.")
        return report
    for name, r in steps.items():
        title = STEP_TITLES.get(name, name)
        report.add_heading(title)
        over, heat = step_figures(r.V, F, donor_V, donor_F, distances[name], clim, title=title,
                                  within_mm=within[name])
        report.add_image(f"{name}_overlay", over,
                         caption=f"{title}: registered model (red) over the donor (white), front and "
                                 "three-quarter views (paper Fig. 2a).")
        report.add_image(f"{name}_heat", heat,
                         caption=f"{title}: distance to the donor surface, mm, shared scale "
                                 f"0-{clim[1]:.2f} mm (the 99th percentile of the vertices with a counterpart); "
                                 f"grey: no counterpart within {within[name]:.2g} mm; blue: above the cap "
                                 "(paper Fig. 2b).")
    return report
