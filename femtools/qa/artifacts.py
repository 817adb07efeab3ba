"""The ``qa`` stage's artifact contract: its file names and :func:`read_qa`.

A qa output is a report directory (:class:`femtools.reporting.Report`) at the top of the
output folder, with the findings in ``qa.json`` (the stage's marker).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError

__all__ = ["QA_FILES", "QA_JSON", "QAOutput", "read_qa"]

#: artifact name -> file name inside a qa output
QA_FILES = {
    "qa": "qa.json",
    "report": "index.html",
    "report_json": "report.json",
    "figures": "figures",
    "options": "options.json",
}
#: the record every qa output has (the stage's marker)
QA_JSON = QA_FILES["qa"]


@dataclass(frozen=True, eq=False)
class QAOutput:
    """A ``femtools qa`` output as read back by :func:`read_qa`.

    Attributes
    ----------
    directory : Path
    kind : str
        ``"mesh"``, ``"facewarehouse"`` or ``"bfm"``.
    stats : dict
        :meth:`femtools.geometry.topology.MeshStats.to_dict` (with the boundary loops).
    warnings : tuple of str
        Problems found; empty when clean.
    meta : dict
        ``qa.json`` as written (input, subject, details, figures).
    """

    directory: Path
    kind: str
    stats: dict
    warnings: tuple
    meta: dict

    def path(self, key: str) -> Path:
        """File of artifact ``key`` (a key of :data:`QA_FILES`)."""
        return self.directory / QA_FILES[key]


def read_qa(directory: str | os.PathLike) -> QAOutput:
    """Read and validate a ``femtools qa`` output.

    Raises
    ------
    InputError
        Naming the folder when it is not a qa output, or ``qa.json`` when it is not the
        stage's record.
    """
    from ..stage import open_output

    d, meta = open_output(directory, QA_JSON, "qa")
    p = d / QA_JSON
    if meta.get("stage") != "qa" or not isinstance(meta.get("stats"), dict) \
            or not isinstance(meta.get("warnings"), list):
        raise InputError(p, "not the record of a `femtools qa` run (stage, stats, warnings)")
    return QAOutput(directory=d, kind=str(meta.get("kind")), stats=meta["stats"],
                    warnings=tuple(str(w) for w in meta["warnings"]), meta=meta)
