"""The ``femtools qa`` stage: statistics, figure and report of a mesh or a dataset copy.

:mod:`.stage` runs it; :mod:`.artifacts` holds its file names and :func:`~.artifacts.read_qa`.
The report and rendering infrastructure every stage uses is :mod:`femtools.reporting`; the mesh
statistics are :func:`femtools.geometry.topology.mesh_stats`. Nothing is imported eagerly.
"""
