"""FaceWarehouse reader and writer (Cao et al. 2014; the paper's shape data, Sec. II-A).

Layout on disk (the release has 150 testers, 47 expressions shape_0..shape_46, 11,510
vertices; any counts are accepted here)::

    root/Tester_<k>/Blendshape/shape_<j>.obj   quads with vt; shape_0 is the neutral
    root/Tester_<k>/Blendshape/shape.bs        all shapes of the tester, see :mod:`.shape_bs`

Testers are sorted numerically (Tester_2 before Tester_10). FaceWarehouse does not document
its unit reliably, so ``units="auto"`` infers it from the size of the first neutral head and
records the factor in :attr:`FaceWarehouseData.source`. The template's winding is checked on
the first neutral (:func:`femtools.geometry.orientation.orient_outward`): polygons facing inward
are reversed (with their uv corners), with an
:class:`~femtools.geometry.orientation.OrientationWarning` naming ``shape_0.obj``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..atomic import HIDDEN_RECORD, atomic_directory, check_replaceable
from ..conventions import TO_MM
from ..errors import DatasetError
from ..geometry.orientation import orient_outward
from ..mesh import PolyMesh, read_obj, read_obj_vertices
from ..mesh.obj import ObjWriter
from ..mesh.types import polygon_sizes
from .shape_bs import HEADER_BYTES, read_shape_bs_header, read_shape_bs_into, write_shape_bs
from .stacked import TesterStack

__all__ = [
    "FaceWarehouseData",
    "read_facewarehouse",
    "write_facewarehouse",
    "list_testers",
    "infer_unit",
    "HEAD_SIZE_MM",
]

_TESTER = re.compile(r"^Tester_(\d+)$")
_SHAPE = re.compile(r"^shape_(\d+)\.obj$")

#: Plausible largest bounding-box side of a head (with some neck), mm, for unit inference.
HEAD_SIZE_MM = (100.0, 450.0)
_AUTO_UNITS = ("m", "dm", "cm", "mm")


@dataclass(frozen=True, eq=False)
class FaceWarehouseData:
    """A FaceWarehouse-layout dataset in memory.

    Attributes
    ----------
    tensor : (I, E, n, 3) float32, mm
        Identities x expressions x vertices x xyz (read-only).
    template : PolyMesh
        Faces and uv of the first tester's ``shape_0.obj``; vertices = its neutral, mm.
    tester_names : tuple of str
        Folder names in tensor order (``Tester_1``, ``Tester_2``, ...).
    source : dict
        How it was read: ``root``, ``source`` ("bs"/"obj" per tester), ``unit``,
        ``unit_factor`` (multiplied into the file values), ``unit_inferred``.
    """

    tensor: np.ndarray
    template: PolyMesh
    tester_names: tuple
    source: dict

    @property
    def n_identities(self) -> int:
        return int(self.tensor.shape[0])

    @property
    def n_expressions(self) -> int:
        return int(self.tensor.shape[1])

    @property
    def n_vertices(self) -> int:
        return int(self.tensor.shape[2])


def list_testers(root: str | os.PathLike) -> list[tuple[int, Path]]:
    """``[(k, root/Tester_<k>), ...]`` sorted by ``k`` (numerically)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(root, "FaceWarehouse root directory not found")
    found = []
    for p in root.iterdir():
        m = _TESTER.match(p.name)
        if m and p.is_dir():
            found.append((int(m.group(1)), p))
    if not found:
        raise DatasetError(root, "no Tester_<k> folders found (expected root/Tester_1/Blendshape/...)")
    return sorted(found)


def _select(testers, available: list[tuple[int, Path]], root: Path) -> list[tuple[int, Path]]:
    if testers is None:
        return available
    if isinstance(testers, (int, np.integer)):
        if not 1 <= testers <= len(available):
            raise DatasetError(root, f"{testers} testers requested but {len(available)} are present")
        return available[: int(testers)]
    by_k = dict(available)
    by_name = {p.name: (k, p) for k, p in available}
    out = []
    for t in testers:
        if isinstance(t, (int, np.integer)) and int(t) in by_k:
            out.append((int(t), by_k[int(t)]))
        elif isinstance(t, str) and t in by_name:
            out.append(by_name[t])
        else:
            raise DatasetError(root, f"tester {t!r} not found")
    if not out:
        raise DatasetError(root, "an empty list of testers was requested")
    return out


