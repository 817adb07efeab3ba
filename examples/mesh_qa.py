"""Mesh QA: statistics, boundary loops and an HTML report for one mesh.

Usage::

    python examples/mesh_qa.py [MESH.obj|MESH.ply] [OUT_DIR]
    python examples/mesh_qa.py OUT_DIR            (the procedural mask, report into OUT_DIR)

Without a mesh it builds a procedural face-like mask (a curved sheet with two eye holes and a
mouth opening, so four boundary loops) and runs the ``femtools qa`` stage on it. The report is
written to ``OUT_DIR/index.html`` (default ``out/examples/mesh_qa``); pass ``--no-render``
after the arguments (or set FEMTOOLS_NO_RENDER=1) on a machine without EGL/OSMesa.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from femtools.mesh import write_obj
from femtools.qa.stage import QAOptions, qa_stage


def face_mask(n: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A 140 x 180 mm curved quad sheet facing +z with eye and mouth holes.

    Returns
    -------
    V : (v, 3) float64, mm
    Q : (q, 4) int64, quads CCW seen from +z
    """
    u, v = np.meshgrid(np.linspace(-1, 1, n + 1), np.linspace(-1, 1, n + 1), indexing="xy")
    z = 60.0 * np.sqrt(np.clip(1.0 - 0.45 * u**2 - 0.3 * v**2, 0.0, None))
    V = np.column_stack([70.0 * u.ravel(), 90.0 * v.ravel(), z.ravel()])
    quads = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            cu, cv = (u[j, i] + u[j, i + 1]) / 2, (v[j, i] + v[j + 1, i]) / 2
            in_eye = min(((cu - s) / 0.16) ** 2 + ((cv - 0.25) / 0.07) ** 2 for s in (-0.38, 0.38)) < 1
            in_mouth = (cu / 0.3) ** 2 + ((cv + 0.5) / 0.05) ** 2 < 1
            if not (in_eye or in_mouth):
                quads.append([a, a + 1, a + n + 2, a + n + 1])
    Q = np.asarray(quads, dtype=np.int64)
    # Grid points inside the holes belong to no quad; drop them so the mask is clean.
    used = np.unique(Q)
    remap = np.full(len(V), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return V[used], remap[Q]


def main(argv: list[str]) -> int:
    render = "--no-render" not in argv and not os.environ.get("FEMTOOLS_NO_RENDER")
    args = [a for a in argv if a != "--no-render"]
    if len(args) == 1 and Path(args[0]).suffix.lower() not in (".obj", ".ply"):
        args = [None, args[0]]  # only an output folder: the procedural mask into it
    out_dir = Path(args[1]) if len(args) > 1 else Path("out/examples/mesh_qa")
    with tempfile.TemporaryDirectory() as tmp:
        if args and args[0] is not None:
            mesh_path = Path(args[0])
        else:
            mesh_path = Path(tmp) / "face_mask.obj"
            write_obj(mesh_path, *face_mask())
        result = qa_stage(mesh_path, out_dir, QAOptions(render=render))
    s = result.stats
    print(f"{mesh_path.name}: {s.n_vertices} vertices, {s.n_faces} triangles, "
          f"{s.n_boundary_loops} boundary loops {list(s.boundary_loop_lengths)} (edges), "
          f"Euler characteristic {s.euler_characteristic}")
    print(f"edge length {s.edge_length_min_mm:.2f} .. {s.edge_length_max_mm:.2f} mm "
          f"(median {s.edge_length_median_mm:.2f}); area {s.surface_area_mm2:.0f} mm^2")
    for w in result.warnings:
        print("warning:", w)
    print(f"report: {result.report_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
