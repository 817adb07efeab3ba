"""``femtools transfer REGISTER_DIR DONOR OUT_DIR``: albedo model and segments on the model (paper II-B, II-C)."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.transfer.stage import TransferOptions, transfer_stage
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result


@click.command("transfer")
@click.argument("register_dir", type=click.Path(path_type=Path, file_okay=False))
@click.argument("donor", type=click.Path(path_type=Path, dir_okay=False))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--bundle", "bundle", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="model bundle (default: the one the registration in REGISTER_DIR records)")
@click.option("--map", "map_path", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="reuse a saved correspondence.npz instead of computing the map")
@dataclass_options(TransferOptions)
@handle_errors
def command(register_dir: Path, donor: Path, out_dir: Path, bundle: Path | None, map_path: Path | None,
            **kwargs) -> None:
    """Transfer DONOR's PCA albedo and segments to the registered model in REGISTER_DIR.

    Writes OUT_DIR/{correspondence.npz, albedo_mean.npy, albedo_basis.npy, albedo_std.npy,
    segments_labels.npy, segments_weights.npy, segments.json, transfer.json, options.json} and
    the QA report OUT_DIR/qa/index.html.
    """
    options = make_options(TransferOptions, kwargs)
    with progress_bar("transfer") as update:
        r = transfer_stage(register_dir, donor, out_dir, options, bundle_dir=bundle, correspondence=map_path,
                           progress=update)
    echo_result("transfer", r, report=r.paths.get("report"))
