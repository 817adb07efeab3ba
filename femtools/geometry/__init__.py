"""Geometry core shared by every stage: surface queries, normals, boundary and eligibility masks,
distance statistics, topology checks, point validation, the pinhole camera, spherical harmonics
and the ray-cast renderer.

Submodules are imported on use (``from femtools.geometry.surface import SurfaceQuery``): this
package imports nothing heavy itself, so ``femtools --help`` stays instant.
"""
