"""Meshes to mark landmarks on: the donor's mean, the FaceWarehouse template, a model's mean face.

The registration (paper II-B, step 1) needs the 26 landmarks marked once on the model's
topology and once on the donor (docs/landmarks.md). ``femtools export-mesh SOURCE OUT`` writes
the mesh to mark in a viewer (MeshLab's PickPoints), in the vertex order the landmark file must
index:

- a donor (BFM 2009 ``.mat``, BFM 2017 ``.h5``): its mean shape, with the mean albedo as vertex
  colours in a PLY (donor vertex order: for ``--landmarks-donor``);
- a FaceWarehouse root: the first tester's neutral (``shape_0``) in mm, quads and uv kept
  (the model's vertex order: for ``--landmarks-model``);
- a model bundle (``femtools build-model``): the mean face ``S(mu_alpha, mu_beta)`` on the
  template polygons (also the model's vertex order, a smoother face to mark on).

:func:`read_source_mesh` gives the same vertices without writing (``femtools landmarks
import-pp`` snaps the picked points to them).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["SourceMesh", "ExportResult", "read_source_mesh", "export_mesh", "EXPORT_SUFFIXES"]

#: What :func:`export_mesh` writes, by the output's suffix.
EXPORT_SUFFIXES = (".ply", ".obj")

_EXPECTED = ("expected a donor (.mat / .h5), a FaceWarehouse root (Tester_<k> folders) or a model bundle "
             "(bilinear.json)")


@dataclass(frozen=True, eq=False)
class SourceMesh:
    """A mesh read by :func:`read_source_mesh`.

    Attributes
    ----------
    V : (n, 3) float64, mm
    faces : (m, k) int64 or tuple of int64 arrays
        Polygons as the source has them (FaceWarehouse quads, BFM triangles).
    uv : (t, 2) float64 or None
    faces_uv : like ``faces``, or None
    colors : (n, 3) float64, RGB in [0, 1], or None
        The donor's mean albedo (None for the other sources).
    kind : {"donor", "facewarehouse", "model", "mesh"}
    description : str
        What the mesh is, for landmark files and messages.
    """

    V: np.ndarray
    faces: object
    uv: np.ndarray | None
    faces_uv: object
    colors: np.ndarray | None
    kind: str
    description: str

    @property
    def n_vertices(self) -> int:
        return int(len(self.V))

    @property
    def n_faces(self) -> int:
        return int(len(self.faces))


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_mesh` wrote.

    Attributes
    ----------
    path : Path
    kind, description : str
        As :class:`SourceMesh`.
    n_vertices, n_faces : int
    colors : bool
        Vertex colours written (a donor to PLY).
    uv : bool
        Texture coordinates written (an OBJ of a source that has them).
    notes : tuple of str
        What the chosen format left out.
    """

    path: Path
    kind: str
    description: str
    n_vertices: int
    n_faces: int
    colors: bool
    uv: bool
    notes: tuple = ()


def _donor(path: Path) -> SourceMesh:
    from .bfm import read_donor

    donor = read_donor(path)
    fmt = donor.source.get("format", path.suffix.lstrip("."))
    return SourceMesh(V=donor.shape_mean, faces=donor.F, uv=None, faces_uv=None,
                      colors=np.clip(donor.tex_mean, 0.0, 1.0), kind="donor",
                      description=f"donor mean shape ({fmt}, {path.name})")


def _facewarehouse(root: Path) -> SourceMesh:
    from .facewarehouse import read_facewarehouse

    data = read_facewarehouse(root, testers=1, n_expressions=1)
    t = data.template
    unit = data.source.get("unit", "mm")
    return SourceMesh(V=t.V, faces=t.faces, uv=t.uv, faces_uv=t.faces_uv, colors=None, kind="facewarehouse",
                      description=f"FaceWarehouse template: {data.tester_names[0]} neutral (shape_0), "
                                  f"file unit {unit} -> mm ({root.name})")


def _model(bundle: Path) -> SourceMesh:
    from ..model.artifacts import read_model

    model = read_model(bundle)
    V = np.asarray(model.synthesize(model.mu_alpha, model.mu_beta), dtype=np.float64)
    poly = model.template_faces is not None
    has_uv = poly and model.uv is not None and model.faces_uv is not None
    return SourceMesh(V=V, faces=model.template_faces if poly else model.faces, uv=model.uv if has_uv else None,
                      faces_uv=model.faces_uv if has_uv else None, colors=None, kind="model",
                      description=f"model mean face ({model.n_vertices} vertices, {bundle.name})")


