"""Dataset manifests (``<repo>/data_manifests/*.json``, shipped in the wheel as
``femtools/manifests/*.json``) and the cheap on-disk checks of the model datasets against them.

The checks read headers and array shapes only (``shape.bs`` headers, MAT/HDF5/npz array
headers), never whole models, so checking a 1 GB FaceWarehouse copy takes well under a second per
hundred testers. :data:`CHECKERS` holds those of FaceWarehouse, BFM 2009/2017 and ICT-FaceKit;
the RGB-D datasets' live with their readers (:mod:`femtools.rgbd.manifest_checks`), and
:func:`femtools.datasets_check.check_dataset`, above both, runs any of them. A checker is
``check(path, manifest, checks)`` with ``checks`` a :class:`Checks`.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import DatasetError, FemtoolsError

__all__ = ["MANIFEST_DIR", "DATASETS", "load_manifest", "detect", "CHECKERS", "Checks", "CheckReport"]


def _manifest_dir() -> Path:
    # An installed wheel carries them as package data femtools/manifests/ (pyproject maps the
    # promised top-level data_manifests/ folder there); a source tree or editable install reads
    # the folder itself.
    installed = Path(__file__).resolve().parents[1] / "manifests"
    return installed if installed.is_dir() else Path(__file__).resolve().parents[2] / "data_manifests"


MANIFEST_DIR = _manifest_dir()
DATASETS = ("facewarehouse", "bfm2009", "bfm2017", "ict_facekit", "biwi", "facewarehouse_trainingpose")


def load_manifest(name: str) -> dict:
    """The manifest dict of ``name`` (one of :data:`DATASETS`)."""
    path = MANIFEST_DIR / f"{name}.json"
    if name not in DATASETS or not path.is_file():
        raise DatasetError(path, f"no manifest for dataset {name!r}; known: {', '.join(DATASETS)}")
    return json.loads(path.read_text(encoding="utf-8"))


@dataclass(frozen=True)
class CheckReport:
    """Result of :func:`femtools.datasets_check.check_dataset`: one ``(check, ok, detail)`` row per check."""

    name: str
    path: str
    checks: tuple

    @property
    def ok(self) -> bool:
        return all(ok for _, ok, _ in self.checks)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "path": self.path,
            "ok": self.ok,
            "checks": [{"check": c, "ok": ok, "detail": d} for c, ok, d in self.checks],
        }


def detect(path: str | os.PathLike) -> tuple[str, Path] | None:
    """Which model dataset ``path`` is, as ``(name, path to check)``; None when it is none of them.

    A folder is FaceWarehouse (``Tester_*`` folders, or a ``FaceWarehouse/`` in it), BFM 2009
    (``01_MorphableModel.mat`` in it) or BFM 2017 (a ``model2017*.h5`` in it); a file is told by its
    suffix (``.mat``, ``.h5``, ``.npz`` for ICT-FaceKit).
    """
    path = Path(path)
    if path.is_dir():
        if any(p.name.startswith("Tester_") for p in path.iterdir()):
            return "facewarehouse", path
        if (path / "FaceWarehouse").is_dir():
            return "facewarehouse", path / "FaceWarehouse"
        if (path / "01_MorphableModel.mat").is_file():
            return "bfm2009", path / "01_MorphableModel.mat"
        h5 = sorted(path.glob("model2017*.h5"))
        return ("bfm2017", h5[0]) if h5 else None
    name = {".mat": "bfm2009", ".h5": "bfm2017", ".npz": "ict_facekit"}.get(path.suffix.lower())
    return None if name is None else (name, path)


class Checks:
    """The rows a checker adds (``add``; ``count`` compares a count with the release's, failing it
    only when ``strict``) and its progress callback ``progress(done, total, label)``."""

    def __init__(self, strict: bool, progress: Callable[..., None] | None = None):
        self.rows: list[tuple[str, bool, str]] = []
        self.strict = strict
        # checkers that walk every frame report progress(done, total, label)
        self.progress = progress or (lambda done, total, label=None: None)

    def add(self, check: str, ok: bool, detail: str) -> bool:
        self.rows.append((check, bool(ok), detail))
        return bool(ok)

    def count(self, check: str, got: int, release) -> None:
        if release is None:
            self.add(check, True, f"{got} (release count unknown)")
        elif got == release:
            self.add(check, True, f"{got} (as in the release)")
        else:
            self.add(check, not self.strict, f"{got} (the release has {release})")


def _check_facewarehouse(path: Path, man: dict, c: Checks) -> None:
    from ..mesh import read_obj_vertices
    from .facewarehouse import list_testers
    from .shape_bs import read_shape_bs_header

    testers = list_testers(path)
    c.count("testers", len(testers), man["counts"]["testers"])
    headers, problems = {}, []
    for _, t in testers:
        bs = t / "Blendshape" / "shape.bs"
        if not (t / "Blendshape").is_dir():
            problems.append(f"{t / 'Blendshape'}: missing")
        elif bs.is_file():
            try:
                headers[t.name] = read_shape_bs_header(bs)
            except DatasetError as exc:
                problems.append(str(exc))
        elif not (t / "Blendshape" / "shape_0.obj").is_file():
            problems.append(f"{t / 'Blendshape'}: neither shape.bs nor shape_0.obj")
    detail = "; ".join(problems[:3]) + (" ..." if len(problems) > 3 else "")
    c.add("tester files", not problems, detail or f"{len(testers)} testers readable")
    if headers:
        distinct = sorted(set(headers.values()))
        c.add("shape.bs headers agree", len(distinct) == 1, f"(shapes, vertices, faces) = {distinct[:3]}")
        S, n, _ = distinct[0]
        c.count("expressions", S, man["counts"]["expressions"])
        c.count("vertices", n, man["counts"]["vertices"])
    first = testers[0][1] / "Blendshape" / "shape_0.obj"
    if first.is_file():
        try:
            nv = len(read_obj_vertices(first))
            ok = not headers or nv == next(iter(headers.values()))[1]
            c.add("template shape_0.obj", ok, f"{first.name}: {nv} vertices")
        except FemtoolsError as exc:
            c.add("template shape_0.obj", False, str(exc))
    else:
        c.add("template shape_0.obj", False, f"{first}: missing (faces and uv come from it)")


def _shape_ok(shape, want, sizes) -> bool:
    if len(shape) != len(want):
        return False
    for s, w in zip(shape, want):
        if isinstance(w, int):
            if s != w:
                return False
        elif w in sizes and sizes[w] != s:
            return False
        else:
            sizes.setdefault(w, s)
    return True


def _check_arrays(shapes: dict, man: dict, c: Checks, optional=()) -> dict:
    sizes: dict = {}
    for key, want in man["arrays"].items():
        if key not in shapes:
            c.add(f"field {key}", key in optional, "missing" + (" (optional)" if key in optional else ""))
            continue
        want = [w if isinstance(w, int) else str(w) for w in want]
        got = tuple(shapes[key])
        if key in ("shapeMU", "texMU", "shapeEV", "texEV") and len(got) == 1:
            got = got + (1,)
        c.add(f"field {key}", _shape_ok(got, want, sizes), f"shape {got}")
    return sizes


def _check_bfm2009(path: Path, man: dict, c: Checks) -> None:
    import scipy.io

    try:
        shapes = {name: shape for name, shape, _ in scipy.io.whosmat(path)}
    except NotImplementedError:
        import h5py

        with h5py.File(path, "r") as f:
            shapes = {k: tuple(reversed(f[k].shape)) for k in f if hasattr(f[k], "shape")}
    except (ValueError, TypeError, OSError, scipy.io.matlab.MatReadError) as exc:
        raise DatasetError(path, f"not a readable MATLAB file ({exc})") from None
    sizes = _check_arrays(shapes, man, c, optional=("segbin",))
    N = sizes.get("N") or (sizes["3N"] // 3 if "3N" in sizes else None)
    if N is not None:
        if "3N" in sizes:
            c.add("3N = 3 x N", sizes["3N"] == 3 * N, f"3N={sizes['3N']}, N={N}")
        c.count("vertices", N, man["counts"]["vertices"])
    if "K" in sizes:
        c.count("shape components", sizes["K"], man["counts"]["shape_components"])
    if "T" in sizes:
        c.count("triangles", sizes["T"], man["counts"]["triangles"])


def _check_bfm2017(path: Path, man: dict, c: Checks) -> None:
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DatasetError(path, f"not an HDF5 file ({exc})") from None
    with f:
        shapes = {k: f[k].shape for k in man["arrays"] if k in f}
    sizes = _check_arrays(shapes, man, c, optional=tuple(k for k in man["arrays"] if k.startswith("expression")))
    if "N" in sizes and "3N" in sizes:
        c.add("3N = 3 x N", sizes["3N"] == 3 * sizes["N"], f"3N={sizes['3N']}, N={sizes['N']}")
    if "N" in sizes:
        c.count("vertices", sizes["N"], man["counts"]["vertices"])
    if "K" in sizes:
        c.count("shape components", sizes["K"], man["counts"]["shape_components"])


def _npz_shapes(path: Path) -> dict:
    """Array shapes of an npz from the .npy headers inside the zip (no data read)."""
    out = {}
    try:
        with zipfile.ZipFile(path) as z:
            for info in z.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with z.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                    shape, _, _ = reader(fh)
                out[info.filename[:-4]] = shape
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise DatasetError(path, f"not a readable npz ({exc})") from None
    return out


def _check_ict(path: Path, man: dict, c: Checks) -> None:
    shapes = _npz_shapes(path)
    for key, want in man["arrays"].items():
        got = shapes.get(key)
        c.add(f"array {key}", got is not None and list(got) == list(want), "missing" if got is None else f"shape {got}")


#: manifest name -> checker of the model datasets
CHECKERS = {
    "facewarehouse": _check_facewarehouse,
    "bfm2009": _check_bfm2009,
    "bfm2017": _check_bfm2017,
    "ict_facekit": _check_ict,
}
