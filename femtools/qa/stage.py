"""The ``femtools qa`` stage: statistics, checks and a figure for a mesh, dataset or donor.

Input kinds (``QAOptions.kind="auto"`` picks by path):

- a mesh file (``.obj`` / ``.ply``), read with :func:`femtools.mesh.read_mesh`;
- a FaceWarehouse-layout directory (``Tester_<k>/Blendshape/...``): the template mesh
  (first tester's ``shape_0.obj``) plus the vertex/face/shape counts of every tester, read from
  the ``shape.bs`` headers (or the OBJs) without loading the ~1 GB tensor;
- a Basel Face Model donor (``.mat``: BFM 2009, ``.h5``: BFM 2017): the mean shape with its
  mean albedo, and the model dimensions.

Output (one directory swapped in whole; file names in :data:`~femtools.qa.artifacts.QA_FILES`,
reader :func:`~femtools.qa.artifacts.read_qa`)::

    out_dir/qa.json       stats (MeshStats.to_dict with loops), dataset checks, warnings
    out_dir/index.html    the report (stats table, figures), see :class:`~femtools.reporting.Report`
    out_dir/figures/      PNGs
    out_dir/report.json   structured report content
    out_dir/options.json  resolved options, femtools version, input fingerprint
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from ..datasets.bfm import DONOR_SUFFIXES
from ..errors import DatasetError, InputError, OptionsError
from ..geometry.topology import ZERO_AREA_MM2, MeshStats, mesh_stats
from ..options import opt
from ..reporting.figures import LOOP_COLORS
from ..reporting.report import Report
from ..stage import StageResult, run_stage
from .artifacts import QA_FILES, QA_JSON

__all__ = ["QAOptions", "QAResult", "qa_stage", "detect_kind", "mesh_warnings"]

STAGE = "qa"
STEPS = ("read", "stats", "figures", "write")
MESH_SUFFIXES = (".obj", ".ply")
BFM_SUFFIXES = DONOR_SUFFIXES


@dataclass(frozen=True, kw_only=True)
class QAOptions:
    """Options of ``femtools qa`` (one CLI option per field)."""

    kind: Literal["auto", "mesh", "facewarehouse", "bfm"] = opt(
        "auto", "What the input is: auto picks mesh for .obj/.ply, bfm for .mat/.h5, facewarehouse for a directory.")
    units: Literal["auto", "mm", "cm", "dm", "m", "um"] = opt(
        "auto", "Length unit of a mesh file or FaceWarehouse data; auto means mm for mesh files and inferred from "
                "the head size for FaceWarehouse (BFM readers know their unit).")
    render: bool = opt(True, "Render figures off-screen (needs EGL or OSMesa); --no-render writes stats only.")
    views: Literal["front", "three_quarter", "side", "all"] = opt(
        "all", "Views of the mesh figure: one view or all three side by side.")
    image_size: tuple[int, ...] = opt((480, 480), "Width,height of each figure panel in pixels.", min=64, max=4096)
    show_edges: bool = opt(False, "Draw the wireframe on the figure.")
    zero_area_mm2: float = opt(ZERO_AREA_MM2, "Faces with at most this area (mm^2) count as degenerate.", min=0)

    def __post_init__(self):
        if len(self.image_size) != 2 or not all(64 <= int(s) <= 4096 for s in self.image_size):
            raise OptionsError(f"image_size must be two sizes in 64..4096 pixels, got {self.image_size}")
        if not self.zero_area_mm2 >= 0:
            raise OptionsError(f"zero_area_mm2 must be >= 0, got {self.zero_area_mm2}")

    @property
    def view_list(self) -> tuple[str, ...]:
        return ("front", "three_quarter", "side") if self.views == "all" else (self.views,)


@dataclass(frozen=True)
class QAResult(StageResult):
    """What :func:`qa_stage` wrote and found (``out_dir``, ``seconds``, ``warnings`` from
    :class:`~femtools.stage.StageResult`; ``warnings`` are the problems found, empty if clean).

    Attributes
    ----------
    report_path : Path
        ``out_dir/index.html``.
    qa_json : Path
    kind : str
        ``"mesh"``, ``"facewarehouse"`` or ``"bfm"``.
    stats : MeshStats
        Of the mesh, the FaceWarehouse template or the BFM mean shape.
    details : dict
        Kind-specific checks (per-tester counts, model dimensions).
    figures : tuple of str
        Names of the PNGs under ``out_dir/figures``.
    """

    report_path: Path
    qa_json: Path
    kind: str
    stats: MeshStats
    details: dict
    figures: tuple[str, ...]

    def summary(self) -> dict:
        s = self.stats
        return {"kind": self.kind, "vertices": s.n_vertices, "faces": s.n_faces, "components": s.n_components,
                "boundary_loops": s.n_boundary_loops, "nonmanifold_edges": s.n_nonmanifold_edges,
                "degenerate_faces": s.n_degenerate_faces, "figures": list(self.figures),
                "warnings": list(self.warnings)}


@dataclass
class _Subject:
    """What a loader hands the report: one mesh plus kind-specific findings."""

    kind: str
    label: str
    V: np.ndarray
    F: np.ndarray
    colors: np.ndarray | None = None
    details: dict = field(default_factory=dict)
    tables: list = field(default_factory=list)  # (caption, rows)
    warnings: list = field(default_factory=list)


def detect_kind(path: Path) -> str:
    """``"mesh"``, ``"bfm"`` or ``"facewarehouse"`` from the path; InputError otherwise."""
    if path.is_dir():
        return "facewarehouse"
    if not path.exists():
        raise InputError(path, "input not found")
    suffix = path.suffix.lower()
    if suffix in MESH_SUFFIXES:
        return "mesh"
    if suffix in BFM_SUFFIXES:
        return "bfm"
    raise InputError(path, f"cannot tell what this is from its suffix {suffix!r}; expected a directory, "
                           f"{', '.join(MESH_SUFFIXES)} or {', '.join(BFM_SUFFIXES)}, or pass kind=")


def _load_mesh(path: Path, options: QAOptions) -> _Subject:
    from ..conventions import TO_MM
    from ..mesh import read_mesh

    mesh = read_mesh(path)
    unit = "mm" if options.units == "auto" else options.units
    V = np.asarray(mesh.V, dtype=np.float64) * TO_MM[unit]
    return _Subject("mesh", path.name, V, np.asarray(mesh.F), details={"unit": unit, "unit_factor": TO_MM[unit]})


def _load_facewarehouse(root: Path, options: QAOptions) -> _Subject:
    from ..conventions import TO_MM
    from ..datasets.facewarehouse import infer_unit, list_testers
    from ..datasets.shape_bs import read_shape_bs_header
    from ..mesh import read_obj, read_obj_vertices

    testers = list_testers(root)
    first_obj = testers[0][1] / "Blendshape" / "shape_0.obj"
    if not first_obj.is_file():
        raise DatasetError(first_obj, "missing: the template is the first tester's shape_0.obj")
    template = read_obj(first_obj)
    if options.units == "auto":
        unit, factor = infer_unit(template.V, name=str(first_obj))
    else:
        unit, factor = options.units, TO_MM[options.units]
    tri = template.triangulated()
    sub = _Subject("facewarehouse", f"{root.name} template ({testers[0][1].name}/shape_0.obj)",
                   np.asarray(tri.V, dtype=np.float64) * factor, np.asarray(tri.F))
    n, n_poly, n_tri = template.n_vertices, template.n_faces, len(tri.F)

    rows = []
    for _, tdir in testers:
        blend = tdir / "Blendshape"
        row = {"tester": tdir.name, "source": "", "shapes": None, "vertices": None, "faces": None, "ok": False}
        problem = None
        try:
            if (blend / "shape.bs").is_file():
                S, nv, nf = read_shape_bs_header(blend / "shape.bs")
                row.update(source="shape.bs", shapes=S, vertices=nv, faces=nf)
            elif (blend / "shape_0.obj").is_file():
                S = len(list(blend.glob("shape_*.obj")))
                nv = len(read_obj_vertices(blend / "shape_0.obj"))
                row.update(source="obj", shapes=S, vertices=nv, faces=None)
            else:
                problem = f"{blend}: no shape.bs and no shape_0.obj"
        except InputError as exc:  # a truncated shape.bs or malformed OBJ is a finding here
            problem = str(exc)
        if problem is None and row["vertices"] != n:
            problem = f"{tdir.name} has {row['vertices']} vertices but the template has {n}"
        if problem is None and row["faces"] is not None and row["faces"] not in (n_poly, n_tri):
            problem = f"{tdir.name} shape.bs has nFaces={row['faces']}, template has {n_poly} polygons"
        row["ok"] = problem is None
        if problem:
            row["problem"] = problem
            sub.warnings.append(problem)
        rows.append(row)
    shapes = sorted({r["shapes"] for r in rows if r["shapes"] is not None})
    if len(shapes) > 1:
        sub.warnings.append(f"testers have different numbers of shapes: {shapes}")
    sub.details = {
        "root": str(root), "n_testers": len(testers), "template_vertices": n, "template_polygons": n_poly,
        "template_triangles": n_tri, "unit": unit, "unit_factor": factor, "shapes_per_tester": shapes,
        "testers_ok": sum(r["ok"] for r in rows), "testers": rows,
    }
    sub.tables.append(("Testers (counts from shape.bs headers or OBJs)", rows))
    return sub


def _load_bfm(path: Path, options: QAOptions) -> _Subject:
    from ..datasets.bfm import read_donor

    donor = read_donor(path)
    sub = _Subject("bfm", f"{path.name} mean shape", np.asarray(donor.shape_mean), np.asarray(donor.F),
                   colors=np.clip(np.asarray(donor.tex_mean), 0.0, 1.0))
    d = {
        "format": BFM_SUFFIXES[path.suffix.lower()], "n_vertices": donor.n_vertices,
        "n_shape_components": donor.n_shape, "n_texture_components": donor.n_tex,
        "shape_std_first_mm": float(donor.shape_std[0]) if donor.n_shape else None,
        "tex_std_first": float(donor.tex_std[0]) if donor.n_tex else None,
        "segment_names": list(donor.segment_names),
        "n_expression_components": None if donor.exp_basis is None else int(donor.exp_basis.shape[1]),
        "tex_mean_range": [float(donor.tex_mean.min()), float(donor.tex_mean.max())],
        "source": donor.source,
    }
    if d["tex_mean_range"][0] < 0 or d["tex_mean_range"][1] > 1:
        sub.warnings.append(f"mean albedo outside [0, 1]: {d['tex_mean_range']}")
    if donor.segments is not None:
        counts = np.bincount(donor.segments.astype(np.int64) + 1, minlength=len(donor.segment_names) + 1)
        d["segment_vertex_counts"] = {"none": int(counts[0]),
                                      **{nm: int(c) for nm, c in zip(donor.segment_names, counts[1:])}}
    sub.details = d
    sub.tables.append(("Donor model", [{"quantity": k, "value": v} for k, v in d.items() if k != "source"]))
    return sub


def mesh_warnings(stats: MeshStats) -> list[str]:
    """Human-readable problems in ``stats`` (empty for a clean mesh)."""
    out = []
    for count, what in (
        (stats.n_nonmanifold_edges, "non-manifold edges (more than two faces)"),
        (stats.n_nonmanifold_vertices, "non-manifold vertices"),
        (stats.n_degenerate_faces, "degenerate faces (repeated index or zero area)"),
        (stats.n_duplicate_faces, "duplicate faces"),
        (stats.n_inconsistent_edges, "inconsistently oriented edges (neighbouring faces with opposite winding)"),
        (stats.n_unreferenced_vertices, "unreferenced vertices"),
    ):
        if count:
            out.append(f"{count} {what}")
    if stats.n_components > 1:
        out.append(f"{stats.n_components} connected components")
    return out


def _report(path: Path, kind: str, sub: _Subject, stats: MeshStats, warnings: list) -> Report:
    report = Report(f"QA: {path.name}")
    report.add_paragraph(f"Input: {path} ({kind}). Statistics of: {sub.label}. Lengths in mm, areas in mm\u00b2.")
    report.add_heading("Checks")
    report.add_paragraph("No problems found." if not warnings else "Problems found:\n\n" + "\n\n".join(warnings))
    report.add_heading("Mesh statistics")
    report.add_table(stats.summary_rows(), caption=sub.label)
    if stats.n_boundary_loops:
        report.add_table(
            [{"loop": i + 1, "colour": LOOP_COLORS[i % len(LOOP_COLORS)], "edges": ne, "perimeter (mm)": p}
             for i, (ne, p) in enumerate(zip(stats.boundary_loop_lengths, stats.boundary_loop_perimeters_mm))],
            caption="Boundary loops, longest perimeter first (colours as in the figure)",
        )
    for caption, rows in sub.tables:
        report.add_heading(caption.split(" (")[0])
        report.add_table(rows, caption=caption)
    return report


_LOADERS = {"mesh": _load_mesh, "facewarehouse": _load_facewarehouse, "bfm": _load_bfm}


def qa_stage(path: str | os.PathLike, out_dir: str | os.PathLike, options: QAOptions | None = None, *,
             progress: Callable[..., None] | None = None) -> QAResult:
    """Run QA on a mesh file, FaceWarehouse directory or BFM donor and write the report.

    Parameters
    ----------
    path : str or PathLike
        Input (see the module docstring for the kinds).
    out_dir : str or PathLike
        Report directory; replaced whole (a non-empty directory that is not a qa output is refused).
    options : QAOptions, optional
    progress : callable(done, total, label), optional

    Returns
    -------
    QAResult

    Raises
    ------
    InputError
        Unreadable or unrecognised input, or an ``out_dir`` that is not a qa output. Nothing is
        written on failure.
    FemtoolsError
        ``render=True`` but off-screen rendering is unavailable (pass ``render=False``).
    """
    with run_stage(STAGE, out_dir, options, QAOptions, marker=QA_JSON, what="qa report", steps=STEPS,
                   progress=progress) as run:
        options, path = run.options, Path(path)
        with run.step("read"):
            kind = detect_kind(path) if options.kind == "auto" else options.kind
            if not path.exists():
                raise InputError(path, "input not found")
            sub = _LOADERS[kind](path, options)
            run.inputs.update(input=path)
        with run.step("stats"):
            stats = mesh_stats(sub.V, sub.F, name=str(path), zero_area_mm2=options.zero_area_mm2)
            run.warnings.extend(mesh_warnings(stats) + sub.warnings)
            report = _report(path, kind, sub, stats, run.warnings)
        with run.step("figures"):
            figures = _add_figures(report, sub, stats, options) if options.render else []
        with run.step("write"):
            report.add_json(QA_JSON.removesuffix(".json"), {
                "stage": STAGE, "input": str(path), "kind": kind, "subject": sub.label,
                "stats": stats.to_dict(loops=True), "warnings": run.warnings, "details": sub.details,
                "figures": [f"{QA_FILES['figures']}/{f}.png" for f in figures]})
            # the qa output is the report itself: its files sit at the top of out_dir, not in qa/
            report.write_contents(run.tmp)
    return QAResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings),
                    report_path=run.final(QA_FILES["report"]), qa_json=run.final(QA_JSON), kind=kind, stats=stats,
                    details=sub.details, figures=tuple(figures))


def _add_figures(report: Report, sub: _Subject, stats: MeshStats, options: QAOptions) -> list[str]:
    from ..reporting.figures import boundary_polylines, render_views
    from ..reporting.render import rendering_backend

    rendering_backend()  # a clear FemtoolsError naming what to install, before any work
    size = tuple(int(s) for s in options.image_size)
    lines = boundary_polylines(sub.V, stats.boundary_loops)
    names = []
    report.add_heading("Figures")
    png = render_views(sub.V, sub.F, views=options.view_list, size=size, polylines=lines,
                       show_edges=options.show_edges)
    report.add_image("mesh", png, caption=f"{sub.label}: {stats.n_boundary_loops} boundary loop(s) drawn as "
                     "coloured tubes (colours as in the boundary loop table)")
    names.append("mesh")
    if sub.colors is not None:
        png = render_views(sub.V, sub.F, views=options.view_list, size=size, colors=sub.colors)
        report.add_image("albedo", png, caption=f"{sub.label} with the mean albedo")
        names.append("albedo")
    return names
