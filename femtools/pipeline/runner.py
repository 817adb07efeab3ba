"""``femtools build``: every model-construction stage in order, resumable, one report.

Each stage has a key: the SHA-256 of its name, resolved options, the femtools version, the keys
of the stages it reads and fingerprints of the external files it reads. A stage whose key equals
the one recorded in ``pipeline.json`` and whose folder exists is skipped; a changed option or
input reruns it and, through the keys, every stage after it that reads it. Each stage writes its
folder atomically, and ``pipeline.json`` is rewritten after every stage, so an interrupted or
failed build keeps everything finished before it and resumes from the failed stage.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

from .. import __version__
from ..atomic import check_link, check_replaceable, is_temporary, write_json
from ..errors import FemtoolsError, InputError
from ..provenance import digest, input_fingerprint, options_dict
from .options import PipelineOptions, apply_overrides, check_inputs
from .stages import STAGES, Context

PIPELINE_JSON = "pipeline.json"
REPORT_DIR = "report"


@dataclass(frozen=True)
class StageRun:
    """What happened to one stage: ``status`` is ``ran`` or ``skipped`` (unchanged).

    ``reasons`` says why a stage ran (``options: dense_max_distance_mm 3.0 -> 2.5``, ``upstream
    build-model reran``, ``input donor changed``, ``first run``, ``--force``).
    """

    name: str
    status: str
    key: str
    seconds: float
    summary: dict
    reasons: tuple = ()


@dataclass(frozen=True)
class PipelineResult:
    """A finished build: its folder, the stage runs in order, the report and total time."""

    out_dir: Path
    stages: tuple
    report_html: Path
    seconds: float

    def stage(self, name: str) -> StageRun:
        return next(s for s in self.stages if s.name == name)


def default_stage_options(options: PipelineOptions) -> dict[str, Any]:
    """The default options dataclass of every stage that applies to ``options``."""
    return {name: spec.default_options(options) for name, spec in STAGES.items() if spec.applies(options)}


def key_parts(name: str, stage_options: Any, upstream_keys: dict, external: dict) -> dict:
    """What a stage's key is made of: recorded in ``pipeline.json`` to say why a stage reruns."""
    return {
        "stage": name,
        "femtools_version": __version__,
        "options": options_dict(stage_options),
        "upstream": upstream_keys,
        "external": {k: input_fingerprint(p) for k, p in sorted(external.items())},
    }


def stage_key(name: str, stage_options: Any, upstream_keys: dict, external: dict) -> str:
    """The resumability key of one stage run (see the module docstring)."""
    return digest(key_parts(name, stage_options, upstream_keys, external))


def _short(v: Any) -> str:
    text = json.dumps(v, default=str) if isinstance(v, (list, dict)) else str(v)
    return text if len(text) <= 40 else text[:37] + "..."


def rerun_reasons(previous: dict, parts: dict, *, force: bool) -> list[str]:
    """Why a stage runs, from its previous record and its key parts now (plain words)."""
    if force:
        return ["--force"]
    if not previous:
        return ["first run"]
    if previous.get("status") == "failed":
        return ["it failed last time"]
    old = previous.get("key_parts")
    if not isinstance(old, dict):
        return ["no earlier record of its inputs"]
    reasons = []
    if old.get("femtools_version") != parts["femtools_version"]:
        reasons.append(f"femtools {old.get('femtools_version')} -> {parts['femtools_version']}")
    o_old, o_new = old.get("options", {}), parts["options"]
    for k in sorted(set(o_old) | set(o_new)):
        if o_old.get(k, "(unset)") != o_new.get(k, "(unset)"):
            reasons.append(f"option {k}: {_short(o_old.get(k, '(unset)'))} -> {_short(o_new.get(k, '(unset)'))}")
    for k, v in parts["upstream"].items():
        if old.get("upstream", {}).get(k) != v:
            reasons.append(f"upstream stage {k} changed")
    for k, v in parts["external"].items():
        if old.get("external", {}).get(k) != v:
            reasons.append(f"input {k} ({v.get('path')}) changed")
    return reasons or ["its output folder is missing"]


def _load_state(out: Path) -> dict:
    path = check_link(out) / PIPELINE_JSON
    if not path.is_file():
        # a first stage killed before pipeline.json was written leaves only its temporary
        if out.exists() and any(not is_temporary(p.name) for p in out.iterdir()):
            raise InputError(out, "refusing to build into a non-empty folder that is not a femtools build "
                                  f"(no {PIPELINE_JSON})")
        return {}
    try:
        return json.loads(path.read_text()).get("stages", {})
    except (OSError, ValueError) as exc:
        raise InputError(path, f"unreadable build state ({exc}); remove it or use a new folder") from None


