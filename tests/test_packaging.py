"""The wheel: every package listed, manifests shipped as package data, the CLI namespaced, and an
install without the source tree that runs ``femtools --help`` and ``femtools datasets check``."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _listed() -> set:
    return set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])


def test_every_package_is_listed_in_pyproject():
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "femtools").rglob("__init__.py")}
    found |= {"femtools_cli." + ".".join(p.parent.relative_to(ROOT / "cli").parts) if p.parent != ROOT / "cli"
              else "femtools_cli" for p in (ROOT / "cli").rglob("__init__.py")}
    found.add("femtools.manifests")
    assert found == _listed(), f"add to / remove from pyproject [tool.setuptools] packages: {found ^ _listed()}"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out),
                    str(ROOT)], check=True, capture_output=True, text=True)
    (whl,) = out.glob("femtools-*.whl")
    return whl


def test_wheel_contents(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for m in ("facewarehouse", "bfm2009", "bfm2017", "ict_facekit", "biwi", "facewarehouse_trainingpose"):
        assert f"femtools/manifests/{m}.json" in names, m
    assert "femtools_cli/main.py" in names and "femtools/data/semantics/femtools.semantics.v1.schema.json" in names
    assert not any(n.startswith("cli/") for n in names)  # no top-level `cli` package to clash with others


def test_installed_wheel_runs_without_the_source_tree(wheel, tmp_path):
    from femtools.datasets.facewarehouse import write_facewarehouse

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    # the wheel itself is unpacked into the fresh environment; its dependencies (numpy, open3d, ...) come from
    # this environment's site-packages through a .pth (added as a plain path: its own .pth files, the editable
    # install's among them, are not processed, so the source tree stays out of reach)
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    rng = np.random.default_rng(0)
    V = rng.normal(size=(8, 3)) * 50.0
    write_facewarehouse(tmp_path / "FW", (V[None, None] + rng.normal(size=(2, 3, 8, 3))).astype(np.float32),
                        np.array([[0, 1, 2, 3], [4, 5, 6, 7]]))
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    run = dict(cwd=tmp_path, env=env, capture_output=True, text=True)
    where = subprocess.run([str(py), "-c", "import femtools, femtools_cli; print(femtools.__file__)"], **run)
    assert where.returncode == 0, where.stderr
    assert str(ROOT) not in where.stdout and str(site) in where.stdout
    code = ("import sys; from femtools_cli.main import main; sys.argv = ['femtools'] + sys.argv[1:]; main()")
    r = subprocess.run([str(py), "-c", code, "--help"], **run)
    assert r.returncode == 0 and "datasets" in r.stdout, r.stderr
    r = subprocess.run([str(py), "-c", code, "datasets", "check", str(tmp_path / "FW")], **run)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "facewarehouse" in r.stdout.lower() and "testers" in r.stdout
