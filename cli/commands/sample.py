"""``femtools sample BUNDLE TRANSFER_DIR OUT_DIR [--uv-dir UV_DIR]``: random textured faces (paper Fig. 3b)."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.transfer.sample import SampleOptions, sample_stage
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result


@click.command("sample")
@click.argument("bundle", type=click.Path(path_type=Path, file_okay=False))
@click.argument("transfer_dir", type=click.Path(path_type=Path, file_okay=False))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--uv-dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="Output of `femtools uv` for this model: also write each face as a textured OBJ "
                   "(face_<kkk>_textured.obj/.mtl/.png, its albedo baked from the uv texture maps).")
@dataclass_options(SampleOptions)
@handle_errors
def command(bundle: Path, transfer_dir: Path, out_dir: Path, uv_dir: Path | None, **kwargs) -> None:
    """Random identities, expressions and albedos from BUNDLE and the albedo model in TRANSFER_DIR.

    Writes OUT_DIR/faces.png (grid), face_<kkk>.obj, face_<kkk>_colors.npy, face_<kkk>.ply (vertex
    colours; opens in colour in MeshLab and Blender), with --uv-dir face_<kkk>_textured.obj/.mtl/.png,
    and parameters.npz, options.json.
    """
    options = make_options(SampleOptions, kwargs)
    with progress_bar("sample") as update:
        r = sample_stage(bundle, transfer_dir, out_dir, options, uv_dir=uv_dir, progress=update)
    echo_result("sample", r)
