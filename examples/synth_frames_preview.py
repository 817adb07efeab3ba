"""One synthetic Kinect frame of ``femtools synth-frames``: colour, depth, mask and landmarks.

Usage::

    python examples/synth_frames_preview.py [out.png] [--build BUILD] [--small]

Renders one 640x480 frame (320x240 with ``--small``) of a random person from the priors of the
build in BUILD (default: ``out`` when it holds a finished ``femtools build``, else a build made
under ``out/examples/synth_frames_build``, the ``small`` preset with ``--small``), turned 30
degrees, and writes the four panels to ``out/examples/synth_frames.png`` by default. The README's
picture is made with ``python examples/synth_frames_preview.py docs/images/synth_frames.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def find_build(build: str | None, small: bool) -> Path:
    """The build to render from: given, ``out``, or one made under ``out/examples``."""
    from femtools.errors import InputError
    from femtools.rgbd.synth_frames import read_build

    if build is not None:
        return Path(build)
    try:
        read_build("out")
        return Path("out")
    except InputError:
        pass
    from femtools.pipeline import PipelineOptions, run_pipeline

    out = Path("out/examples/synth_frames_build")
    run_pipeline(out, PipelineOptions(preset="small" if small else "default"))
    return out


def render(out_png: Path, build: Path, *, scale: float = 1.0, seed: int = 7) -> Path:
    from femtools.atomic import write_bytes
    from femtools.rgbd.synth_frames import FrameSynthesizer, preset_options, read_build, sequence_parameters
    from femtools.rgbd.synth_frames_report import frame_figure
    from femtools.rgbd.synth_frames_sample import head_pose, streams

    options = preset_options("default", n_sequences=1, n_frames=1, scale=scale, seed=seed)
    inputs = read_build(build)
    synth = FrameSynthesizer(inputs, options)
    rngs = streams(seed, 1)[0]
    p = sequence_parameters(inputs.model, inputs.albedo.n_components, options, rngs, synth.color_camera,
                            synth.centre_model)[0]
    # a fixed, telling pose: turned 30 degrees to the subject's left, slightly from above, at 0.8 m
    angles, centre = (8.0, 30.0, 4.0), np.array([0.0, 0.0, 800.0])
    p.update(angles_deg=np.array(angles), head_centre_cam=centre,
             pose=head_pose(*angles, centre, synth.centre_model))
    V = inputs.model.synthesize(p["alpha"], p["beta"])
    out = synth.render(V, p, rngs, index=0, timestamp=0.0)
    w, h = synth.color_camera.width, synth.color_camera.height
    png = frame_figure(out["frame"], out["mask"], f"femtools synth-frames: one {w}x{h} Kinect v1 frame "
                       "(yaw +30, pitch +8 deg, 800 mm)")
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    write_bytes(out_png, png)
    return out_png


if __name__ == "__main__":
    argv = sys.argv[1:]
    build_arg = None
    if "--build" in argv:
        i = argv.index("--build")
        build_arg = argv[i + 1]
        del argv[i:i + 2]
    small = "--small" in argv
    args = [a for a in argv if not a.startswith("--")]
    out = Path(args[0]) if args else Path("out/examples/synth_frames.png")  # never a tracked file by default
    p = render(out, find_build(build_arg, small), scale=0.5 if small else 1.0)
    print(f"wrote {p} ({p.stat().st_size / 1024:.0f} KB)")
