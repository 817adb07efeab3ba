"""``femtools datasets check PATH``: which licensed dataset a local copy is, and a cheap check of
it against its manifest.

It sits above both homes of the checks, so that neither imports the other: the model datasets'
(FaceWarehouse, BFM 2009/2017, ICT-FaceKit) in :mod:`femtools.datasets.manifest`, and the RGB-D
datasets' (Biwi, FaceWarehouse TrainingPose) in :mod:`femtools.rgbd.manifest_checks`, beside
their readers. Headers and array shapes are read, never whole models; a Biwi copy gets every
frame's depth run lengths walked (:func:`femtools.rgbd.manifest_checks.scan_depth_bin`), with
progress.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Literal

from .datasets import manifest
from .datasets.manifest import CheckReport, Checks, load_manifest
from .errors import DatasetError
from .rgbd import manifest_checks

__all__ = ["CHECKERS", "CheckOptions", "detect_dataset", "check_dataset"]

#: manifest name -> checker, for every dataset of :data:`femtools.datasets.manifest.DATASETS`
CHECKERS = {**manifest.CHECKERS, **manifest_checks.CHECKERS}


@dataclass(frozen=True, kw_only=True)
class CheckOptions:
    """Options of ``femtools datasets check`` (one CLI option per field)."""

    name: Literal["auto", "facewarehouse", "bfm2009", "bfm2017", "ict_facekit", "biwi",
                  "facewarehouse_trainingpose"] = field(
        default="auto", metadata={"help": "Which dataset PATH is; auto detects it from the layout."})
    strict: bool = field(
        default=False,
        metadata={"help": "Require the public release's counts (150 testers, 47 expressions, ...) "
                          "instead of accepting a smaller copy in the same layout."})


def detect_dataset(path: str | os.PathLike) -> tuple[str, Path]:
    """Guess which dataset ``path`` is; returns ``(name, path to check)``.

    A model dataset by :func:`femtools.datasets.manifest.detect`, else a Biwi folder by
    :func:`femtools.rgbd.manifest_checks.detect` (TrainingPose is never guessed: name it).

    Raises
    ------
    DatasetError
        Naming ``path`` when it does not exist or is none of them.
    """
    path = Path(path)
    if not path.is_dir() and not path.exists():
        raise DatasetError(path, "not found")
    found = manifest.detect(path)
    if found is not None:
        return found
    if path.is_dir():
        name = manifest_checks.detect(path)
        if name:
            return name, path
        raise DatasetError(path, "cannot tell which dataset this folder is (no Tester_*, 01_MorphableModel.mat, "
                                 "model2017*.h5)")
    raise DatasetError(path, f"cannot tell which dataset a {path.suffix.lower() or 'suffix-less'} file is")


def check_dataset(path: str | os.PathLike, name: str | None = None, *, strict: bool = False,
                  progress: Callable[..., None] | None = None) -> CheckReport:
    """Check a dataset copy against its manifest (cheaply: headers and shapes).

    Parameters
    ----------
    path : str or PathLike
        A FaceWarehouse root, a BFM file (or its folder), the ICT npz, a Biwi folder, or (with
        ``name``) a FaceWarehouse TrainingPose folder.
    name : str or None
        Dataset name (:data:`~femtools.datasets.manifest.DATASETS`); detected from ``path`` when None.
    strict : bool
        If True, counts must equal the public release's; otherwise a smaller dataset in the
        same layout passes with the difference noted.
    progress : callable(done, total, label), optional
        Called as the checks that visit every frame (Biwi) go.

    Returns
    -------
    CheckReport
        Structural problems are failed rows, not exceptions; a path that cannot be opened at
        all raises :class:`~femtools.errors.DatasetError`.
    """
    path = Path(path)
    if name is None:
        name, target = detect_dataset(path)
    else:
        target = path
        if name == "bfm2009" and path.is_dir():
            target = path / "01_MorphableModel.mat"
    man = load_manifest(name)
    if not target.exists():
        raise DatasetError(target, "not found")
    c = Checks(strict, progress)
    try:
        CHECKERS[name](target, man, c)
    except DatasetError as exc:
        c.add("readable", False, str(exc))
    return CheckReport(name=name, path=str(target), checks=tuple(c.rows))
