"""The comparisons of ``before_after.py``: a benchmark's printed figures, and result arrays.

Pure helpers (no femtools import): :func:`parse_figures` reads the tables and text lines a
benchmark prints into named figures, :func:`compare` sets two such sets side by side (values
equal or their difference, times as after/before), :func:`flatten` turns a result object into
named arrays and :func:`compare_arrays` reports each as bit-identical or by its differences;
:func:`bench_report` and :func:`fingerprint_report` write their Markdown.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

# ------------------------------------------------------------------------------------ printed figures
_NUM = re.compile(r"^[(\[{'\"~]*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)%?[)\]}'\",;:]*$")
_VALUE_WORD = re.compile(r"^(\d+/\d+|[-+]?[\d.]+(/[-+]?[\d.]+)+|-|yes|no|NO|YES)$")
_TIME_WORDS = {"ms", "s", "sec", "seconds", "fps", "ms/fit", "s/fit", "ms/frame", "jobs/min", "speed-up",
               "ratio", "cpu", "wall", "ms/frame)"}
_IGNORE = re.compile(r"load average|load \d|results: |^femtools (fit|track) reads the same|OPENBLAS_NUM_THREADS")


def number(token: str) -> str | None:
    """The number a printed token holds (``'(0.024)'`` -> ``'0.024'``, ``'131,'`` -> ``'131'``), else None."""
    m = _NUM.match(token)
    return m.group(1) if m else None


def _is_time(name: str) -> bool:
    return any(w in _TIME_WORDS for w in re.split(r"[\s()]+", name.lower()) if w)


def _tokens(line: str):
    toks = [(m.start(), m.end(), m.group()) for m in re.finditer(r"\S+", line)]
    lead = next((i for i, (_, _, t) in enumerate(toks) if set(t) != {"#"}), len(toks))
    if lead < len(toks) and re.fullmatch(r"\d+\.", toks[lead][2]):  # "1." of a numbered title
        toks[lead] = (*toks[lead][:2], "§" + toks[lead][2])
    return toks


def _short(title: str) -> str:
    """A table's name: its title line up to the first colon, at most six words."""
    return " ".join(title.lstrip("#").split(":")[0].split()[:6])


def _has_number(line: str) -> bool:
    return any(number(t) is not None for _, _, t in _tokens(line))


def _columns(header: str, row: str):
    """(column name, token) of each row token, the columns taken from the header line above it:
    a value takes the header word nearest by its end or start (right- or left-aligned fields),
    words joined by one space name one column ("LM steps"); a word no value took joins its
    neighbour. Tokens left of the header's first word, and words, are labels (column None)."""
    hw = _tokens(header)
    toks = [t for t in _tokens(row) if t[2] != "/"]  # "0.364 / 1.085": two values of one column
    if not hw:
        return [(None, t) for _, _, t in toks]
    is_value = [te > hw[0][0] and (number(t) is not None or bool(_VALUE_WORD.match(t))) for ts, te, t in toks]
    group = {i: -1 for i, (s, e, _) in enumerate(hw)  # header word -> the word naming its column (-1: a label's)
             if any(not v and s < te and ts < e for v, (ts, te, _) in zip(is_value, toks))}
    pick = {}
    for j, (ts, te, tok) in enumerate(toks):
        if is_value[j]:
            i = min(range(len(hw)), key=lambda i: (min(abs(te - hw[i][1]), abs(ts - hw[i][0])),
                                                   -(min(te, hw[i][1]) - max(ts, hw[i][0]))))
            pick[j] = group[i] = i
    for _ in range(len(hw)):
        for i in range(len(hw)):
            if i in group:
                continue
            if i + 1 < len(hw) and group.get(i + 1, -1) >= 0 and hw[i + 1][0] - hw[i][1] == 1:
                group[i] = group[i + 1]
            elif i > 0 and group.get(i - 1, -1) >= 0 and hw[i][0] - hw[i - 1][1] == 1:
                group[i] = group[i - 1]
    names = {g: " ".join(hw[i][2] for i in sorted(group) if group[i] == g) for g in set(group.values())}
    out, seen = [], {}
    for j, (_, _, tok) in enumerate(toks):
        if j not in pick:
            out.append((None, tok))
            continue
        name = names[pick[j]]
        seen[name] = seen.get(name, 0) + 1
        out.append((name if seen[name] == 1 else f"{name} ({seen[name]})", tok))
    return out


