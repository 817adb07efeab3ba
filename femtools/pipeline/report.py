"""The one HTML QA report of a build: every stage's status, summary and key figures.

Figures are taken from the stages' own reports (``<stage>/qa/figures/*.png``, and the sample
grid), so the build report costs no rendering; each section links to the stage's full report.
"""

from __future__ import annotations

from pathlib import Path

from ..reporting.report import Report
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
    for s in runs:
        spec = STAGES[s.name]
        stage_dir = ctx.dir(s.name)
        r.add_heading(_TITLES.get(s.name, s.name))
        if s.summary:
            r.add_key_values(_flat(s.summary), caption=f"{s.name}: summary")
        report_dir = (stage_dir / spec.report).parent if spec.report else None
        for stem in KEY_FIGURES.get(s.name, ()) if report_dir else ():
            png = Report.read_figure(report_dir, stem)
            if png is not None:
                r.add_image(f"{s.name}-{stem}", png, caption=f"{s.name}: {stem.replace('_', ' ')}")
        if s.name == "sample":
            from ..transfer.sample import read_sample

            grid = read_sample(stage_dir).grid_png
            if grid is not None:
                r.add_image("sample-faces", Path(grid).read_bytes(),
                            caption="Random identities, expressions and albedos drawn from the priors (Fig. 3b)")
        if spec.report and (stage_dir / spec.report).is_file():
            r.add_link(f"Full {s.name} report", f"../{spec.directory}/{spec.report}")
    return r.write(ctx.out / "report")
