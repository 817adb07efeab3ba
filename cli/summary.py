"""Print a stage result's :meth:`~femtools.stage.StageResult.summary` (the same figures
``pipeline.json`` and the build report show), its warnings and where it wrote."""

from __future__ import annotations

from typing import Any

import click


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x) for x in v) if v else "-"
    return str(v)


def summary_lines(summary: dict, prefix: str = "") -> list[str]:
    """``key: value`` lines, nested dicts as one line each (``distance_mm: mean 0.1, p95 0.3``)."""
    out = []
    for k, v in summary.items():
        if k == "warnings":
            continue
        if isinstance(v, dict) and v and all(not isinstance(x, dict) for x in v.values()):
            out.append(f"{prefix}{k}: " + ", ".join(f"{kk} {_fmt(vv)}" for kk, vv in v.items()))
        elif isinstance(v, dict):
            out.extend(summary_lines(v, f"{prefix}{k} "))
        else:
            out.append(f"{prefix}{k}: {_fmt(v)}")
    return out


def echo_result(stage: str, result: Any, *, report: Any = None) -> None:
    """Echo ``stage: ...`` lines for a stage result: summary, total time, warnings, output."""
    for line in summary_lines(result.summary()):
        click.echo(f"{stage}: {line}")
    total = (getattr(result, "seconds", None) or {}).get("total")
    if total is not None:
        click.echo(f"{stage}: {total:.1f} s")
    for w in getattr(result, "warnings", ()) or ():
        click.echo(f"{stage}: warning: {w}")
    where = f"{stage}: output {result.out_dir}"
    if report is not None:
        where += f", report {report}"
    click.echo(where)