def _count_objs(blend: Path) -> int:
    """Number of consecutive shape_0.obj, shape_1.obj, ... in ``blend``."""
    present = {int(m.group(1)) for p in blend.iterdir() if (m := _SHAPE.match(p.name))}
    n = 0
    while n in present:
        n += 1
    return n


def infer_unit(V: np.ndarray, *, name: str = "mesh") -> tuple[str, float]:
    """Pick the unit (m, dm, cm or mm) in which ``V`` is a head-sized object.

    The largest bounding-box side of a head with some neck is 100-450 mm
    (:data:`HEAD_SIZE_MM`); the candidates differ by 10x, so at most one fits.

    Returns
    -------
    unit : str
    factor : float
        Multiply file values by it to get millimetres.

    Raises
    ------
    DatasetError
        If no candidate puts the head in range (pass ``units=`` explicitly then).
    """
    V = np.asarray(V, dtype=np.float64)
    extent = float(np.ptp(V, axis=0).max()) if len(V) else 0.0
    for unit in _AUTO_UNITS:
        size = extent * TO_MM[unit]
        if HEAD_SIZE_MM[0] <= size <= HEAD_SIZE_MM[1]:
            return unit, TO_MM[unit]
    raise DatasetError(
        name,
        f"cannot infer the length unit: the neutral head spans {extent:.4g} file units, which is not "
        f"{HEAD_SIZE_MM[0]:.0f}-{HEAD_SIZE_MM[1]:.0f} mm in any of {', '.join(_AUTO_UNITS)}; pass units= explicitly",
    )


def _check_finite(block: np.ndarray, files: Callable[[int], Path]) -> None:
    # NaN and inf propagate through a sum, so one float64 reduction (no temporary bool array
    # of the block's size) clears the common all-finite case; only a non-finite sum, which a
    # bad vertex (or an absurd overflow) causes, pays for locating the offender.
    if np.isfinite(block.sum(dtype=np.float64)):
        return
    bad = ~np.isfinite(block).all(axis=2)
    if bad.any():
        e, v = (int(x) for x in np.argwhere(bad)[0])
        raise DatasetError(files(e), f"{int(bad.sum())} NaN or infinite vertices; first: shape {e}, vertex {v}")


