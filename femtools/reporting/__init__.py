"""Report and figure infrastructure shared by every stage's QA report.

- :mod:`~femtools.reporting.report` -- :class:`Report`, the self-contained HTML report.
- :mod:`~femtools.reporting.render` -- off-screen pyvista rendering (:func:`render_mesh`, PNG bytes).
- :mod:`~femtools.reporting.figures` -- :func:`render_views`, :func:`render_grid`, :func:`heat_map`,
  :func:`overlay`, :func:`render_boundary`.
- :mod:`~femtools.reporting.plots` -- :func:`plot_lines`, :func:`plot_grid` (matplotlib Agg).
- :mod:`~femtools.reporting.draw` -- quick Pillow figures: image panels, colour bar, log-axis lines (the fit report).

Submodules keep their heavy imports (pyvista, matplotlib) inside functions; import them directly.
"""
