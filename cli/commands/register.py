"""``femtools register BUNDLE DONOR OUT_DIR``: the bilinear model onto the albedo donor (paper II-B)."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.registration.stage import RegisterOptions, register_stage
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result


@click.command("register")
@click.argument("bundle", type=click.Path(path_type=Path))
@click.argument("donor", type=click.Path(path_type=Path))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--landmarks-model", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="landmark file of the model (default, for a synthetic donor: the one its `femtools synth` output holds)")
@click.option("--landmarks-donor", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="landmark file of the donor (default, for a synthetic donor: the one its `femtools synth` output holds)")
@dataclass_options(RegisterOptions)
@handle_errors
def command(bundle: Path, donor: Path, out_dir: Path, landmarks_model: Path | None,
            landmarks_donor: Path | None, **kwargs) -> None:
    """Register the model BUNDLE to the DONOR (BFM .mat / .h5) in three steps into OUT_DIR.

    Step 1 fits pose and identity to the landmarks, step 2 to dense closest-point pairs, step 3
    deforms the mesh non-rigidly (Laplacian editing); QA report in OUT_DIR/qa/index.html.
    """
    options = make_options(RegisterOptions, kwargs)
    with progress_bar("register") as update:
        r = register_stage(bundle, donor, out_dir, options, landmarks_model=landmarks_model,
                           landmarks_donor=landmarks_donor, progress=update)
    echo_result("register", r, report=r.report_html)
