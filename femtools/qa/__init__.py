"""Quality assurance: mesh statistics, off-screen rendering, plots and the HTML report builder.

Submodules keep their heavy imports (igl, pyvista, matplotlib) inside functions, so importing
``femtools.qa`` is cheap.

- :mod:`~femtools.qa.report` -- :class:`Report`, the self-contained HTML report every stage writes.
- :mod:`~femtools.qa.stats` -- :func:`mesh_stats` -> :class:`MeshStats`.
- :mod:`~femtools.qa.render` -- :func:`render_mesh` (PNG bytes, off-screen pyvista).
- :mod:`~femtools.qa.figures` -- :func:`render_views`, :func:`render_grid`, :func:`heat_map`,
  :func:`overlay`, :func:`render_boundary`.
- :mod:`~femtools.qa.plots` -- :func:`plot_lines`, :func:`plot_grid` (matplotlib Agg).
- :mod:`~femtools.qa.stage` -- the ``femtools qa`` stage: :class:`QAOptions`, :func:`qa_stage`.
"""

from .figures import boundary_polylines, compose, heat_map, overlay, render_boundary, render_grid, render_views
from .plots import plot_grid, plot_lines
from .render import Polyline, render_mesh, rendering_available, rendering_backend
from .report import Report, format_value
from .stage import QAOptions, QAResult, qa_stage
from .stats import MeshStats, mesh_stats

__all__ = [
    "Report",
    "format_value",
    "MeshStats",
    "mesh_stats",
    "Polyline",
    "render_mesh",
    "rendering_available",
    "rendering_backend",
    "render_views",
    "render_grid",
    "render_boundary",
    "heat_map",
    "overlay",
    "compose",
    "boundary_polylines",
    "plot_lines",
    "plot_grid",
    "QAOptions",
    "QAResult",
    "qa_stage",
]
