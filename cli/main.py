"""``femtools`` command-line entry point: a lazy click group of stage subcommands.

Subcommand modules (and through them numpy and the stage libraries) are imported only when
that subcommand runs, so ``femtools --help`` and ``femtools --version`` stay instant.
"""

from __future__ import annotations

import importlib
import warnings

import click

from femtools import __version__

#: name -> (module path, one-line help shown by ``femtools --help``), in pipeline order.
COMMANDS: dict[str, tuple[str, str]] = {
    "build": ("femtools_cli.commands.build", "The main job: every stage below in order, resumable, one report."),
    "synth": ("femtools_cli.commands.synth", "Write the procedural synthetic FaceWarehouse + BFM data."),
    "build-model": ("femtools_cli.commands.build_model", "Build the bilinear (HOSVD) shape model bundle."),
    "register": ("femtools_cli.commands.register", "Register the model to the albedo donor (3 steps, Fig. 2)."),
    "transfer": ("femtools_cli.commands.transfer", "Transfer the donor's albedo model and segments to the model."),
    "sample": ("femtools_cli.commands.sample", "Render random faces: identity, expression and albedo (Fig. 3b)."),
    "uv": ("femtools_cli.commands.uv", "UV-unwrap the donor, bake albedo texture maps, give the model UVs (Fig. 4)."),
    "semantics": ("femtools_cli.commands.semantics", "Upper face, 49 landmarks, 17 contours and segments as JSON (II-C)."),
    "decimate": ("femtools_cli.commands.decimate", "QSlim pyramid (8K/4K/2K) with correspondence maps and carried data (Fig. 6)."),
    "synth-frames": ("femtools_cli.commands.synth_frames", "Synthetic Kinect v1 frames and sequences with truth, rendered from a build."),
    "fit": ("femtools_cli.commands.fit", "Fit the model to one RGB-D (or RGB) frame, coarse-to-fine over the pyramid (III-A)."),
    "track": ("femtools_cli.commands.track", "Track expressions over an RGB-D sequence with identity and albedo fixed (III-B)."),
    "batch": ("femtools_cli.commands.batch", "Run many fit/track jobs from a manifest on Dask (or a process pool)."),
    "qa": ("femtools_cli.commands.qa", "Mesh / dataset QA: topology, holes, edge lengths, figure."),
    "datasets": ("femtools_cli.commands.datasets", "Check a local copy of a licensed dataset."),
    "export-mesh": ("femtools_cli.commands.export_mesh", "Write the donor mean / FaceWarehouse template / mean face to mark landmarks on."),
    "export-rig": ("femtools_cli.commands.export_rig", "The model as a glTF 2.0 rig: mean face, expression morph targets, texture (.glb)."),
    "landmarks": ("femtools_cli.commands.landmarks", "Landmark files: import MeshLab PickPoints (.pp); detect 2-D landmarks in frames."),
    "view": ("femtools_cli.commands.view", "Serve a report (its 3-D views) on 127.0.0.1 and open it in the browser."),
}


class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        module = importlib.import_module(COMMANDS[name][0])
        return module.command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        # Static help text: listing must not import every stage.
        with formatter.section("Stages"):
            formatter.write_dl([(name, text) for name, (_, text) in COMMANDS.items()])


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="femtools")
def main() -> None:
    """femtools: build a facial expression model with generative albedo texture.

    Each stage reads inspectable artifacts and writes new ones (atomically) with an
    options.json and a QA report beside them. Run ``femtools STAGE --help`` for its options.
    """
    import signal

    # SIGTERM (a batch scheduler's kill, a closed terminal) unwinds like Ctrl-C: the stage's
    # temporary output is removed and the earlier artifact stays as it was.
    signal.signal(signal.SIGTERM, _terminate)
    warnings.showwarning = _show_warning


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    # femtools' own warnings (a donor wound inward, ...) already name the file and the problem:
    # one line, like the errors; anyone else's keep Python's form with the source line.
    if category.__module__.split(".")[0] == "femtools":
        click.echo(f"femtools: warning: {message}", err=True)
    else:
        _python_showwarning(message, category, filename, lineno, file, line)


_python_showwarning = warnings.showwarning


def _terminate(signum, frame) -> None:
    raise SystemExit(128 + signum)


if __name__ == "__main__":  # pragma: no cover
    main()
