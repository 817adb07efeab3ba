"""Docstrings give the reasons, BENCHMARKS.md the figures (issue 18 item 7).

A docstring keeps the reasoning behind a choice: what was compared and which way it went. The
figures of the runs behind it are written once, in BENCHMARKS.md (the section of the benchmark that
measured them, or its "one-off measurements" section) or in docs/, where they are rerun and updated
instead of going stale in several places. This test reads every module, class and function
docstring of femtools (not ``#`` comments) and fails on what reads as the result of a run: a timing,
"measured:" followed by a number, two figures set against each other, a speed ratio, an error
statistic, or a ``benchmarks/bench_*`` name beside a figure with a unit. Units and conventions pass:
``(n, 3) float64, mm``, "the paper's 3 mm", "~1e-4 mm at 1 m".
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "femtools"

#: a number or a range (``3``, ``0.25``, ``~14``, ``5-6``)
_NUM = r"~?\d+(?:\.\d+)?(?:\s*-\s*\d+(?:\.\d+)?)?"
#: units that a figure of a run is given in
_UNIT = r"(?:mm|px|deg|%|ms|s)"

#: what the result of a run looks like inside a docstring
FIGURE = re.compile(
    rf"(?<![\w.^/]){_NUM}\s*(?:ms|µs|us)\b"                                  # a timing: "28 ms", "~20 us"
    rf"|(?<![\w.^/=]){_NUM}\s*s\b(?=\s*(?:per|of|on|for|more|less|instead|against|when|[),;.]))"  # "0.1 s per solve"
    rf"|\bmeasured\b[^.;]{{0,40}}?[:,]\s*~?\d"                              # "measured: 8.8 ...", "measured, 5 rounds"
    rf"|\d(?:\.\d+)?\s*(?:mm|px|deg|%)?\s+(?:against|instead\s+of)\s+~?\d+(?:\.\d+)?\s*{_UNIT}\b"  # "64 ms instead of 12 ms"
    rf"|\d\.\d+\s+against\s+\d\.\d+"                                        # "1.20 against 1.88"
    rf"|\d(?:\.\d+)?\s*(?:mm|px|deg)\b[^.;]{{0,40}}?\bagainst\s+~?\d+(?:\.\d+)?\s*(?:mm|px|deg)\b"  # "0.7 mm in ... against 0.02 mm"
    rf"|{_NUM}\s*x\s+(?:faster|slower)|\b(?:\d+|two|three|four|five|ten)\s+times\s+(?:faster|slower)"
    rf"|\d\s*%\s*(?:faster|slower|less|more)"
    rf"|\d(?:\.\d+)?\s*mm\s+(?:of\s+)?(?:median|mean|p95)\b|\bmm\s+from\s+the\s+truth|\d\s*mm\s+off\b"  # error statistics
    rf"|\bRMS\s+~?\d[\d.e-]*(?:\s*-\s*\d[\d.]*)?\s*mm\b",
    re.I)
#: a benchmark script named in a paragraph ...
BENCH = re.compile(r"benchmarks/bench_\w+")
#: ... together with a figure in a unit
BENCH_FIGURE = re.compile(rf"(?<![\w.^/]){_NUM}\s*(?:mm|ms|s|px|deg|fps)\b")

#: files another engineer is rewriting in issue 18 whose docstrings still quote runs; remove an
#: entry when its figures have moved to BENCHMARKS.md (the last test fails until then)
PENDING: dict[str, str] = {}


def figures(text: str) -> list[str]:
    """What in ``text`` (one docstring) reads as the result of a run."""
    found = [m.group(0) for m in FIGURE.finditer(text)]
    for paragraph in re.split(r"\n\s*\n", text):
        bench = BENCH.search(paragraph)
        if bench:
            found += [f"{bench.group(0)} with {m.group(0)!r}" for m in BENCH_FIGURE.finditer(paragraph)]
    return found


def docstrings(source: str):
    """``(name, line, docstring)`` of the module and of every class and function in ``source``."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=True)
            if doc:
                yield getattr(node, "name", "<module>"), getattr(node, "lineno", 1), doc


def _hits() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        for name, line, doc in docstrings(path.read_text(encoding="utf-8")):
            for f in figures(doc):
                out.setdefault(rel, []).append(f"{rel}:{line} {name}: {f!r}")
    return out


HITS = _hits()