def read_facewarehouse(
    root: str | os.PathLike,
    *,
    testers: int | Sequence[int | str] | None = None,
    n_expressions: int | None = None,
    source: str = "auto",
    units: str = "auto",
    progress: Callable[[int, int], None] | None = None,
    lazy: bool = False,
) -> FaceWarehouseData:
    """Read a FaceWarehouse-layout dataset into one preallocated float32 tensor (mm).

    Parameters
    ----------
    root : str or PathLike
        The folder holding ``Tester_<k>`` folders.
    testers : int, sequence of int or str, or None
        All testers (None), the first ``k`` in numeric order (int), or a selection by number
        (``3`` for ``Tester_3``) or folder name.
    n_expressions : int or None
        The first ``E`` shapes (neutral first); None takes all that the first tester has.
    source : {"auto", "bs", "obj"}
        ``"auto"`` reads ``shape.bs`` where present (one fast binary read) and falls back to
        the OBJs per tester.
    units : {"auto", "mm", "cm", "m", "dm", "um"}
        Unit of the files; ``"auto"`` infers it from the first neutral (:func:`infer_unit`).
    progress : callable(done, total) or None
        Called after each tester.
    lazy : bool
        Map each ``shape.bs`` read-only (``np.memmap``) and return a
        :class:`~femtools.datasets.stacked.TesterStack` instead of copying everything into one
        array; OBJ-sourced testers are still read into memory. Every check runs the same way.
        For consumers that read the tensor in slabs (the model build).

    Returns
    -------
    FaceWarehouseData

    Raises
    ------
    DatasetError
        Naming the file: missing root/testers/Blendshape folders or shape files, a vertex
        count differing from the first tester's ``shape_0.obj``, header counts that disagree
        with the OBJ, NaN vertices, a truncated ``shape.bs``, too few expressions.
    MeshFormatError
        A malformed OBJ (with its line number).

    Warns
    -----
    OrientationWarning
        When the template's polygons face inward: reversed, with their uv corners.
    """
    root = Path(root)
    if source not in ("auto", "bs", "obj"):
        raise DatasetError(root, f"source must be 'auto', 'bs' or 'obj', got {source!r}")
    if units != "auto" and units not in TO_MM:
        raise DatasetError(root, f"unknown units {units!r}; expected 'auto' or one of {sorted(TO_MM)}")
    chosen = _select(testers, list_testers(root), root)

    plans = []  # (name, blend dir, "bs"|"obj", available shapes)
    for _, tdir in chosen:
        blend = tdir / "Blendshape"
        if not blend.is_dir():
            raise DatasetError(blend, "Blendshape folder missing")
        bs = blend / "shape.bs"
        if source == "bs" or (source == "auto" and bs.is_file()):
            S, _, _ = read_shape_bs_header(bs)  # raises if missing or truncated
            plans.append((tdir.name, blend, "bs", S))
        else:
            S = _count_objs(blend)
            if S == 0:
                raise DatasetError(blend, "no shape.bs and no shape_0.obj")
            plans.append((tdir.name, blend, "obj", S))

    first_obj = plans[0][1] / "shape_0.obj"
    if not first_obj.is_file():
        raise DatasetError(first_obj, "missing: the template faces and uv are read from the first tester's shape_0.obj")
    tmpl = read_obj(first_obj)
    n = tmpl.n_vertices
    n_poly = tmpl.n_faces
    n_tri = int((polygon_sizes(tmpl.faces) - 2).sum())

    E = plans[0][3] if n_expressions is None else int(n_expressions)
    if E < 1:
        raise DatasetError(root, f"n_expressions must be >= 1, got {E}")
    for name, blend, kind, S in plans:
        if S < E:
            if kind == "bs":
                raise DatasetError(blend / "shape.bs", f"{name} has {S} expressions but {E} were requested")
            raise DatasetError(
                blend / f"shape_{S}.obj", f"missing: {name} has {S} expressions (shape_0..shape_{S - 1}) but {E} were requested"
            )

    tensor = None if lazy else np.empty((len(plans), E, n, 3), dtype=np.float32)
    arrays = []  # lazy: one (S, n, 3) array per tester
    for i, (name, blend, kind, _) in enumerate(plans):
        if kind == "bs":
            bs = blend / "shape.bs"
            _, nv, nf = read_shape_bs_header(bs)
            if nv != n:
                raise DatasetError(bs, f"header nVerts={nv} disagrees with {first_obj} ({n} vertices)")
            if nf not in (n_poly, n_tri):
                raise DatasetError(
                    bs, f"header nFaces={nf} disagrees with {first_obj} ({n_poly} polygons, {n_tri} triangles)"
                )
            if lazy:
                block = np.memmap(bs, dtype="<f4", mode="r", offset=HEADER_BYTES, shape=(E, n, 3))
                arrays.append(block)
            else:
                block = tensor[i]
                read_shape_bs_into(bs, block)
            _check_finite(block, lambda e, bs=bs: bs)
        else:
            if lazy:
                arrays.append(np.empty((E, n, 3), dtype=np.float32))
            for j in range(E):
                obj = blend / f"shape_{j}.obj"
                if not obj.is_file():
                    raise DatasetError(obj, "missing expression mesh")
                Vj = read_obj_vertices(obj)
                if len(Vj) != n:
                    raise DatasetError(obj, f"has {len(Vj)} vertices but {first_obj} has {n}")
                (arrays[-1] if lazy else tensor[i])[j] = Vj
        if progress is not None:
            progress(i + 1, len(plans))

    neutral0 = arrays[0][0] if lazy else tensor[0, 0]
    if units == "auto":
        unit, factor = infer_unit(neutral0, name=str(first_obj))
    else:
        unit, factor = units, TO_MM[units]
    if lazy:
        tensor = TesterStack(arrays, E, scale=factor)
    else:
        if factor != 1.0:
            for i in range(len(plans)):  # in place, one tester at a time: no second 1 GB array
                tensor[i] *= np.float32(factor)
        tensor.setflags(write=False)
    V0 = tensor[0, 0].astype(np.float64)
    oriented = orient_outward(V0, tmpl.faces, faces_uv=tmpl.faces_uv, name=str(first_obj), what="polygons")
    template = PolyMesh(V0, oriented.faces, tmpl.uv, oriented.faces_uv, name=str(first_obj))
    info = {
        "root": str(root),
        "source": {name: kind for name, _, kind, _ in plans},
        "unit": unit,
        "unit_factor": factor,
        "unit_inferred": units == "auto",
        "n_identities": len(plans),
        "n_expressions": E,
        "n_vertices": n,
        "template_file": str(first_obj),
        "orientation": oriented.to_dict(),
    }
    return FaceWarehouseData(tensor, template, tuple(p[0] for p in plans), info)


