"""``import open3d`` without its Plotly/Dash web viewer (standard library only).

``open3d/__init__.py`` imports ``open3d.visualization.draw_plotly`` eagerly, and that module
imports Plotly and Dash (a web-server stack: werkzeug, flask, pydantic, ...): about half of
open3d's import time, paid by every ``femtools fit`` and ``track`` for a viewer femtools never
calls. Open3D has no switch for it, so :func:`install` (run by ``import femtools``) registers a
finder for that one module: it is given as a stand-in holding its three public functions, each of
which executes the real module on its first call (so does any other attribute asked of it).
Nothing else of open3d changes; when open3d was imported before femtools, nothing happens.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys

__all__ = ["install", "LAZY_MODULE"]

#: the module given as a stand-in until first used
LAZY_MODULE = "open3d.visualization.draw_plotly"
#: what ``open3d.visualization`` imports from it by name
_FUNCTIONS = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != LAZY_MODULE:
            return None
        real = importlib.machinery.PathFinder.find_spec(name, path)
        return None if real is None else importlib.util.spec_from_loader(name, _StandIn(real))


class _StandIn(importlib.abc.Loader):
    def __init__(self, real_spec):
        self.real_spec = real_spec

    def create_module(self, spec):
        return None

    def exec_module(self, module):
        real_spec = self.real_spec
        loaded = []

        def real():
            if not loaded:
                mod = importlib.util.module_from_spec(real_spec)
                real_spec.loader.exec_module(mod)
                loaded.append(mod)
            return loaded[0]

        def forward(fname):
            def call(*args, **kwargs):
                return getattr(real(), fname)(*args, **kwargs)

            call.__name__ = call.__qualname__ = fname
            call.__doc__ = f"open3d.visualization.{fname} (its module is imported on this first call)"
            return call

        for fname in _FUNCTIONS:
            setattr(module, fname, forward(fname))
        def attribute(attr):
            if attr.startswith("__"):  # the import system's probes (__path__, ...): not the module's content
                raise AttributeError(attr)
            return getattr(real(), attr)

        module.__getattr__ = attribute


def install() -> None:
    """Register the finder once (before open3d is first imported; afterwards it changes nothing)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())
