"""``femtools build``: every model-construction stage in order, resumable, one report.

Each stage has a key: the SHA-256 of its name, resolved options, the femtools version, the keys
of the stages it reads and fingerprints of the external files it reads. A stage whose key equals
the one recorded in ``pipeline.json`` and whose folder exists is skipped; a changed option or
input reruns it and, through the keys, every stage after it that reads it. Each stage writes its
folder atomically, and ``pipeline.json`` is rewritten after every stage, so an interrupted or
failed build keeps everything finished before it and resumes from the failed stage.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

from .. import __version__
from ..atomic import write_json
from ..errors import FemtoolsError, InputError
from ..provenance import input_fingerprint, options_dict
from .options import PipelineOptions, apply_overrides
from .stages import STAGES, Context

PIPELINE_JSON = "pipeline.json"
REPORT_DIR = "report"


@dataclass(frozen=True)
class StageRun:
    """What happened to one stage: ``status`` is ``ran``, ``skipped`` (unchanged) or ``n/a``."""

    name: str
    status: str
    key: str
    seconds: float
    summary: dict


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


def stage_key(name: str, stage_options: Any, upstream_keys: dict, external: dict) -> str:
    """The resumability key of one stage run (see the module docstring)."""
    doc = {
        "stage": name,
        "femtools_version": __version__,
        "options": options_dict(stage_options),
        "upstream": upstream_keys,
        "external": {k: input_fingerprint(p) for k, p in sorted(external.items())},
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def _load_state(out: Path) -> dict:
    path = out / PIPELINE_JSON
    if not path.is_file():
        if out.exists() and any(out.iterdir()):
            raise InputError(out, f"refusing to build into a non-empty folder that is not a femtools build (no {PIPELINE_JSON})")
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
    state = _load_state(out)
    out.mkdir(parents=True, exist_ok=True)
    chosen = default_stage_options(options)
    chosen.update(stage_options or {})
    chosen = apply_overrides(chosen, overrides)
    ctx = Context(out, options)
    t0 = time.perf_counter()
    keys: dict[str, str] = {}
    runs = []
    for name, spec in STAGES.items():
        if not spec.applies(options):
            continue
        opts = chosen[name]
        up = {u: keys[u] for u in spec.upstream if u in keys}
        key = stage_key(name, opts, up, spec.external(ctx))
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
        if on_stage:
            on_stage(name, "running")
        sub = None if progress is None else (lambda d, n, label=None, _s=name: progress(d, n, f"{_s}: {label or ''}"))
        t = time.perf_counter()
        try:
            summary = spec.run(ctx, opts, stage_dir, sub)
        except FemtoolsError as exc:
            state[name] = {"key": None, "status": "failed", "error": str(exc)}
            _save_state(out, options, state)
            raise
        seconds = round(time.perf_counter() - t, 3)
        state[name] = {"key": key, "status": "ran", "seconds": seconds, "summary": summary,
                       "options": options_dict(opts)}
        _save_state(out, options, state)
        runs.append(StageRun(name, "ran", key, seconds, summary))
        if on_stage:
            on_stage(name, "ran")
    _save_state(out, options, state)
    from .report import write_build_report

    report = write_build_report(ctx, runs)
    return PipelineResult(out, tuple(runs), report, round(time.perf_counter() - t0, 3))


def describe_options(options: PipelineOptions) -> dict:
    """Every stage's default options as JSON-ready dicts (for ``femtools build --show-options``)."""
    return {name: dataclasses.asdict(o) for name, o in default_stage_options(options).items()}
