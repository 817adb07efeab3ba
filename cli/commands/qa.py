"""``femtools qa PATH OUT_DIR``: mesh / dataset / donor QA report."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.qa.stage import QAOptions, qa_stage
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result


@click.command("qa")
@click.argument("path", type=click.Path(path_type=Path))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@dataclass_options(QAOptions)
@handle_errors
def command(path: Path, out_dir: Path, **kwargs) -> None:
    """QA of a mesh (.obj/.ply), a FaceWarehouse-layout directory or a BFM donor (.mat/.h5).

    Writes OUT_DIR/qa.json, OUT_DIR/index.html with figures, and OUT_DIR/options.json.
    """
    options = make_options(QAOptions, kwargs)
    with progress_bar("qa") as update:
        r = qa_stage(path, out_dir, options, progress=update)
    echo_result("qa", r, report=r.report_path)
