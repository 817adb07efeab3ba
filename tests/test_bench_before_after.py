"""The pure helpers of benchmarks/before_after.py: printed figures, their comparison, result arrays."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import before_after as ba  # noqa: E402
import before_after_compare as cmp  # noqa: E402

WHITESPACE_TABLE = """\
1. fit_landmarks_depth (default options): time per fit, vertex error
 level vertices    image   ms/fit LM steps rounds  pairs median mm  p95 mm  conv
    2K     2000 160x120     239.2     18.0    5.0    243     1.796   4.198 1/1
  full    11460 160x120     946.0     15.0    4.0    245     1.562   4.013 0/1
"""

MARKDOWN = """\
## 3. Identity: frame 1 against K = 2 keyframes (level 2000)

| identity | identity error mm | fit s | = serial |
|---|---|---|---|
| frame 1 | 1.04 | 0.977 | yes |
| K = 2 | 0.81 | 2.34 | NO |  <!-- wall 3.1 s -->
"""


def test_number_reads_printed_tokens():
    assert cmp.number("(0.024)") == "0.024"
    assert cmp.number("131,") == "131"
    assert cmp.number("-1.5e-3") == "-1.5e-3"
    assert cmp.number("88.7%") == "88.7"
    for text in ("640x480", "2K", "1/1", "yaw", "-"):
        assert cmp.number(text) is None


def test_whitespace_table_columns_by_position():
    f = cmp.parse_figures(WHITESPACE_TABLE)
    t = "1. fit_landmarks_depth (default options)"
    assert f[f"{t} | 2K · 160x120 | ms/fit"] == ("239.2", True)
    assert f[f"{t} | 2K · 160x120 | LM steps"] == ("18.0", False)
    assert f[f"{t} | full · 160x120 | median mm"] == ("1.562", False)
    assert f[f"{t} | full · 160x120 | p95 mm"] == ("4.013", False)
    assert f[f"{t} | full · 160x120 | conv"] == ("0/1", False)
    assert f[f"{t} | 2K · 160x120 | vertices"] == ("2000", False)
    assert len(f) == 2 * 8


def test_markdown_table_labels_values_and_comments():
    f = cmp.parse_figures(MARKDOWN)
    t = "3. Identity"
    assert f[f"{t} | frame 1 | identity error mm"] == ("1.04", False)
    assert f[f"{t} | K = 2 | fit s"] == ("2.34", True)
    assert f[f"{t} | K = 2 | = serial"] == ("NO", False)
    assert not any("wall" in k for k in f)


def test_rows_sharing_a_label_are_told_apart_by_their_first_numbers():
    text = " level max pairs median mm\n    2K      1000     1.796\n    2K      3000     1.700\n    2K       all     1.5\n"
    f = cmp.parse_figures(text)
    assert f["2K · 1000 | median mm"] == ("1.796", False)
    assert f["2K · 3000 | median mm"] == ("1.700", False)
    assert f["2K · all | median mm"] == ("1.5", False)


def test_text_lines_named_by_label_and_context_times_by_unit():
    f = cmp.parse_figures("hierarchical frame 0: 1058 ms  median 0.274  p95 0.627 mm  converged\n"
                          "build broadcast: 399 MB pickled (0.97 s to pickle)\nload average 3.2\n")
    assert f["hierarchical frame 0 | § ms"] == ("1058", True)
    assert f["hierarchical frame 0 | ms median § p95"] == ("0.274", False)
    assert f["build broadcast | § MB"] == ("399", False)
    assert f["build broadcast | MB pickled § s"] == ("0.97", True)
    assert not any("load" in k for k in f)


def test_keep_and_time_hints():
    text = ("3. fit: depth_scale 34.4 ms\n\n| case | check | ms | ratio |\n|---|---|---|---|\n"
            "| 1. Biwi | scan | 0.2 | 0.07 |\n| 3. fit_frame | both | 58.3 | 0.081 |\n")
    f = cmp.parse_figures(text, keep=r"^\| 3\. ")
    assert set(f) == {"3. fit_frame · both | ms", "3. fit_frame · both | ratio"}
    assert all(t for _, t in f.values())
    g = cmp.parse_figures("case  alternation\nfull      337.0\n", time_columns=("alternation",))
    assert g["full | alternation"] == ("337.0", True)


def test_compare_values_times_and_missing():
    before = {"a": ("1.000", False), "b": ("2.0", False), "t": ("10", True), "gone": ("1", False), "s": ("yes", False)}
    after = {"a": ("1.000", False), "b": ("2.5", False), "t": ("12", True), "new": ("3", False), "s": ("NO", False)}
    rows = {r[0]: r for r in cmp.compare(before, after)}
    assert rows["a"][3] == "="
    assert rows["b"][3].startswith("+0.5")
    assert rows["t"][3] == pytest.approx(1.2)
    assert rows["gone"][3] == "only before" and rows["new"][3] == "only after"
    assert rows["s"][3] == "differs"


def test_median_figures_over_repeats():
    m = cmp.median_figures([{"t": ("10", True), "v": ("1", False)}, {"t": ("30", True), "v": ("1", False)},
                            {"t": ("20", True), "v": ("2", False)}])
    assert m["t"] == ("20", True)
    assert m["v"] == ("1 / 1 / 2", False)


@dataclass
class _Inner:
    x: np.ndarray
    seconds: float


@dataclass
class _Result:
    R: np.ndarray
    status: str
    levels: tuple
    timings: dict
    info: dict
    nothing: object = None


def test_flatten_walks_results_and_leaves_times_out():
    r = _Result(np.eye(3), "converged", (_Inner(np.arange(3.0), 1.5),), {"total": 3.0}, {"n": 4, "read_ms": 2.0})
    out = cmp.flatten(r, "fit", {})
    assert set(out) == {"fit/R", "fit/status", "fit/levels/0/x", "fit/info/n"}
    assert out["fit/status"] == np.asarray("converged")
    big = cmp.flatten({"core": np.zeros(1000)}, "b", {}, max_size=10)
    assert str(big["b/core"]).startswith("sha256 ")


def test_compare_arrays_bit_identity_and_differences():
    a = {"same": np.array([1.0, np.nan]), "near": np.array([1.0, 2.0]), "shape": np.zeros(2), "s": np.asarray("ok"),
         "only": np.zeros(1)}
    b = {"same": np.array([1.0, np.nan]), "near": np.array([1.0, 2.0 + 1e-12]), "shape": np.zeros(3),
         "s": np.asarray("not ok")}
    rows = {r[0]: r for r in cmp.compare_arrays(a, b)}
    assert rows["same"][1] == "bit-identical"
    assert rows["near"][1] == "differs (1 of 2)"
    assert rows["near"][2] == pytest.approx(1e-12, rel=1e-3) and rows["near"][3] == pytest.approx(5e-13, rel=1e-3)
    assert rows["shape"][1] == "float64[2] -> float64[3]"
    assert rows["s"][1].startswith("differs")
    assert rows["only"][1] == "only before"
    # -0.0 and 0.0 are equal numbers but not the same bits
    z = cmp.compare_arrays({"z": np.array([0.0])}, {"z": np.array([-0.0])})[0]
    assert z[1].startswith("equal values, other bits") and z[2] == 0.0


def test_run_order_alternates_over_benchmarks_and_repeats():
    firsts = [ba.run_order(i, r)[0] for i in range(3) for r in range(2)]
    assert firsts == ["before", "after", "after", "before", "before", "after"]
    assert sorted(ba.run_order(1, 0)) == ["after", "before"]


def test_benchmark_arguments_fill_in_both_modes():
    paths = {"build": Path("/d/build"), "small": Path("/d/small")}
    for b in ba.BENCHES:
        for mode in ("full", "quick"):
            v = ba._values(b, mode, paths, Path("/d"))
            args = [x.format(**v) for x in b.args]
            assert all("{" not in x for x in args), (b.name, mode)
            if b.prep:
                b.prep.format(**v)
        assert set(b.full) == set(b.quick), b.name
    assert len({b.name for b in ba.BENCHES}) == len(ba.BENCHES)


def test_foreign_imports_names_a_process_that_took_another_femtools(tmp_path):
    tree = ba.Tree("after", "0" * 40, "", tmp_path / "after", tmp_path / "after.path")
    log = tmp_path / "imports.tsv"
    log.write_text(f"start\t1\tfemtools\t{tmp_path}/after/femtools/__init__.py\n"
                   f"exit\t1\tfemtools_cli\t{tmp_path}/after/cli/main.py\n"
                   f"exit\t2\tfemtools\t/work/main/femtools/fitting/fit.py\n")
    assert ba.foreign_imports(tree, log) == ["process 2 imported femtools from /work/main/femtools/fitting/fit.py"]