def _row(cells):
    """A table row's (label cells, [(column, value)]) from its (column, text) cells; a list like
    ``5.6/40.3/96.8`` under ``ms init/assoc/solve`` gives one value per part."""
    label, values = [], []
    for col, text in cells:
        v = number(text)
        if col is None or (v is None and not _VALUE_WORD.match(text)):
            label.append((col, text))
        elif v is None and "/" in text and "." in text:
            parts = text.split("/")
            words = col.split()
            names = (words[-1].split("/") if words and words[-1].count("/") == len(parts) - 1 else
                     [f"[{i + 1}]" for i in range(len(parts))])
            values += [(" ".join(words[:-1] + [n]) if words[-1].count("/") == len(parts) - 1 else f"{col} {n}",
                        number(x) or x) for n, x in zip(names, parts)]
        else:
            values.append((col, v if v is not None else text))
    return label, values


def _markdown_cells(line: str, header: list):
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    names, seen = [], {}
    for h in header:
        seen[h] = seen.get(h, 0) + 1
        names.append(h if seen[h] == 1 else f"{h} ({seen[h]})")
    return list(zip(names + [f"col {i}" for i in range(len(names), len(cells))], cells))


def _text_figures(line: str, hint: str, title: str = ""):
    """Figures of a text line ``(label, name, value, is_time)``: label = what precedes its first
    ':' (among its first words), each number named by the words around it (``'§'`` marks it,
    ``'#'`` the line's other numbers); a line without one that starts with words (a row of a sweep)
    is labelled by the title above, those words and its first number, the others by position."""
    toks = _tokens(line)
    colon = next((i for i, (_, _, t) in enumerate(toks[:8]) if t.endswith(":")), None)
    label = " ".join(t for _, _, t in toks[: colon + 1]).rstrip(":") if colon is not None else ""
    first = next((i for i, (_, _, t) in enumerate(toks) if number(t) is not None), None)
    row = colon is None and first is not None and first > 0
    if row:
        label, colon = " | ".join(x for x in (title, " ".join(t for _, _, t in toks[: first + 1])) if x), first
    shown = ["#" if number(t) is not None else t for _, _, t in toks]
    out = []
    for i, (_, _, t) in enumerate(toks):
        if (colon is not None and i <= colon) or number(t) is None:
            continue
        ctx = f"[{sum(number(x) is not None for _, _, x in toks[first + 1: i]) + 1}]" if row else \
            " ".join(shown[max(i - 2, (colon or -1) + 1): i] + ["§"] + shown[i + 1: i + 2])
        is_time = (i + 1 < len(toks) and toks[i + 1][2].strip(",;)").lower() in _TIME_WORDS) or \
            (i > 0 and toks[i - 1][2].lower().lstrip("(") in ("ratio", "best")) or bool(hint and re.search(hint, ctx))
        out.append((label, ctx, number(t), is_time))
    return out


def parse_figures(text: str, keep: str = "", time_columns=(), time_context: str = "") -> dict:
    """Figures printed by a benchmark: ``{name: (value as printed, is_time)}``, in print order.

    Tables (markdown, or whitespace columns under a header line) give ``title | row label |
    column``: the row label is its non-numeric cells (a level, a case), widened by its first
    numeric cells where two rows would share one; text lines give ``label | words § words``.
    """
    lines = [re.sub(r"<!--.*?-->", "", ln).rstrip() for ln in text.splitlines()]
    rows, title, md, ws = [], "", None, None  # rows: (table or None for text, label cells, values)
    for k, line in enumerate(lines):
        nxt = lines[k + 1] if k + 1 < len(lines) else ""
        if not line.strip():
            md = ws = None
            continue
        if _IGNORE.search(line):
            continue
        if line.startswith("|"):
            if md is None:
                md = [c.strip() for c in line.strip().strip("|").split("|")]
            elif not set(line) <= set("|-: ") and (not keep or re.search(keep, line)):
                rows.append((title, *_row(_markdown_cells(line, md))))
            continue
        if keep and not re.search(keep, line):
            continue
        if line.lstrip().startswith("#") or not _has_number(line):
            ws, title = (line, _title_before(lines, k)) if _has_number(nxt) and not nxt.startswith("|") \
                else (None, _short(line))
        elif ws is not None:
            rows.append((title, *_row(_columns(ws, line))))
        else:
            figs = _text_figures(line, time_context, title)
            rows.append((None, [], figs))
            colon = line.split(":")[0] if ":" in line else ""
            title = _short(line) if line.endswith(":") or (colon and not figs) else title
    return _name_figures(rows, tuple(time_columns))


