"""The shape of the code (issue 18): no function over 80 lines, no module over 600.

A function's length is the lines of its ``def`` through its last statement, docstring included
and decorators not (nested functions and methods count on their own, named by their qualified
name). The fitter and its solvers (``fitting/``, ``tracking/``, ``solvers/``, ``batch/``,
``model/projection.py``) hold to the rule without exception. Elsewhere, the functions that were
longer when the rule was written are listed in :data:`KNOWN_LONG` with their length then: an
entry may only shrink (split the function and delete its line), and a long function that is
not listed fails, so the list only gets shorter. No module of ``femtools`` or ``cli`` is over
600 lines.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the packages measured (``cli`` is the command line's, ``femtools_cli``)
PACKAGES = ("femtools", "cli")
MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 600
#: where the rule has no exceptions
STRICT = ("femtools/fitting/", "femtools/tracking/", "femtools/solvers/", "femtools/batch/",
          "femtools/model/projection.py")

#: ``path::qualified name`` -> its length when the rule was written; may only shrink
KNOWN_LONG = {
    "femtools/datasets/bfm2009.py::read_bfm2009": 84,
    "femtools/datasets/facewarehouse.py::read_facewarehouse": 154,
    "femtools/geometry/topology.py::mesh_stats": 124,
    "femtools/mesh/obj.py::_slow_parse": 84,
    "femtools/model/qa_report.py::build_model_report": 86,
    "femtools/pipeline/runner.py::run_pipeline": 88,
    "femtools/pyramid/stage.py::decimate_stage": 84,
    "femtools/registration/dense.py::fit_dense": 152,
    "femtools/registration/landmarks.py::fit_landmarks": 84,
    "femtools/registration/laplacian.py::deform_nonrigid": 126,
    "femtools/registration/stage.py::register_stage": 103,
    "femtools/rgbd/folder.py::read_folder": 95,
    "femtools/semantics/carry.py::carry_semantics": 100,
    "femtools/semantics/schema.py::from_document": 125,
    "femtools/transfer/sample.py::sample_stage": 85,
    "femtools/transfer/stage.py::transfer_stage": 83,
    "femtools/uv/qa_report.py::uv_report": 99,
    "femtools/uv/stage.py::uv_stage": 88,
}


def function_lengths(source: str) -> dict[str, int]:
    """``{qualified name: lines}`` of every function and method in ``source``
    (``Class.method``, ``outer.<locals>.inner``)."""
    out: dict[str, int] = {}

    def visit(node, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = prefix + child.name
                out[name] = child.end_lineno - child.lineno + 1
                visit(child, name + ".<locals>.")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return out


def _modules():
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            yield path.relative_to(ROOT).as_posix(), path.read_text(encoding="utf-8")


MODULES = dict(_modules())
LONG = {f"{rel}::{name}": n for rel, src in MODULES.items() for name, n in function_lengths(src).items()
        if n > MAX_FUNCTION_LINES}


def _strict(key: str) -> bool:
    return key.startswith(STRICT)


# ------------------------------------------------------------------------------------------ the measure
def test_the_measure_counts_def_to_last_line_and_names_nested_functions():
    body = "".join(f"    x{i} = {i}\n" for i in range(79))
    src = ("import os\n\n"
           "@staticmethod\n"
           f"def long():\n    \"\"\"Doc.\"\"\"\n{body}\n"
           "class A:\n    def m(self):\n        def inner():\n            return 1\n        return inner\n")
    lengths = function_lengths(src)
    assert lengths == {"long": 81, "A.m": 4, "A.m.<locals>.inner": 2}, lengths


def test_the_measured_packages_are_found():
    assert "femtools/solvers/lm.py" in MODULES and "cli/main.py" in MODULES
    assert len(MODULES) > 100
    assert function_lengths(MODULES["femtools/solvers/lm.py"])["levenberg_marquardt"] > 40


# ------------------------------------------------------------------------------------------ femtools
def test_no_function_of_the_fitter_and_its_solvers_is_long():
    bad = [f"{k}: {n} lines" for k, n in LONG.items() if _strict(k)]
    assert not bad, (f"functions over {MAX_FUNCTION_LINES} lines; split them into named steps (helpers with "
                     "docstrings):\n" + "\n".join(bad))


def test_no_new_long_function_elsewhere_and_the_known_ones_do_not_grow():
    new = [f"{k}: {n} lines" for k, n in LONG.items() if not _strict(k) and k not in KNOWN_LONG]
    grown = [f"{k}: {n} lines, was {KNOWN_LONG[k]}" for k, n in LONG.items() if k in KNOWN_LONG and n > KNOWN_LONG[k]]
    assert not new, f"new functions over {MAX_FUNCTION_LINES} lines; split them:\n" + "\n".join(new)
    assert not grown, "known long functions grew; they may only shrink:\n" + "\n".join(grown)


def test_the_known_list_only_shrinks():
    strict = [k for k in KNOWN_LONG if _strict(k)]
    assert not strict, f"the fitter has no exceptions: {strict}"
    done = [k for k in KNOWN_LONG if k not in LONG]
    assert not done, ("these are no longer over the limit (or gone): delete them from KNOWN_LONG:\n"
                      + "\n".join(done))


def test_no_module_is_long():
    bad = [f"{rel}: {n} lines" for rel, src in MODULES.items() if (n := len(src.splitlines())) > MAX_MODULE_LINES]
    assert not bad, f"modules over {MAX_MODULE_LINES} lines; split them by what they do:\n" + "\n".join(bad)
