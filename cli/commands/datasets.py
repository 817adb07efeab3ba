"""``femtools datasets check PATH``: verify a local copy of a licensed dataset."""

from __future__ import annotations

import json
from pathlib import Path

import click

from femtools.datasets.manifest import DATASETS, load_manifest
from femtools.datasets_check import CheckOptions, check_dataset
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar


@click.group("datasets")
def command() -> None:
    """Licensed datasets: what each must contain (data_manifests/) and checks of local copies."""


@command.command("check")
@click.argument("path", type=click.Path(path_type=Path))
@dataclass_options(CheckOptions)
@click.option("--json", "json_out", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Also write the check report as JSON to this file.")
@handle_errors
def check(path: Path, json_out: Path | None, **kwargs) -> None:
    """Check PATH (a FaceWarehouse root, a BFM .mat/.h5, the ICT npz, a Biwi folder) against its manifest.

    Reads headers and sizes (every frame's depth run lengths for Biwi, with a progress bar).
    Exits 1 when any check fails.
    """
    from femtools.atomic import write_json

    options = make_options(CheckOptions, kwargs)
    with progress_bar("datasets check") as update:
        report = check_dataset(path, None if options.name == "auto" else options.name, strict=options.strict,
                               progress=update)
    click.echo(f"datasets check: {report.name} at {report.path}")
    for name, ok, detail in report.checks:
        click.echo(f"  [{'ok' if ok else 'FAIL'}] {name}: {detail}")
    if json_out is not None:
        write_json(json_out, report.to_dict())
    click.echo("datasets check: " + ("all checks passed" if report.ok else "FAILED"))
    if not report.ok:
        raise SystemExit(1)


@command.command("list")
def list_() -> None:
    """List the datasets femtools knows, with how to obtain each."""
    for name in DATASETS:
        man = load_manifest(name)
        click.echo(f"{name}: {man.get('title', man.get('name', name))}")
        how = man.get("how_to_obtain") or man.get("obtain")
        if how:
            click.echo(f"  obtain: {how if isinstance(how, str) else json.dumps(how)}")
