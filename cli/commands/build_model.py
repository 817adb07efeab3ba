"""``femtools build-model DATASET OUT_DIR``: the bilinear shape model (paper section II-A)."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.model.stage import BuildModelOptions, build_model_stage
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result


@click.command("build-model")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@dataclass_options(BuildModelOptions)
@handle_errors
def command(dataset: Path, out_dir: Path, **kwargs) -> None:
    """Build the bilinear model from a FaceWarehouse-layout DATASET into the bundle OUT_DIR.

    HOSVD of the identities x expressions x vertices tensor, truncated (default 50 identity and 25
    expression dims), with Gaussian priors; QA report in OUT_DIR/qa/index.html.
    """
    options = make_options(BuildModelOptions, kwargs)
    with progress_bar("build-model") as update:
        r = build_model_stage(dataset, out_dir, options, progress=update)
    echo_result("build-model", r, report=r.report_html)
