"""Every Python snippet and shell command in the README and docs/ runs as written.

They run in a fresh working directory holding ``out/``, a small synthetic build (the README's
``make demo`` writes the same layout at full size), with the environment's ``femtools`` on PATH.
Blocks fenced as ``python`` run as one script each; blocks fenced as ``sh`` run line by line
(``make`` lines excepted: ``make test`` is this suite, ``make demo`` the full-size build). Blocks
fenced as ``text`` are templates for the reader's own data, ``json`` and ``xml`` file formats: not run.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def _blocks(kind: str) -> list[tuple[str, int, str]]:
    out = []
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        for m in FENCE.finditer(text):
            if m.group(1) == kind:
                out.append((doc.relative_to(ROOT).as_posix(), text[: m.start()].count("\n") + 1, m.group(2)))
    return out


def test_docs_have_runnable_blocks():
    assert _blocks("python") and _blocks("sh")
    fences = {m.group(1) for doc in DOCS for m in FENCE.finditer(doc.read_text(encoding="utf-8"))}
    assert fences <= {"python", "sh", "text", "json", "xml"}, f"unknown fences {fences}: mark each block python, sh, text, json or xml"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    from femtools.pipeline import PipelineOptions, run_pipeline

    work = tmp_path_factory.mktemp("docs")
    run_pipeline(work / "out", PipelineOptions(preset="small"))
    return work


def _env():
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["FEMTOOLS_NO_RENDER"] = "1"
    return env


@pytest.mark.parametrize("where,line,code", _blocks("python"), ids=lambda v: str(v) if isinstance(v, int) else None)
def test_python_snippet_runs(workdir, where, line, code):
    r = subprocess.run([sys.executable, "-c", code], cwd=workdir, env=_env(), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, f"{where}:{line}\n{code}\n{r.stdout}\n{r.stderr}"


@pytest.mark.parametrize("where,line,code", _blocks("sh"), ids=lambda v: str(v) if isinstance(v, int) else None)
def test_shell_commands_run(workdir, where, line, code):
    for cmd in [c for c in code.replace("\\\n", " ").splitlines() if c.strip() and not c.lstrip().startswith("#")]:
        cmd = re.sub(r"\s+#.*$", "", cmd)
        if cmd.split()[0] == "make":
            continue
        r = subprocess.run(["bash", "-c", cmd], cwd=workdir, env=_env(), capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"{where}:{line}: {cmd}\n{r.stdout}\n{r.stderr}"
