"""``femtools synth OUT_DIR``: write the procedural synthetic default in the real formats."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.synth import PRESETS, SynthOptions, preset_options, synthesize
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result


@click.command("synth")
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--preset", type=click.Choice(sorted(PRESETS)), default="default", show_default=True,
              help="Base option set (small = 20 x 10 for tests); options given explicitly override it.")
@dataclass_options(SynthOptions)
@handle_errors
def command(out_dir: Path, preset: str, **kwargs) -> None:
    """Write a synthetic FaceWarehouse dataset and BFM 2009 donor into OUT_DIR.

    OUT_DIR/FaceWarehouse/Tester_<k>/Blendshape/{shape.bs,shape_0.obj},
    OUT_DIR/BFM/01_MorphableModel.mat, OUT_DIR/semantics/landmarks26_*.json, OUT_DIR/synth.json,
    OUT_DIR/options.json.
    """
    # Only the options the user typed override the preset; the rest come from the preset.
    options = make_options(SynthOptions, kwargs, base=preset_options(preset))
    with progress_bar("synth") as update:
        r = synthesize(out_dir, options, progress=update)
    echo_result("synth", r)