def _title_before(lines, k: int) -> str:
    """The line right above a header names its table when it is text or a numbered title."""
    text = lines[k - 1].strip() if k > 0 else ""
    return _short(text) if text and (not _has_number(text) or re.match(r"#*\s*\d+\.\s", text)) else ""


def _name_figures(rows, time_columns: tuple) -> dict:
    """Row labels made unique within their table (by leading numeric cells), then the figures."""
    tables: dict = {}
    for table, label, values in rows:
        if table is not None:
            tables.setdefault(table, []).append((label, values))
    extra = {}  # rows whose labels collide: how many leading values widen them
    for table, trs in tables.items():
        base = [_label(lab, vals, 0) for lab, vals in trs]
        for name in {n for n in base if base.count(n) > 1}:
            group = [(lab, vals) for (lab, vals), b in zip(trs, base) if b == name]
            n = 0
            while len({_label(lab, vals, n) for lab, vals in group}) < len(group) and \
                    n < max(len(v) for _, v in group):
                n += 1
            extra[(table, name)] = n
    out, seen = {}, {}

    def put(key, v, is_time):
        while key in out:
            key += "'"
        out[key] = (v, is_time)

    for table, label, values in rows:
        if table is None:
            for lab, ctx, v, is_time in values:
                put(f"{lab} | {ctx}" if lab else ctx, v, is_time)
            continue
        n = extra.get((table, _label(label, values, 0)), 0)
        name = _label(label, values, n)
        seen[(table, name)] = seen.get((table, name), 0) + 1
        name = name if seen[(table, name)] == 1 else f"{name} #{seen[(table, name)]}"
        for col, v in values[n:]:
            put(" | ".join(x for x in (table, name, col) if x), v, _is_time(col) or col in time_columns)
    return out


def _label(label, values, n: int) -> str:
    return " · ".join([t for _, t in label] + [str(v) for _, v in values[:n]])


def compare(before: dict, after: dict) -> list:
    """Rows ``(figure, before, after, verdict, is_time)`` over both figure sets, in print order:
    a time's verdict is the ratio after/before (float), a value's ``"="`` or its difference."""
    rows = []
    for key in list(before) + [k for k in after if k not in before]:
        b, a = before.get(key), after.get(key)
        is_time = (b or a)[1]
        if b is None or a is None:
            rows.append((key, b[0] if b else "-", a[0] if a else "-", "only before" if a is None else "only after",
                         is_time))
            continue
        fb, fa = _float(b[0]), _float(a[0])
        if is_time:
            verdict = fa / fb if fb and fa is not None and math.isfinite(fb) else ("=" if a[0] == b[0] else "-")
        elif a[0] == b[0]:
            verdict = "="
        elif fb is not None and fa is not None:
            verdict = f"{fa - fb:+.4g}" + (f" ({100 * (fa - fb) / abs(fb):+.2g} %)" if fb else "")
        else:
            verdict = "differs"
        rows.append((key, b[0], a[0], verdict, is_time))
    return rows


def _float(text):
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def median_figures(runs: list) -> dict:
    """One figure set from a revision's repeats: a time's median, a value as printed when every
    repeat printed it alike (else ``'v1 / v2 ...'``, which compares as a difference)."""
    out = {}
    for figs in runs:
        for k, (v, t) in figs.items():
            out.setdefault(k, ([], t))[0].append(v)
    res = {}
    for k, (vs, t) in out.items():
        nums = [_float(v) for v in vs]
        if t and len(vs) > 1 and None not in nums:
            res[k] = (f"{sorted(nums)[len(nums) // 2]:.6g}" if len(nums) % 2 else
                      f"{(sorted(nums)[len(nums) // 2 - 1] + sorted(nums)[len(nums) // 2]) / 2:.6g}", t)
        else:
            res[k] = (vs[0] if len(set(vs)) == 1 else " / ".join(vs), t)
    return res


# ------------------------------------------------------------------------------------------ fingerprint
#: result fields that hold times, not arithmetic
_TIMING = re.compile(r"(^|_)(seconds|timings|times?|elapsed|fps|wall|read_ms|ms|s)$")
#: objects a result refers to but does not own (the model, the frame)
SKIP_TYPES = frozenset({"FitBuild", "FitLevel", "BilinearModel", "Frame", "AlbedoModel", "Renderer", "Camera"})


