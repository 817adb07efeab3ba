"""The HTML report of a batch: headline figures, every job, what users compare across jobs, a
timeline per worker, the failures, and each job's report (its 3-D view) one click away.

The 3-D views stay in the jobs' own reports (``jobs/<id>/qa/index.html``, each with its scene and
viewer files): the batch page only links to them, at the view (``#viewer-<name>``), so it stays a
few kilobytes for any number of jobs and every link opens from ``file://``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..reporting.report import Report

__all__ = ["batch_report", "timeline_png", "comparison_row", "job_report_link"]

#: a job's report folders, as its kinds write them (fit and track: ``qa``)
REPORT_DIRS = ("qa", "report")


def timeline_png(records) -> bytes | None:
    """One bar per job that ran now, on its worker's row (time from the first start, s), as PNG.

    Shows the parallelism the engine reached: two workers busy side by side, or one idle.
    None when no job ran in this batch.
    """
    ran = [r for r in records if r.status in ("done", "failed") and r.started is not None and r.seconds is not None]
    if not ran:
        return None
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    workers = sorted({r.worker for r in ran})
    t0 = min(r.started for r in ran)
    fig = Figure(figsize=(8.0, 0.6 + 0.45 * len(workers)), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for r in ran:
        y = workers.index(r.worker)
        colour = "#2e86c1" if r.status == "done" else "#c0392b"
        ax.barh(y, r.seconds, left=r.started - t0, height=0.6, color=colour, edgecolor="white")
        ax.text(r.started - t0 + r.seconds / 2, y, r.id, ha="center", va="center", fontsize=7, color="white",
                clip_on=True)
    ax.set_yticks(range(len(workers)), workers, fontsize=8)
    ax.set_xlabel("seconds since the first job started (blue done, red failed)")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", facecolor="white")
    return buf.getvalue()


def _number(summary: dict, *keys):
    for k in keys:
        v = summary.get(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            return float(v)
    return None


def comparison_row(record) -> dict:
    """What users compare across jobs, from a job's record and its kind's summary.

    Landmark and depth RMS are a fit's own figures or a track's medians over its fitted frames;
    fps is a track's tracking rate (frames over the per-frame tracking time) or, for a fit, one
    frame over the fit's seconds. A figure the job does not have (a failed job, another kind,
    a fit without depth) is None.
    """
    s = record.summary or {}
    fps = _number(s, "fps")
    if fps is None and record.kind == "fit":
        sec = _number(s, "seconds")
        fps = 1.0 / sec if sec else None
    return {"job": record.id, "kind": record.kind, "status": record.status,
            "result": s.get("status") if isinstance(s.get("status"), str) else None,
            "landmark RMS px": _number(s, "landmark_rms_px", "landmark_rms_px_median"),
            "depth RMS mm": _number(s, "depth_rms_mm", "depth_rms_mm_median"),
            "fps": fps, "frames": s.get("frames") if record.kind == "track" else None}


def job_report_link(out: Path, job_id: str) -> tuple[str, str] | None:
    """``(href, text)`` of a job's report relative to ``OUT/report/``: at its first 3-D view
    (``#viewer-<name>``, from the report's ``report.json``) when it has one; None without a report."""
    for sub in REPORT_DIRS:
        folder = out / "jobs" / job_id / sub
        if not (folder / "index.html").is_file():
            continue
        href = f"../jobs/{job_id}/{sub}/index.html"
        try:
            blocks = json.loads((folder / "report.json").read_text(encoding="utf-8")).get("blocks", [])
        except (OSError, ValueError, AttributeError):
            blocks = []
        views = [b.get("name") for b in blocks if isinstance(b, dict) and b.get("type") == "viewer" and b.get("name")]
        if views:
            return f"{href}#viewer-{views[0]}", f"{job_id}: 3-D view ({views[0]}) and report"
        return href, f"{job_id}: report"
    return None


def batch_report(result) -> Report:
    """The report of a :class:`~femtools.batch.stage.BatchResult` (written to ``OUT/report/``)."""
    out = Path(result.out_dir)
    rep = Report(f"femtools batch: {len(result.records)} jobs")
    s = result.summary()
    rep.add_key_values({k: v for k, v in s.items() if k not in ("warnings", "failed_jobs")}, caption="Summary")
    for w in result.warnings:
        rep.add_paragraph(f"Warning: {w}")
    rep.add_heading("Jobs")
    rows = []
    for r in result.records:
        err = f"{r.error['type']}: {r.error['message']}" if r.error else None
        rows.append({"job": r.id, "kind": r.kind, "status": r.status, "seconds": r.seconds, "worker": r.worker,
                     "BLAS threads": ", ".join(f"{k} {v}" for k, v in (r.blas_threads or {}).items()) or None,
                     "why it ran": "; ".join(r.reasons) if r.status != "skipped" else None,
                     "error": err[:300] if err else None})
    rep.add_table(rows, caption="Every job of the manifest, in its order (seconds of a skipped job: its earlier run)")
    rep.add_heading("Compare")
    rep.add_table([comparison_row(r) for r in result.records],
                  caption="Per job: its status, the result's status, landmark and depth RMS (a track's medians over "
                          "its fitted frames), fps (a track's tracking rate; a fit: one frame over its seconds)")
    png = timeline_png(result.records)
    if png is not None:
        rep.add_heading("Timeline")
        rep.add_image("timeline", png, caption=f"Jobs of this run per worker ({result.engine})")
    failed = result.failed
    if failed:
        rep.add_heading("Failures")
        for r in failed:
            rep.add_paragraph(f"{r.id} ({r.kind}): {r.error['type']}: {r.error['message']}")
            if r.error.get("traceback"):
                rep.add_link(f"traceback of {r.id}", f"../{r.error['traceback']}")
    linked = [link for r in result.records if r.status != "failed" for link in [job_report_link(out, r.id)] if link]
    if linked:
        rep.add_heading("Job reports")
        rep.add_paragraph("Each job's own report; the link opens it at its interactive 3-D view when it has one.")
        for href, text in linked:
            rep.add_link(text, href)
    return rep
