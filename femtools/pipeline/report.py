"""The one HTML QA report of a build: every stage's status, summary and key figures.

Figures are taken from the stages' own reports (``<stage>/qa/figures/*.png``, and the sample
grid), so the build report costs no rendering; each section links to the stage's full report.
The report ends with the model explorer (:mod:`femtools.pipeline.explorer`): a 3-D view of one
pyramid level whose shape and albedo sliders are synthesised in the browser.
"""

from __future__ import annotations

from pathlib import Path

from ..reporting.report import Report
from ..reporting.viewer3d import ASSETS, VIEWER_DIR
from .stages import STAGES

#: Figures (file stems) shown per stage, in order; a missing one is skipped.
KEY_FIGURES = {
    "build-model": ("error_grid", "spectra"),
    "register": ("landmarks_heat", "dense_heat", "laplacian_heat", "laplacian_overlay"),
    "transfer": ("albedo_mean_face", "segments"),
    "uv": ("texture_maps", "textured_model", "uv_layout"),
    "semantics": ("semantics", "segments"),
    "decimate": ("levels",),
}

_TITLES = {
    "synth": "Synthetic default data",
    "build-model": "Bilinear shape model (II-A)",
    "register": "Registration to the albedo donor (II-B, Fig. 1-2)",
    "transfer": "Albedo and segment transfer (II-B, Fig. 3a, 5)",
    "sample": "Random faces (Fig. 3b)",
    "uv": "UV atlas and texture maps (II-B, Fig. 4)",
    "semantics": "Semantic data (II-C)",
    "decimate": "QSlim pyramid (II-C, Fig. 6)",
}


def _flat(summary: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in summary.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k} "))
        elif isinstance(v, (list, tuple)):
            out[f"{prefix}{k}"] = ", ".join(str(x) for x in v) if v else "-"
        else:
            out[f"{prefix}{k}"] = v
    return out


def write_build_report(ctx, runs) -> Path:
    """Write ``<build>/report/index.html`` from the stage runs; returns its path."""
    r = Report("femtools build: facial expression model with generative albedo texture")
    data = "the synthetic default" if ctx.options.synthetic else \
        f"FaceWarehouse {ctx.options.facewarehouse} and donor {ctx.options.donor}"
    r.add_paragraph(f"Built from {data}. Stages that were unchanged since the last build were skipped "
                    "(their artifacts and figures are the earlier run's).")
    r.add_table([{"stage": s.name, "status": s.status, "seconds": s.seconds, "folder": STAGES[s.name].directory}
                 for s in runs], caption="Stages")
    figure_bytes = sum(_stage_section(r, s, ctx.dir(s.name)) for s in runs)
    if any(s.name == "decimate" for s in runs):
        _add_explorer(r, ctx, figure_bytes)
    return r.write(ctx.out / "report")


def _stage_section(r: Report, s, stage_dir: Path) -> int:
    """One stage's heading, summary, key figures and link; returns the figures' bytes."""
    spec = STAGES[s.name]
    n_bytes = 0
    r.add_heading(_TITLES.get(s.name, s.name))
    if s.summary:
        r.add_key_values(_flat(s.summary), caption=f"{s.name}: summary")
    report_dir = (stage_dir / spec.report).parent if spec.report else None
    for stem in KEY_FIGURES.get(s.name, ()) if report_dir else ():
        png = Report.read_figure(report_dir, stem)
        if png is not None:
            n_bytes += len(png)
            r.add_image(f"{s.name}-{stem}", png, caption=f"{s.name}: {stem.replace('_', ' ')}")
    if s.name == "sample":
        from ..transfer.sample import read_sample

        grid = read_sample(stage_dir).grid_png
        if grid is not None:
            png = Path(grid).read_bytes()
            n_bytes += len(png)
            r.add_image("sample-faces", png,
                        caption="Random identities, expressions and albedos drawn from the priors (Fig. 3b)")
    if spec.report and (stage_dir / spec.report).is_file():
        r.add_link(f"Full {s.name} report", f"../{spec.directory}/{spec.report}")
    return n_bytes


def _add_explorer(r: Report, ctx, figure_bytes: int) -> None:
    """The model explorer's section: the level :func:`~femtools.pipeline.explorer.choose_level`
    picks so that the whole report stays under its budget (page, figures and viewer files counted)."""
    from ..pyramid.artifacts import read_pyramid
    from .explorer import EXPLORER_SCRIPT, MAX_TARGET, REPORT_BUDGET_BYTES, VIEWER_NAME, choose_level

    pyramid = read_pyramid(ctx.dir("decimate"))
    if not pyramid.levels:
        return
    register = ctx.dir("register")
    assets = sum((VIEWER_DIR / a).stat().st_size for a in ASSETS) + EXPLORER_SCRIPT.stat().st_size
    rest = len(r.to_html().encode("utf-8")) + figure_bytes + assets
    data, scene, size = choose_level(pyramid, register if register.is_dir() else None, rest)
    K, L, M = data.dims
    r.add_heading("Model explorer (II-A, II-C)")
    r.add_paragraph(
        f"Pyramid level {data.level} ({len(data.fields[0, 0])} vertices): the first {K} identity, {L} expression "
        f"and {M} albedo components on sliders, in prior standard deviations; the browser synthesises the "
        "shape from the level's core (the bilinear contraction, as BilinearModel.synthesize). The level is the "
        f"finest of at most {MAX_TARGET} vertices that keeps this report under "
        f"{REPORT_BUDGET_BYTES / 1e6:.0f} MB. The toolbar shows or hides the landmarks and contour lines and "
        "switches the colours to the segments or the registration's distance heat maps (the register stage's "
        "colours: hot from 0 to the cap, one cap for all steps, blue above it, grey without a counterpart).")
    r.add_key_values({"level": data.level, "identity sliders": K, "expression sliders": L, "albedo sliders": M,
                      "fields float32 / float16": f"{int((~data.half).sum())} / {int(data.half.sum())}",
                      "float16 error bound (mm)": data.half_bound_mm, "heat map cap (mm)": data.heat_cap_mm or "-",
                      "explorer data (MB)": size / 1e6,
                      "report without it (MB)": rest / 1e6}, caption="explorer")
    r.add_viewer(VIEWER_NAME, scene, caption=f"Model explorer on pyramid level {data.level}", scripts=[EXPLORER_SCRIPT])