def flatten(obj, prefix: str, out: dict, *, skip=SKIP_TYPES, max_size: int = 0, depth: int = 0) -> dict:
    """Every array, number and string reachable from ``obj`` (dataclasses, femtools objects, dicts,
    sequences) into ``out`` as ``{path: ndarray}``; timing fields and the types ``skip`` left out.
    An array of more than ``max_size`` elements (when > 0) is kept as the SHA-256 of its bytes."""
    import dataclasses
    import hashlib

    import numpy as np

    name = prefix.rsplit("/", 1)[-1]
    if depth > 8 or obj is None or _TIMING.search(name) or type(obj).__name__ in skip or callable(obj):
        return out
    kw = dict(skip=skip, max_size=max_size, depth=depth + 1)
    if isinstance(obj, np.ndarray) and obj.dtype != object:
        if max_size and obj.size > max_size:
            digest = hashlib.sha256(np.ascontiguousarray(obj).tobytes()).hexdigest()
            obj = np.asarray(f"sha256 {digest} {obj.dtype} {list(obj.shape)}")
        out[prefix] = obj
    elif isinstance(obj, np.ndarray):
        for i, x in enumerate(obj.ravel()):
            flatten(x, f"{prefix}/{i}", out, **kw)
    elif isinstance(obj, (bool, int, float, complex, str, bytes, np.generic)):
        out[prefix] = np.asarray(obj)
    elif isinstance(obj, dict):
        for k in sorted(obj, key=str):
            flatten(obj[k], f"{prefix}/{k}", out, **kw)
    elif isinstance(obj, (list, tuple)):
        for i, x in enumerate(obj):
            flatten(x, f"{prefix}/{i}", out, **kw)
    elif dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            flatten(getattr(obj, f.name), f"{prefix}/{f.name}", out, **kw)
    elif type(obj).__module__.startswith("femtools") and hasattr(obj, "__dict__"):
        for k in sorted(vars(obj)):
            flatten(vars(obj)[k], f"{prefix}/{k}", out, **kw)
    return out


def compare_arrays(before: dict, after: dict) -> list:
    """Rows ``(name, verdict, max abs, max rel)`` over both array sets: ``bit-identical``,
    ``differs`` (with the largest differences), ``shape``/``dtype`` changes, or only on one side."""
    import numpy as np

    rows = []
    for k in sorted(set(before) | set(after)):
        if k not in after or k not in before:
            rows.append((k, "only before" if k not in after else "only after", None, None))
            continue
        a, b = np.asarray(before[k]), np.asarray(after[k])
        if a.dtype.kind == b.dtype.kind == "U" and a.shape == b.shape == ():
            rows.append((k, "bit-identical" if a == b else f"differs ({str(a)[:40]!r} -> {str(b)[:40]!r})",
                         None, None))
        elif a.dtype != b.dtype or a.shape != b.shape:
            rows.append((k, f"{a.dtype}{list(a.shape)} -> {b.dtype}{list(b.shape)}", None, None))
        elif a.tobytes() == b.tobytes():
            rows.append((k, "bit-identical", 0.0, 0.0))
        elif a.dtype.kind in "fciub":
            x, y = a.astype(np.complex128 if a.dtype.kind == "c" else np.float64), b.astype(
                np.complex128 if a.dtype.kind == "c" else np.float64)
            same = (x == y) | (np.isnan(x) & np.isnan(y))
            d = np.where(same, 0.0, np.abs(x - y))
            d = np.where(np.isnan(d), np.inf, d)
            rel = d / np.maximum(np.maximum(np.abs(x), np.abs(y)), np.finfo(np.float64).tiny)
            n = int((~same).sum())
            rows.append((k, f"differs ({n} of {a.size})" if n else "equal values, other bits (signed zeros, NaN payloads)",
                         float(d.max()), float(np.nanmax(rel))))
        else:
            rows.append((k, "differs", None, None))
    return rows


# ------------------------------------------------------------------------------------------ report
def _fmt_ratio(x) -> str:
    return f"{x:.2f}" if isinstance(x, float) else str(x)


