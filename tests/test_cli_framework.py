"""The thin CLI: lazy stage listing, version, and the options-dataclass -> click mapping."""

import dataclasses
import subprocess
import sys
from typing import Literal

import click
import pytest
from click.testing import CliRunner

from femtools import __version__
from femtools.errors import OptionsError
from femtools_cli.main import COMMANDS, main
from femtools_cli.options import dataclass_options, make_options


def test_help_lists_stages_and_version():
    r = CliRunner().invoke(main, ["--help"])
    assert r.exit_code == 0
    for name in COMMANDS:
        assert name in r.output
    r = CliRunner().invoke(main, ["--version"])
    assert r.exit_code == 0 and __version__ in r.output


def test_help_imports_no_heavy_library():
    code = (
        "import sys\n"
        "from click.testing import CliRunner\n"
        "from femtools_cli.main import main\n"
        "r = CliRunner().invoke(main, ['--help'])\n"
        "assert r.exit_code == 0, r.output\n"
        "heavy = [m for m in ('numpy', 'open3d', 'pyvista', 'vtk', 'pymeshlab', 'igl', 'scipy', 'h5py') if m in sys.modules]\n"
        "print(','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Opts:
    id_dims: int = dataclasses.field(default=50, metadata={"help": "identity dims"})
    threshold_mm: float = dataclasses.field(default=3.0, metadata={"help": "outlier distance"})
    grid: tuple[int, ...] = dataclasses.field(default=(5, 10), metadata={"help": "a grid"})
    mode: Literal["bs", "obj"] = dataclasses.field(default="bs", metadata={"help": "source"})
    level: Literal[1, 2] = dataclasses.field(default=1, metadata={"help": "int literal"})
    fast: bool = dataclasses.field(default=False, metadata={"help": "go fast"})

    def __post_init__(self):
        if self.id_dims < 1:
            raise ValueError("id_dims must be >= 1")


@click.command()
@dataclass_options(_Opts)
def _cmd(**kwargs):
    click.echo(repr(make_options(_Opts, kwargs)))


def test_every_field_is_an_option_with_help_and_default():
    r = CliRunner().invoke(_cmd, ["--help"])
    for flag in ("--id-dims", "--threshold-mm", "--grid", "--mode", "--level", "--fast / --no-fast"):
        assert flag in r.output
    assert "identity dims" in r.output and "default: 50" in r.output.replace("  ", " ")


def test_values_round_trip_into_the_dataclass():
    r = CliRunner().invoke(_cmd, [])
    assert r.output.strip() == repr(_Opts())
    r = CliRunner().invoke(_cmd, ["--id-dims", "7", "--grid", "1,2,3", "--mode", "obj", "--level", "2", "--fast"])
    assert r.exit_code == 0, r.output
    assert r.output.strip() == repr(_Opts(id_dims=7, grid=(1, 2, 3), mode="obj", level=2, fast=True))


def test_bad_values_are_reported():
    r = CliRunner().invoke(_cmd, ["--grid", "1,x"])
    assert r.exit_code != 0 and isinstance(r.exception, OptionsError)
    assert str(r.exception) == "--grid: 'x' is not a whole number"
    with pytest.raises(OptionsError, match="--id-dims: id_dims must be >= 1"):
        make_options(_Opts, {"id_dims": "0"})


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Step:
    max_distance_mm: float = dataclasses.field(default=3.0, metadata={"help": "reject beyond"})

    def __post_init__(self):
        if not self.max_distance_mm > 0:
            raise OptionsError(f"max_distance_mm must be > 0, got {self.max_distance_mm}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Nested:
    dense: _Step = dataclasses.field(default_factory=lambda: _Step(max_distance_mm=2.0), metadata={"help": "step"})
    render: bool = dataclasses.field(default=True, metadata={"help": "figures"})


def test_nested_options_are_flattened_with_the_parent_default():
    @click.command()
    @dataclass_options(_Nested)
    def cmd(**kwargs):
        click.echo(repr(make_options(_Nested, kwargs)))

    r = CliRunner().invoke(cmd, ["--help"])
    assert "--dense-max-distance-mm" in r.output and "default: 2.0" in r.output.replace("  ", " ")
    r = CliRunner().invoke(cmd, ["--dense-max-distance-mm", "2.5", "--no-render"])
    assert r.output.strip() == repr(_Nested(dense=_Step(max_distance_mm=2.5), render=False))
    # the step's own message names its field; the user is told the flag they typed
    with pytest.raises(OptionsError, match=r"^--dense-max-distance-mm: dense_max_distance_mm must be > 0"):
        make_options(_Nested, {"dense_max_distance_mm": "-1"})


def test_femtools_warnings_are_one_line(donor, tmp_path):
    """A femtools warning (here: a donor wound inward, turned outward on read) prints as one
    ``femtools: warning:`` line naming the file, not as Python's warning with file, line and
    source (issue 17: `export-mesh` and `qa` printed the raw form)."""
    from femtools.datasets.bfm2017 import write_bfm2017
    from femtools.geometry.orientation import reverse_faces

    h5 = write_bfm2017(tmp_path / "cw.h5", dataclasses.replace(donor, F=reverse_faces(donor.F)))
    res = subprocess.run([sys.executable, "-m", "femtools_cli.main", "export-mesh", str(h5), str(tmp_path / "m.ply")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"femtools: warning: {h5}: "), res.stderr
    assert "face inward" in lines[0] and "Warning" not in lines[0], res.stderr