def read_source_mesh(source: str | os.PathLike, *, mesh_files: bool = False) -> SourceMesh:
    """The mesh of a donor file, a FaceWarehouse root or a model bundle (module notes).

    Parameters
    ----------
    source : path-like
    mesh_files : bool
        Also accept a ``.ply`` / ``.obj`` mesh file (read with :func:`femtools.mesh.read_mesh`,
        vertex order kept; PLY vertex colours kept).

    Returns
    -------
    SourceMesh

    Raises
    ------
    InputError
        Naming ``source``: missing, or none of the above; or whatever its reader rejects
        (:class:`~femtools.errors.DatasetError`, :class:`~femtools.errors.BundleError`,
        :class:`~femtools.errors.MeshFormatError`), naming the file at fault.
    """
    from ..mesh.io import MESH_SUFFIXES
    from .bfm import DONOR_SUFFIXES

    p = Path(source)
    expected = _EXPECTED + (" or a .ply / .obj mesh" if mesh_files else "")
    if not p.exists():
        raise InputError(p, f"not found: {expected}")
    if p.is_file():
        suffix = p.suffix.lower()
        if suffix in DONOR_SUFFIXES:
            return _donor(p)
        if mesh_files and suffix in MESH_SUFFIXES:
            return _mesh_file(p)
        raise InputError(p, f"unknown kind of file {suffix or '(no suffix)'!r}: {expected}")
    from ..model.artifacts import MODEL_JSON

    if (p / MODEL_JSON).is_file():
        return _model(p)
    if any(c.is_dir() and c.name.startswith("Tester_") for c in p.iterdir()):
        return _facewarehouse(p)
    raise InputError(p, f"folder is neither a model bundle (no {MODEL_JSON}) nor a FaceWarehouse root (no Tester_<k> "
                        f"folders): {expected}")


def _mesh_file(path: Path) -> SourceMesh:
    from ..mesh import read_obj
    from ..mesh.ply import read_ply_colors

    if path.suffix.lower() == ".ply":
        mesh, colors = read_ply_colors(path)
        return SourceMesh(V=mesh.V, faces=mesh.F, uv=None, faces_uv=None, colors=colors, kind="mesh",
                          description=f"mesh {path.name}")
    m = read_obj(path)
    return SourceMesh(V=m.V, faces=m.faces, uv=m.uv, faces_uv=m.faces_uv, colors=None, kind="mesh",
                      description=f"mesh {path.name}")


def export_mesh(source: str | os.PathLike, out: str | os.PathLike) -> ExportResult:
    """Write the mesh of ``source`` (a donor, a FaceWarehouse root, a model bundle) to mark landmarks on.

    Parameters
    ----------
    source : path-like
        See :func:`read_source_mesh`.
    out : path-like
        ``.ply`` (binary; the donor's mean albedo as vertex colours) or ``.obj`` (polygons and
        uv where the source has them; no colours). Written atomically; vertex order is the
        source's, which is what the landmark file's indices refer to.

    Returns
    -------
    ExportResult

    Raises
    ------
    InputError
        Naming the file: an output suffix other than .ply / .obj, or a source
        :func:`read_source_mesh` rejects. Nothing is written then.
    """
    from ..mesh import triangulate, write_obj
    from ..mesh.ply import write_ply

    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in EXPORT_SUFFIXES:
        raise InputError(out, f"output must be a .ply or .obj file, got {suffix or 'no suffix'!r}")
    if out.is_dir():
        raise InputError(out, "is a folder; give the mesh file to write")
    src = read_source_mesh(source)
    notes = []
    if suffix == ".ply":
        # PLY holds one polygon size per file here: mixed polygons are split into triangles
        faces = src.faces if isinstance(src.faces, np.ndarray) else triangulate(src.faces, src.V)[0]
        write_ply(out, src.V, faces, colors=src.colors)
        if src.uv is not None:
            notes.append("the texture coordinates are not written to a PLY; write .obj to keep them")
        return ExportResult(out, src.kind, src.description, src.n_vertices, len(faces), src.colors is not None,
                            False, tuple(notes))
    write_obj(out, src.V, src.faces, src.uv, src.faces_uv)
    if src.colors is not None:
        notes.append("the mean albedo is not written to an OBJ; write .ply for vertex colours")
    return ExportResult(out, src.kind, src.description, src.n_vertices, src.n_faces, False, src.uv is not None,
                        tuple(notes))