def bench_report(res: dict, out: Path) -> list:
    """The Markdown of one benchmark: runs, differing values, time groups; all figures to figures/."""
    b, runs = res["bench"], res["runs"]
    lines = [f"### {b.name}: `{b.script}`", ""]
    if res["skipped"]:
        return lines + [f"Skipped: {res['skipped']}.", ""]
    figs = {t: median_figures([r["figures"] for r in runs if r["tree"] == t]) for t in ("before", "after")}
    for t in ("before", "after"):
        walls = [r["seconds"] for r in runs if r["tree"] == t]
        figs[t]["whole run, s"] = (f"{sorted(walls)[len(walls) // 2]:.1f}", True)
    rows = compare(figs["before"], figs["after"])
    order = ", ".join(f"{r['tree']}" for r in runs)
    failed = [f"{r['tree']} #{r['repeat']} exited {r['rc']}" for r in runs if r["rc"]]
    lines += [f"`{runs[0]['command']}` (paths: OUT_DIR/data); runs in this order: {order}."
              + (f" **{'; '.join(failed)}** (runs/{b.name}/*/stderr.txt)." if failed else ""), ""]
    values = [r for r in rows if not r[4]]
    diff = [r for r in values if r[3] != "="]
    lines.append(f"Values: {len(values)} figures, {len(values) - len(diff)} equal as printed"
                 + (f", {len(diff)} not:" if diff else "."))
    if diff:
        lines += ["", "| figure | before | after | difference |", "|---|---|---|---|"]
        lines += [f"| {k} | {x} | {y} | {v} |" for k, x, y, v, _ in diff]
    lines += ["", "| times | n | before (median) | after (median) | after/before (geometric mean; range) |",
              "|---|---|---|---|---|"]
    for group, ratios, bs, as_ in _time_groups([r for r in rows if r[4]]):
        rng = f"; {min(ratios):.2f}-{max(ratios):.2f}" if len(ratios) > 1 else ""
        gm = math.exp(sum(map(math.log, ratios)) / len(ratios)) if ratios else float("nan")
        lines.append(f"| {group} | {len(bs)} | {_median(bs)} | {_median(as_)} | {gm:.2f}{rng} |")
    wrote = sorted({w for r in runs for w in r["written"]})
    if wrote:
        top = sorted({"/".join(w.split("/")[:3]) for w in wrote})
        lines += ["", f"Data files the runs wrote in OUT_DIR/data ({len(wrote)}): " + ", ".join(top[:12])
                  + (" ..." if len(top) > 12 else "")]
    (out / "figures").mkdir(exist_ok=True)
    (out / "figures" / f"{b.name}.md").write_text("\n".join(
        [f"# {b.name}: every figure", "", "| figure | before | after | after/before or difference |",
         "|---|---|---|---|"] + [f"| {k} | {x} | {y} | {_fmt_ratio(v)} |" for k, x, y, v, _ in rows]) + "\n")
    return lines + [""]


def _time_groups(rows):
    """Time figures grouped by table and column: (name, ratios, before values, after values)."""
    groups: dict = {}
    for k, x, y, v, _ in rows:
        parts = k.split(" | ")
        name = f"{parts[0]} · {parts[-1]}" if len(parts) > 2 else parts[-1]
        g = groups.setdefault(name, ([], [], []))
        if isinstance(v, float) and v > 0:
            g[0].append(v)
        g[1].append(x)
        g[2].append(y)
    return [(k, *g) for k, g in groups.items()]


def _median(values) -> str:
    nums = sorted(f for f in map(_float, values) if f is not None)
    return f"{nums[len(nums) // 2]:.4g}" if nums else "-"


def fingerprint_report(fp: dict, out: Path) -> list:
    rows = compare_arrays(fp["before"][1], fp["after"][1])
    (out / "fingerprint.md").write_text("\n".join(
        ["# Fingerprint: every array", "", "| array | before -> after | max abs | max rel |", "|---|---|---|---|"]
        + [f"| {k} | {v} | {'' if d is None else f'{d:.3g}'} | {'' if r is None else f'{r:.3g}'} |"
           for k, v, d, r in rows]) + "\n")
    groups: dict = {}
    for k, v, d, r in rows:
        g = groups.setdefault(k.split("/")[0], [0, 0, 0.0, 0.0])
        g[0] += 1
        g[1] += v == "bit-identical"
        g[2], g[3] = max(g[2], d or 0.0), max(g[3], r or 0.0)
    lines = ["## Bit identity: the public API at both revisions", "",
             f"Job seconds: before {fp['before'][0]:.0f}, after {fp['after'][0]:.0f}. Every array in "
             "OUT_DIR/fingerprint.md.", "",
             "| call | arrays | bit-identical | max abs difference | max rel difference |", "|---|---|---|---|---|"]
    lines += [f"| {k} | {n} | {same} | {d:.3g} | {r:.3g} |" for k, (n, same, d, r) in groups.items()]
    diff = [x for x in rows if x[1] != "bit-identical"]
    if diff:
        lines += ["", f"Not bit-identical ({len(diff)}):", "", "| array | before -> after | max abs | max rel |",
                  "|---|---|---|---|"]
        lines += [f"| {k} | {v} | {'' if d is None else f'{d:.3g}'} | {'' if r is None else f'{r:.3g}'} |"
                  for k, v, d, r in diff[:200]]
    return lines + [""]
