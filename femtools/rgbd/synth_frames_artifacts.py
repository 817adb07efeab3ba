"""The ``synth-frames`` stage's artifact contract: its file names and :func:`read_synth_frames`.

Layout of an output (``S`` sequences of ``N`` frames each)::

    OUT/synth_frames.json            the record (marker): build read, cameras, sequences, figures
    OUT/options.json                 provenance
    OUT/seq_000/ ...                 one generic RGB-D folder per sequence (femtools.rgbd.folder):
                                     intrinsics.json, depth_intrinsics.json, depth_to_color.json,
                                     color/N.png, depth/N.png (mm, depth camera), landmarks.csv
                                     (scheme inner49_contour17), timestamps.csv; with
                                     ``format``: the same with color/N.jpg (jpeg), a TUM RGB-D
                                     folder (tum), or seq_000.mp4 with seq_000.landmarks.csv and
                                     seq_000.intrinsics.json beside it (mp4;
                                     femtools.rgbd.synth_frames_formats)
    OUT/biwi/01/ ...                 the same frames as a Biwi sequence (with ``biwi=true``)
    OUT/truth/seq_000/parameters.npz every parameter per frame (keys in :data:`TRUTH_KEYS`)
    OUT/truth/seq_000/parameters.json the same as JSON
    OUT/truth/seq_000/vertices.npy   (N, n, 3) float32, mm: the true posed full-resolution
                                     vertices in the colour camera frame
    OUT/qa/index.html                figures: colour, depth, mask, landmarks of a few frames

Other code reads an output only through :func:`read_synth_frames`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import read_json
from ..errors import InputError
from ..geometry.camera import Camera

__all__ = ["SYNTH_FRAMES_FILES", "SYNTH_FRAMES_JSON", "TRUTH_FILES", "TRUTH_KEYS", "sequence_dirname",
           "biwi_dirname", "truth_dirname", "SynthSequence", "SynthFramesOutput", "read_synth_frames"]

#: artifact name -> file name inside a synth-frames output
SYNTH_FRAMES_FILES = {
    "record": "synth_frames.json",
    "options": "options.json",
    "report": "qa/index.html",
    "truth": "truth",
    "biwi": "biwi",
}
#: the record every synth-frames output has (the stage's marker)
SYNTH_FRAMES_JSON = SYNTH_FRAMES_FILES["record"]
#: file names inside one sequence's truth folder
TRUTH_FILES = {"parameters": "parameters.npz", "parameters_json": "parameters.json", "vertices": "vertices.npy"}
#: keys of ``parameters.npz`` (per frame unless noted): shapes in docs/artifacts.md
TRUTH_KEYS = ("frame", "timestamp", "alpha", "beta", "albedo_coeffs", "sh", "R", "t", "angles_deg",
              "head_centre_cam", "landmark_vertices", "landmarks_true", "landmarks", "occluder_cam",
              "K_color", "K_depth", "image_size", "depth_to_color", "head_centre_model")


def sequence_dirname(k: int) -> str:
    """Frame folder of sequence ``k`` (0-based): ``seq_000``."""
    return f"seq_{int(k):03d}"


def biwi_dirname(k: int) -> str:
    """Biwi folder of sequence ``k`` (0-based), numbered from 01 as the release: ``biwi/01``."""
    return f"{SYNTH_FRAMES_FILES['biwi']}/{int(k) + 1:02d}"


def truth_dirname(k: int) -> str:
    """Truth folder of sequence ``k``: ``truth/seq_000``."""
    return f"{SYNTH_FRAMES_FILES['truth']}/{sequence_dirname(k)}"


@dataclass(frozen=True)
class SynthSequence:
    """One sequence of a synth-frames output.

    Attributes
    ----------
    name : str
        ``seq_000``.
    frames_dir : Path
        The generic RGB-D folder.
    biwi_dir : Path or None
    truth_dir : Path
    n_frames : int
    """

    name: str
    frames_dir: Path
    biwi_dir: Path | None
    truth_dir: Path
    n_frames: int
    format: str = "folder"

    def frames(self, **kwargs):
        """The frames, lazy: :func:`femtools.rgbd.folder.read_folder` (``kwargs`` go to it) of a
        folder or jpeg sequence; through :func:`femtools.rgbd.open.open_sequence` a TUM folder
        (with its landmarks) or an MP4 (its landmarks and camera from the sidecars).

        ``max_missing`` defaults to 1.0: a synthetic landmark is missing only where its vertex is
        hidden or off the image, which at large yaw is more than the readers' default 25%.
        """
        if self.format == "tum":
            from .open import open_sequence

            return open_sequence(self.frames_dir, **kwargs)
        if self.format == "mp4":
            from .open import open_sequence
            from .synth_frames_formats import mp4_sidecars

            side = mp4_sidecars(self.frames_dir)
            kwargs.setdefault("landmarks", side["landmarks"])
            kwargs.setdefault("camera", Camera.read(side["intrinsics"]))
            return open_sequence(self.frames_dir, **kwargs)
        from .folder import read_folder

        kwargs.setdefault("max_missing", 1.0)
        return read_folder(self.frames_dir, **kwargs)

    def biwi(self):
        """The Biwi copy (:func:`femtools.rgbd.biwi.read_biwi`); InputError if none was written."""
        from .biwi import read_biwi

        if self.biwi_dir is None:
            raise InputError(self.frames_dir.parent, "has no Biwi copy: run `femtools synth-frames` with --biwi")
        return read_biwi(self.biwi_dir)

    def truth(self) -> dict:
        """``parameters.npz`` as a dict of arrays (:data:`TRUTH_KEYS`)."""
        p = self.truth_dir / TRUTH_FILES["parameters"]
        try:
            with np.load(p, allow_pickle=False) as z:
                out = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError) as exc:
            raise InputError(p, f"not a readable .npz ({exc})") from None
        missing = [k for k in TRUTH_KEYS if k not in out]
        if missing:
            raise InputError(p, f"lacks {', '.join(missing)}")
        return out

    def truth_json(self) -> dict:
        """``parameters.json``."""
        return read_json(self.truth_dir / TRUTH_FILES["parameters_json"])

    def vertices(self, *, mmap: bool = True) -> np.ndarray:
        """``(N, n, 3) float32`` mm: true posed full-resolution vertices, colour camera frame."""
        p = self.truth_dir / TRUTH_FILES["vertices"]
        try:
            V = np.load(p, mmap_mode="r" if mmap else None, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(p, f"not a readable .npy ({exc})") from None
        if V.ndim != 3 or V.shape[0] != self.n_frames or V.shape[2] != 3:
            raise InputError(p, f"expected ({self.n_frames}, n, 3) vertices, got {V.shape}")
        return V


@dataclass(frozen=True)
class SynthFramesOutput:
    """A ``femtools synth-frames`` output as read back by :func:`read_synth_frames`.

    Attributes
    ----------
    directory : Path
    meta : dict
        ``synth_frames.json``.
    sequences : tuple of SynthSequence
    build_dir : Path or None
        The build the frames were rendered from, resolved against ``directory``.
    """

    directory: Path
    meta: dict
    sequences: tuple
    build_dir: Path | None

    @property
    def n_frames(self) -> int:
        return sum(s.n_frames for s in self.sequences)


def read_synth_frames(directory: str | os.PathLike) -> SynthFramesOutput:
    """Read and check a ``femtools synth-frames`` output (every listed folder and truth file).

    Raises
    ------
    InputError
        Naming the folder when it is not a synth-frames output, or the file that is missing.
    """
    from ..stage import open_output, resolve_recorded

    d, meta = open_output(directory, SYNTH_FRAMES_JSON, "synth-frames")
    p = d / SYNTH_FRAMES_JSON
    if not isinstance(meta.get("sequences"), list):
        raise InputError(p, "does not list the sequences")
    seqs = []
    for s in meta["sequences"]:
        frames_dir = d / s["frames"]
        fmt = s.get("format", "folder")
        if not {"tum": frames_dir / "rgb.txt", "mp4": frames_dir}.get(fmt, frames_dir / "intrinsics.json").is_file():
            raise InputError(frames_dir, f"sequence {s['name']} listed in {SYNTH_FRAMES_JSON} is missing")
        truth_dir = d / s["truth"]
        for f in TRUTH_FILES.values():
            if not (truth_dir / f).is_file():
                raise InputError(truth_dir / f, f"missing (truth of sequence {s['name']})")
        biwi = d / s["biwi"] if s.get("biwi") else None
        if biwi is not None and not (biwi / "depth.cal").is_file():
            raise InputError(biwi, f"Biwi copy of sequence {s['name']} listed in {SYNTH_FRAMES_JSON} is missing")
        seqs.append(SynthSequence(name=s["name"], frames_dir=frames_dir, biwi_dir=biwi, truth_dir=truth_dir,
                                  n_frames=int(s["n_frames"]), format=fmt))
    build = resolve_recorded(d, meta["build_dir"]) if meta.get("build_dir") else None
    return SynthFramesOutput(directory=d, meta=meta, sequences=tuple(seqs), build_dir=build)