def _save_state(out: Path, options: PipelineOptions, state: dict) -> None:
    write_json(out / PIPELINE_JSON, {"femtools_version": __version__, "pipeline_options": options_dict(options),
                                     "stages": state})


def run_pipeline(
    out_dir,
    options: PipelineOptions | None = None,
    *,
    overrides: Iterable[str] = (),
    stage_options: dict | None = None,
    progress: Callable[..., None] | None = None,
    on_stage: Callable[[str, str], None] | None = None,
) -> PipelineResult:
    """Run (or resume) the whole model construction into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        The build folder: one sub-folder per stage, ``pipeline.json`` and ``report/index.html``.
    options : PipelineOptions or None
        Data paths (the synthetic default when empty), ``force``.
    overrides : iterable of str
        ``stage.field=value`` changes to stage options (:func:`apply_overrides`).
    stage_options : dict or None
        Options dataclasses by stage name, replacing the defaults (overrides apply on top).
    progress : callable(done, total, label) or None
        Progress within stages; the label starts with the stage name.
    on_stage : callable(name, status) or None
        Called with ``running`` before a stage and ``ran`` / ``skipped`` after.

    Returns
    -------
    PipelineResult

    Raises
    ------
    FemtoolsError
        From the failing stage (its message names the file); ``pipeline.json`` then records
        the failure and every stage finished before it stays in place.
    """
    options = options or PipelineOptions()
    out = Path(out_dir)
    chosen = resolve_stage_options(options, overrides=overrides, stage_options=stage_options)
    check_inputs(options)
    state = _load_state(out)
    # the build report is written last: refuse a folder it may not replace before any stage runs
    check_replaceable(out / REPORT_DIR, "report.json", "femtools report", kind="report", record="report.json")
    out.mkdir(parents=True, exist_ok=True)
    ctx = Context(out, options)
    t0 = time.perf_counter()
    keys: dict[str, str] = {}
    runs = []
    for name, spec in STAGES.items():
        if not spec.applies(options):
            continue
        opts = chosen[name]
        up = {u: keys[u] for u in spec.upstream if u in keys}
        parts = key_parts(name, opts, up, spec.external(ctx))
        key = digest(parts)
        keys[name] = key
        stage_dir = ctx.dir(name)
        previous = state.get(name, {})
        if not options.force and previous.get("key") == key and previous.get("status") in ("ran", "skipped") \
                and stage_dir.is_dir():
            state[name] = {**previous, "status": "skipped"}
            runs.append(StageRun(name, "skipped", key, 0.0, previous.get("summary", {})))
            if on_stage:
                on_stage(name, "skipped")
            continue
        reasons = tuple(rerun_reasons(previous, parts, force=options.force))
        if on_stage:
            on_stage(name, "running")
        sub = None if progress is None else (lambda d, n, label=None, _s=name: progress(d, n, f"{_s}: {label or ''}"))
        t = time.perf_counter()
        try:
            summary = spec.run(ctx, opts, stage_dir, sub)
        except FemtoolsError as exc:
            state[name] = {"key": None, "status": "failed", "error": str(exc), "key_parts": parts}
            _save_state(out, options, state)
            raise
        seconds = round(time.perf_counter() - t, 3)
        state[name] = {"key": key, "status": "ran", "seconds": seconds, "summary": summary,
                       "options": options_dict(opts), "reasons": list(reasons), "key_parts": parts}
        _save_state(out, options, state)
        runs.append(StageRun(name, "ran", key, seconds, summary, reasons))
        if on_stage:
            on_stage(name, "ran")
    _save_state(out, options, state)
    from .report import write_build_report

    report = write_build_report(ctx, runs)
    return PipelineResult(out, tuple(runs), report, round(time.perf_counter() - t0, 3))


def resolve_stage_options(options: PipelineOptions, *, overrides: Iterable[str] = (),
                          stage_options: dict | None = None) -> dict[str, Any]:
    """Every applicable stage's options: defaults, ``stage_options`` replacing them, ``overrides`` on top."""
    chosen = default_stage_options(options)
    chosen.update(stage_options or {})
    return apply_overrides(chosen, overrides)


def describe_options(options: PipelineOptions, overrides: Iterable[str] = ()) -> dict:
    """Every stage's resolved options, overrides applied and validated, as the flat fields that
    ``--set STAGE.FIELD=VALUE`` takes (for ``femtools build --show-options``)."""
    return {name: options_dict(o) for name, o in resolve_stage_options(options, overrides=overrides).items()}