# ------------------------------------------------------------------------------------------ the rule
@pytest.mark.parametrize("text", [
    # docstrings of femtools before issue 18 moved their figures to BENCHMARKS.md
    "``synthesize`` 64 ms instead of 12 ms on the default build, measured",
    "the fitter's imports, open3d among them, take about 3 s on first use",
    "one fit makes the map of its frame in every stage of a level (measured: 28 ms each at 640x480)",
    "a fit whose pairs change every round did not meet its motion test: measured, 5 photometric rounds",
    "float32 halves its time (measured: 8.8 ms per evaluation in float64 for 1400 rows)",
    "they cost 0.35-0.85 s more per fit for\n0.015-0.025 mm of median error",
    "point samples end at\n0.60 mm median error where pixel samples reach 0.36 mm, ``benchmarks/bench_fit_photometric.py``",
    "``np.cross`` moves the axis and checks shapes on every call, 1.7-3x slower on the small arrays",
    "one BVH build (5-6 ms of the ~14 ms of a new shape of the 22K-triangle model)",
    "numpy's reduction over a length-3 axis is about ten times slower",
    "``numpy.linalg.lstsq`` took 0.1 s per 10K x 25 solve on the 2-core VM",
    "keep step 2's rim error (about 0.7 mm in the known-truth test against 0.02 mm elsewhere)",
    "Four levels from 3000 did better than six from 1000 (0.69 against 0.72 mm on the cropped donor)",
    "(conformal median 1.20 against 1.88 on the filled ICT face)",
    "lands in a spurious basin on 7 of them (RMS 0.06-0.1 mm after 15-35 steps)",
    "fitted as well with 0 as with 0.1 (0.04 mm from the truth; 0.08 mm at 10)",
    "the same errors in 5 % less time",
])
def test_the_rule_catches_figures_of_runs(text):
    assert figures(text), text


def test_a_benchmark_name_is_caught_only_beside_a_figure():
    assert figures("the cost is timed (``benchmarks/bench_render.py``).\n\nIt took 14 ms.") == ["14 ms"]
    assert figures("the same paragraph: ``benchmarks/bench_track.py`` runs 60 frames at 4.75 ms")
    assert figures("fixed weights (K = 5, p = 31, s = 50: 205 unknowns; ``benchmarks/bench_track.py`` times both)") == []
    assert figures("measured in ``benchmarks/bench_fit_appearance.py``") == []


@pytest.mark.parametrize("text", [
    "V : (n, 3) float64, mm\n    Vertices.",
    "X : ``(n, 3)`` mm: what identity errors are measured on.",
    "J : (k, 2, 3) float64, px / mm",
    "rejected beyond the gate (3 mm; when fewer than 20 remain, 10 mm)",
    "Depth tolerance for occlusion (float32 BVH precision is ~1e-4 mm at 1 m).",
    "``dz = z^2 / (s b f)`` (2.9 mm at 1 m for ``b = 75 mm, f = 580 px``, 11.5 mm at 2 m)",
    "Khoshelham & Elberink 2012 measured about 1.5 mm at 1 m for Kinect v1",
    "the measured depth lies more than ``margin_mm`` in front of the model",
    "Wall time per step (s, rounded to ms) and, after the body, ``total``.",
    "a median beyond 15 m is out of the range of consumer RGB-D sensors, about 4-10 m",
    "landmark_rms_px : float\n    RMS 2-D distance of the landmarks, px.",
    "the radii inflated by 25 %, which covers the identities' spread",
    "a contraction streams the rows from memory, so float32 halves its time (BENCHMARKS.md)",
])
def test_the_rule_lets_units_and_conventions_pass(text):
    assert figures(text) == [], text


def test_docstrings_are_read_from_modules_classes_and_functions():
    src = ('"""Module: took 3 s."""\n'
           'class A:\n    """Class: 4 ms."""\n    def f(self):\n        """Method: 5 ms."""\n'
           'def g():\n    # a comment may say why: measured 9 ms\n    x = "a string: 7 ms"\n    return x\n')
    found = [(name, figures(doc)) for name, _, doc in docstrings(src)]
    assert sorted(found) == [("<module>", ["3 s"]), ("A", ["4 ms"]), ("f", ["5 ms"])]


# ------------------------------------------------------------------------------------------ femtools
def test_no_docstring_quotes_a_run():
    bad = [h for rel, hits in HITS.items() if rel not in PENDING for h in hits]
    assert not bad, ("docstrings quote results of runs; keep the reasoning, move the figures to BENCHMARKS.md "
                     "(the benchmark's section, or \"one-off measurements\"):\n" + "\n".join(bad))


def test_the_pending_files_exist_and_still_need_it():
    for rel in PENDING:
        assert (ROOT / rel).is_file(), f"{rel} is gone: drop it from PENDING"
        assert rel in HITS, f"{rel} quotes no run any more: drop it from PENDING"


def test_the_benchmarks_sections_docstrings_name_exist():
    """A docstring that sends the reader to ``BENCHMARKS.md, "SECTION"`` names a section there."""
    headings = [" ".join(line[3:].split()).lower()
                for line in (ROOT / "BENCHMARKS.md").read_text(encoding="utf-8").splitlines() if line.startswith("## ")]
    named, missing = 0, []
    for path in sorted(PACKAGE.rglob("*.py")):
        for name, line, doc in docstrings(path.read_text(encoding="utf-8")):
            for m in re.finditer(r'BENCHMARKS\.md,\s+"([^"]+)"', doc):
                named += 1
                section = " ".join(m.group(1).split()).lower()
                if not any(h.startswith(section) for h in headings):
                    missing.append(f"{path.relative_to(ROOT)}:{line} {name}: {m.group(1)!r}")
    assert named >= 20, named
    assert not missing, "no such section in BENCHMARKS.md:\n" + "\n".join(missing)
