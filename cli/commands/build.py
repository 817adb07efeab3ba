"""``femtools build OUT_DIR``: the main job, every model-construction stage, resumable."""

from __future__ import annotations

import json
from pathlib import Path

import click

from femtools.pipeline import PipelineOptions, run_pipeline
from femtools.pipeline.runner import describe_options
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar


@click.command("build")
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False), required=False)
@dataclass_options(PipelineOptions)
@click.option("--set", "overrides", multiple=True, metavar="STAGE.FIELD=VALUE",
              help="Change one stage option, e.g. --set build-model.id_dims=40 "
                   "--set register.dense_max_distance_mm=2.5 --set decimate.levels=6000,3000 (repeatable; lists "
                   "comma-separated without spaces, booleans true/false; --show-options lists every field).")
@click.option("--show-options", is_flag=True,
              help="Print every stage's resolved options (--set applied and checked) as JSON and exit; "
                   "OUT_DIR is not needed.")
@handle_errors
def command(out_dir: Path | None, overrides: tuple, show_options: bool, **kwargs) -> None:
    """Build the whole model into OUT_DIR: synth (no data given) -> build-model -> register ->
    transfer -> uv -> sample -> semantics -> decimate, with one report OUT_DIR/report/index.html.

    Stages whose inputs and options are unchanged since the last build are skipped (--force
    reruns everything); a stage that reruns says why.
    """
    options = make_options(PipelineOptions, kwargs)
    if show_options:
        click.echo(json.dumps(describe_options(options, overrides), indent=2, default=str))
        return
    if out_dir is None:
        raise click.UsageError("missing argument OUT_DIR (the build folder)")
    with progress_bar("build") as update:
        r = run_pipeline(out_dir, options, overrides=overrides, progress=update)
    for s in r.stages:
        why = f"  ({'; '.join(s.reasons)})" if s.status == "ran" and s.reasons else ""
        click.echo(f"build: {s.name:12s} {s.status:8s} {s.seconds:7.1f} s{why}")
    click.echo(f"build: {r.seconds:.1f} s; model in {r.out_dir}, report {r.report_html}")