def write_facewarehouse(
    root: str | os.PathLike,
    tensor,
    template_faces,
    uv=None,
    faces_uv=None,
    *,
    objs: str = "neutral",
    tester_names: Sequence[str] | None = None,
) -> Path:
    """Write a tensor in FaceWarehouse layout, atomically as a directory.

    Parameters
    ----------
    root : str or PathLike
        Output folder; replaced only once everything is written.
    tensor : (I, E, n, 3) float, mm
        Written in millimetres (the reader infers mm back from the head size).
    template_faces : (m, k) int or sequence of int arrays, 0-based polygons
    uv, faces_uv : optional texture coordinates of the template (written into the OBJs)
    objs : {"neutral", "all", "none"}
        Which OBJs to write besides ``shape.bs``: ``shape_0.obj`` of each tester, every
        expression, or none (the reader needs the first tester's ``shape_0.obj``, so "none"
        is for tools that read ``shape.bs`` only).
    tester_names : sequence of str, optional
        Folder names; default ``Tester_1 .. Tester_I``.

    Returns
    -------
    Path
        ``root``.
    """
    root = Path(root)
    tensor = np.asarray(tensor)
    if tensor.ndim != 4 or tensor.shape[3] != 3 or min(tensor.shape) < 1:
        raise DatasetError(root, f"tensor must be (I, E, n, 3), got {tensor.shape}")
    if objs not in ("neutral", "all", "none"):
        raise DatasetError(root, f"objs must be 'neutral', 'all' or 'none', got {objs!r}")
    I, E, n, _ = tensor.shape
    names = [f"Tester_{k + 1}" for k in range(I)] if tester_names is None else [str(t) for t in tester_names]
    if len(names) != I or len(set(names)) != I or not all(_TESTER.match(t) for t in names):
        raise DatasetError(root, f"tester_names must be {I} distinct 'Tester_<k>' names, got {names[:5]}...")
    # Validates faces against n (and uv) once, before anything is written.
    topo = PolyMesh(np.zeros((n, 3)), template_faces, uv, faces_uv, name=f"{root} (template)")
    writer = ObjWriter(topo.faces, topo.uv, topo.faces_uv, n_vertices=n, name=f"{root} (template)")
    check_replaceable(root, HIDDEN_RECORD, "FaceWarehouse folder", kind="facewarehouse", record=HIDDEN_RECORD)
    with atomic_directory(root, kind="facewarehouse", what="FaceWarehouse folder", record=HIDDEN_RECORD) as tmp:
        for i, name in enumerate(names):
            blend = tmp / name / "Blendshape"
            blend.mkdir(parents=True)
            write_shape_bs(blend / "shape.bs", tensor[i], topo.n_faces)
            for j in range({"neutral": 1, "all": E, "none": 0}[objs]):
                writer.write(blend / f"shape_{j}.obj", tensor[i, j])
    return root
