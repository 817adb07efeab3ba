"""``femtools batch BUILD MANIFEST OUT``: many fit / track jobs on Dask (or a process pool)."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.batch.options import BatchOptions
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result

#: Exit status when the batch ran but some of its jobs failed (2 and 3 are bad input and i/o).
EXIT_JOBS_FAILED = 1
#: Exit status when no job failed but some results are not usable (as fit's and track's 4).
EXIT_RESULTS_UNUSABLE = 4


@click.command("batch")
@click.argument("build_dir", type=click.Path(path_type=Path, file_okay=False))
@click.argument("manifest", type=click.Path(path_type=Path, dir_okay=False))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@dataclass_options(BatchOptions)
@handle_errors
def command(build_dir: Path, manifest: Path, out_dir: Path, **kwargs) -> None:
    """Run the jobs MANIFEST lists (fit a frame, track a sequence) on the build BUILD_DIR.

    MANIFEST is JSON ({"jobs": [{"id": "s01", "kind": "track", "sequence": "path"}, ...]}) or JSON
    lines, paths relative to its folder (docs/batch.md). Writes OUT_DIR/jobs/<id>/ per job,
    OUT_DIR/batch.json, OUT_DIR/errors/<id>.txt for failed jobs and OUT_DIR/report/index.html.
    A rerun skips the jobs finished with the same spec, options, inputs and build. Exits 1 when
    a job failed (the others still ran), 4 when none failed but a result is not usable (a fit
    diverged or unreliable, a track failed), 2 for a bad manifest, build, option or scheduler.
    """
    from femtools.batch.stage import batch_stage, interruption_note

    options = make_options(BatchOptions, kwargs)
    try:
        with progress_bar("batch") as update:
            r = batch_stage(build_dir, manifest, out_dir, options, progress=update)
    except (KeyboardInterrupt, SystemExit):  # Ctrl-C, SIGTERM: say what was kept
        note = interruption_note(out_dir)
        if note:
            click.echo(f"batch: {note}", err=True)
        raise
    echo_result("batch", r, report=r.paths.get("report"))
    for rec in r.failed:
        tb = f" (traceback {r.out_dir / rec.error['traceback']})" if rec.error.get("traceback") else ""
        click.echo(f"batch: job {rec.id} failed: {rec.error['type']}: {rec.error['message']}{tb}", err=True)
    for rec in r.unusable:
        click.echo(f"batch: job {rec.id}: result {rec.summary['status']}: {rec.summary.get('reason', '')} "
                   f"(see {r.out_dir / 'jobs' / rec.id})", err=True)
    if r.failed:
        raise SystemExit(EXIT_JOBS_FAILED)
    if r.unusable:
        raise SystemExit(EXIT_RESULTS_UNUSABLE)
