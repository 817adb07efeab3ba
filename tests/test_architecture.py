"""Arrows point down (docs/ARCHITECTURE.md): no femtools package imports one above it.

The order, top first: batch -> tracking -> fitting -> datasets_check -> rgbd -> the
model-construction stages (synth, model, registration, transfer, uv, semantics, pyramid, qa) ->
geometry, reporting, mesh, datasets and the core modules. ``pipeline`` runs the stages and nothing
below imports it. Imports inside functions count as much as those at the top; there is no
exception.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "femtools"
STAGES = ("synth", "model", "registration", "transfer", "uv", "semantics", "pyramid", "qa")
BASE = ("geometry", "reporting", "mesh", "datasets", "atomic", "errors", "options", "stage", "writers",
        "conventions", "provenance", "arrays", "solvers")
#: what each package must never import
ABOVE = {
    **{p: ("datasets_check", "rgbd", "fitting", "tracking", "batch", "pipeline") for p in BASE + STAGES},
    "rgbd": ("datasets_check", "fitting", "tracking", "batch", "pipeline"),
    # `femtools datasets check`: runs the model datasets' checks and rgbd's
    "datasets_check": ("fitting", "tracking", "batch", "pipeline"),
    "fitting": ("tracking", "batch", "pipeline"),
    "tracking": ("batch", "pipeline"),
}


def _imports(path: Path) -> list[tuple[int, str]]:
    """``(line, femtools subpackage)`` of every femtools import in ``path`` (relative ones resolved)."""
    pkg = path.relative_to(ROOT.parent).with_suffix("").parts[:-1]  # ("femtools", "rgbd")
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - node.level + 1]
                parts = list(base) + (node.module.split(".") if node.module else [])
                names = [parts] if node.module or len(parts) > 1 else [parts + [a.name] for a in node.names]
            else:
                names = [node.module.split(".")] if node.module else []
            if node.level and not node.module:
                names = [list(pkg[: len(pkg) - node.level + 1]) + [a.name] for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name.split(".") for a in node.names]
        else:
            continue
        out += [(node.lineno, n[1]) for n in names if len(n) > 1 and n[0] == "femtools"]
    return out


def _package(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("").parts
    return rel[0]


@pytest.mark.parametrize("path", sorted(ROOT.rglob("*.py")), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_package_imports_one_above_it(path):
    banned = ABOVE.get(_package(path), ())
    wrong = [f"{path.relative_to(ROOT.parent)}:{line} imports femtools.{sub}" for line, sub in _imports(path)
             if sub in banned]
    assert not wrong, "; ".join(wrong)


def test_the_check_sees_relative_and_function_level_imports(tmp_path):
    """The parser itself: a relative import inside a function is resolved to its package."""
    p = ROOT / "rgbd" / "synth_frames_render.py"
    subs = {sub for _, sub in _imports(p)}
    assert "geometry" in subs and "rgbd" in subs  # from ..geometry... inside methods; from .frame
