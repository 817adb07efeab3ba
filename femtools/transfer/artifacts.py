"""The ``transfer`` stage's artifact contract: its file names, its writer and its reader.

Other stages read a transfer output only through :func:`read_transfer` (and the pyramid writes
a level's copy only through :func:`write_vertex_arrays`), so the file names live here alone.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import load_npy, read_json, save_npy, write_json
from ..errors import InputError

__all__ = ["TRANSFER_FILES", "TRANSFER_JSON", "TransferOutput", "read_transfer", "write_vertex_arrays"]

#: artifact name -> file name inside a transfer directory
TRANSFER_FILES = {
    "correspondence": "correspondence.npz",
    "albedo_mean": "albedo_mean.npy",
    "albedo_basis": "albedo_basis.npy",
    "albedo_std": "albedo_std.npy",
    "segments_labels": "segments_labels.npy",
    "segments_weights": "segments_weights.npy",
    "segments": "segments.json",
    "transfer": "transfer.json",
    "options": "options.json",
    "report": "qa/index.html",
}
#: the record every transfer output has (the stage's marker)
TRANSFER_JSON = TRANSFER_FILES["transfer"]


@dataclass(frozen=True, eq=False)
class TransferOutput:
    """A ``femtools transfer`` output as read back by :func:`read_transfer`.

    Attributes
    ----------
    directory : Path
    cmap : CorrespondenceMap
        Model -> donor map (``correspondence.npz``); ``cmap.n_vertices`` model vertices.
    albedo : AlbedoModel
        ``mean (n, 3)`` RGB [0, 1], ``basis (3n, M)``, ``std (M,)``.
    segment_labels : (n,) int8 or None
        -1 = no segment.
    segment_weights : (n, S) float64 or None
    segment_names : tuple of str
        Empty when no segments were transferred.
    segments_meta : dict or None
        ``segments.json``.
    meta : dict
        ``transfer.json``.
    bundle_dir : Path or None
        The model bundle the transfer used, resolved against this directory.
    """

    directory: Path
    cmap: object
    albedo: object
    segment_labels: np.ndarray | None
    segment_weights: np.ndarray | None
    segment_names: tuple
    segments_meta: dict | None
    meta: dict
    bundle_dir: Path | None

    @property
    def n_vertices(self) -> int:
        return int(self.cmap.n_vertices)

    def path(self, key: str) -> Path:
        """The file of artifact ``key`` (a key of :data:`TRANSFER_FILES`)."""
        return self.directory / TRANSFER_FILES[key]


def write_vertex_arrays(directory: Path, *, albedo, segment_labels=None, segment_weights=None,
                        segments_meta: dict | None = None) -> list[str]:
    """Write the per-vertex transfer arrays (albedo, segments) into ``directory``.

    Used by the transfer stage and by the pyramid for each level's carried copy. Returns the file
    names written.
    """
    from .albedo import save_albedo

    save_albedo(directory, albedo)
    written = [TRANSFER_FILES[k] for k in ("albedo_mean", "albedo_basis", "albedo_std")]
    if segment_labels is not None:
        save_npy(directory / TRANSFER_FILES["segments_labels"], segment_labels)
        written.append(TRANSFER_FILES["segments_labels"])
    if segment_weights is not None:
        save_npy(directory / TRANSFER_FILES["segments_weights"], segment_weights)
        written.append(TRANSFER_FILES["segments_weights"])
    if segments_meta is not None:
        write_json(directory / TRANSFER_FILES["segments"], segments_meta)
        written.append(TRANSFER_FILES["segments"])
    return written


def read_transfer(directory: str | os.PathLike, *, n_vertices: int | None = None,
                  correspondence: bool = True, carried: bool = False) -> TransferOutput:
    """Read and validate a ``femtools transfer`` output (or a pyramid level's carried copy).

    Parameters
    ----------
    directory : path-like
    n_vertices : int, optional
        Expected model vertex count (checked against every per-vertex array).
    correspondence : bool
        Read ``correspondence.npz`` (else ``cmap`` is None).
    carried : bool
        ``directory`` is a pyramid level's carried copy (no ``transfer.json``, no map).

    Raises
    ------
    InputError
        Naming the folder when it is not a transfer output, or the file that is missing or bad.
    """
    from ..stage import open_output, resolve_recorded
    from .albedo import load_albedo
    from .correspondence import load_map

    correspondence = correspondence and not carried
    if carried:  # a pyramid level's copy: no record of its own
        d, meta = Path(directory), None
        if not d.is_dir():
            raise InputError(d, "level directory does not exist: run `femtools decimate` first")
    else:
        d, meta = open_output(directory, TRANSFER_JSON, "transfer")
    cmap = None
    if correspondence:
        map_p = d / TRANSFER_FILES["correspondence"]
        if not map_p.is_file():
            raise InputError(map_p, "missing: run `femtools transfer` first (the model -> donor map)")
        cmap = load_map(map_p)
        n_vertices = cmap.n_vertices if n_vertices is None else n_vertices
        if cmap.n_vertices != n_vertices:
            raise InputError(map_p, f"maps {cmap.n_vertices} model vertices, expected {n_vertices}")
    albedo = load_albedo(d)
    n = len(albedo.mean) if n_vertices is None else n_vertices
    if len(albedo.mean) != n:
        raise InputError(d / TRANSFER_FILES["albedo_mean"], f"{len(albedo.mean)} rows, expected {n} model vertices")
    labels = weights = seg_meta = None
    names: tuple = ()
    seg_p = d / TRANSFER_FILES["segments"]
    if seg_p.is_file():
        seg_meta = read_json(seg_p)
        if not isinstance(seg_meta, dict) or not isinstance(seg_meta.get("names"), list):
            raise InputError(seg_p, "does not list the segment names ('names')")
        names = tuple(str(x) for x in seg_meta["names"])
        for key in ("segments_labels", "segments_weights"):
            p = d / TRANSFER_FILES[key]
            if not p.is_file():
                continue
            a = load_npy(p)
            if len(a) != n:
                raise InputError(p, f"{len(a)} rows but the model has {n} vertices")
            if key == "segments_weights" and (a.ndim != 2 or a.shape[1] != len(names)):
                raise InputError(p, f"expected ({n}, {len(names)}) weights, got {a.shape}")
            if key == "segments_labels":
                labels = a
            else:
                weights = a
    bundle = None
    if isinstance(meta, dict) and meta.get("bundle_dir"):
        bundle = resolve_recorded(d, meta["bundle_dir"])
    return TransferOutput(directory=d, cmap=cmap, albedo=albedo, segment_labels=labels, segment_weights=weights,
                          segment_names=names, segments_meta=seg_meta, meta=meta if isinstance(meta, dict) else {},
                          bundle_dir=bundle)
