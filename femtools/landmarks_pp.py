"""MeshLab PickPoints (``.pp``) files imported as femtools landmark files.

MeshLab's *Edit > PickPoints* tool saves the points a user clicked on a mesh as XML::

    <!DOCTYPE PickedPoints>
    <PickedPoints>
     <DocumentData> ... <DataFileName name="donor_mean.ply"/> ... </DocumentData>
     <point x="0.41" y="-29.8" z="112.1" name="nose_tip" active="1"/>
     ...
    </PickedPoints>

Coordinates are in the mesh's own frame and unit (mm for a mesh from ``femtools
export-mesh``). A picked point lies on a triangle, not on a vertex, so :func:`import_pickpoints`
snaps each to its nearest mesh vertex and reports the distance: a large snap means the point
was picked on another mesh, or the mesh moved. Points left unticked in MeshLab
(``active="0"``) are skipped with a warning.

The names are checked against the paper's 26 (:func:`check_landmark_names`), because the
registration pairs the model's and the donor's landmarks by name (by order only when the names
differ entirely): names missing from the 26, and names that are not among them, are warnings
naming the file and the names (with the closest of the 26 for a misspelling); a file that the
registration cannot use is refused: fewer than 3 points, points on fewer than 3 vertices or on
one line (the rigid fit needs 3 not on a line), and paper names mixed with other names (a typo:
such a file would be paired with one of the paper's names by order, not by name) unless
``other_names=True`` says the other mesh's file uses the same names.

:func:`write_pickpoints_template` writes a PickPoints template (``.pptpl``, the dialog's
*Load Template*) listing the paper's 26 landmark names, so the names in the ``.pp`` files of
the model and of the donor are spelt the same (the registration pairs them by name).
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError, OptionsError
from .landmarks import Landmarks

__all__ = ["PickPointsWarning", "PickedPoints", "read_pickpoints", "import_pickpoints", "write_pickpoints_template",
           "paper_landmark_names", "check_landmark_names", "DEFAULT_MAX_SNAP_MM", "MIN_LANDMARKS"]

#: Snap distance (mm) above which :func:`import_pickpoints` warns: a click lands within a
#: triangle, so on a mesh with ~1-2 mm edges an honest pick snaps well under this.
DEFAULT_MAX_SNAP_MM = 2.0

#: The registration's landmark fit is a rigid (Umeyama) fit: it needs 3 points not on one line.
MIN_LANDMARKS = 3


class PickPointsWarning(UserWarning):
    """Something in a PickPoints import worth a look (skipped points, far snaps, shared vertices)."""


@dataclass(frozen=True, eq=False)
class PickedPoints:
    """The active points of a ``.pp`` file.

    Attributes
    ----------
    names : tuple of str
        Unique names, in file order.
    points : (k, 3) float64
        Picked positions (mesh units; mm for femtools meshes).
    skipped : tuple of str
        Names of the inactive points that were left out.
    data_file : str
        The mesh file MeshLab recorded (``DataFileName``), or "".
    """

    names: tuple
    points: np.ndarray
    skipped: tuple
    data_file: str


def read_pickpoints(pp_path: str | os.PathLike) -> PickedPoints:
    """Parse a MeshLab PickPoints file.

    Raises
    ------
    InputError
        Naming the file: missing, not XML, not ``<PickedPoints>``, a point without a name or
        with a missing / non-numeric / non-finite coordinate, duplicate names, no active point.
    """
    import xml.etree.ElementTree as ET

    path = Path(pp_path)
    try:
        root = ET.fromstring(path.read_bytes())
    except (FileNotFoundError, IsADirectoryError):
        raise InputError(path, "PickPoints file not found") from None
    except ET.ParseError as exc:
        raise InputError(path, f"not a MeshLab PickPoints file: bad XML ({exc})") from None
    if root.tag != "PickedPoints":
        raise InputError(path, f"not a MeshLab PickPoints file: the root element is <{root.tag}>, not <PickedPoints>")
    names, points, skipped, seen = [], [], [], set()
    for i, el in enumerate(root.findall("point")):
        name = (el.get("name") or "").strip()
        if not name:
            raise InputError(path, f"point {i} has no name")
        if name in seen:
            raise InputError(path, f"duplicate point name {name!r}")
        seen.add(name)
        try:
            xyz = [float(el.get(c)) for c in "xyz"]
        except (TypeError, ValueError):
            raise InputError(path, f"point {name!r}: x, y and z must be numbers, got "
                                   f"{[el.get(c) for c in 'xyz']}") from None
        if not all(math.isfinite(v) for v in xyz):
            raise InputError(path, f"point {name!r}: coordinates are not finite")
        active = (el.get("active") or "1").strip()
        if active not in ("0", "1"):
            raise InputError(path, f"point {name!r}: active must be 0 or 1, got {active!r}")
        if active == "0":
            skipped.append(name)
            continue
        names.append(name)
        points.append(xyz)
    if not seen:
        raise InputError(path, "no <point> elements: pick the landmarks in MeshLab (Edit > PickPoints) and save")
    if not names:
        raise InputError(path, f"all {len(skipped)} points are inactive (unticked in PickPoints)")
    data = root.find("DocumentData/DataFileName")
    return PickedPoints(names=tuple(names), points=np.array(points, dtype=np.float64), skipped=tuple(skipped),
                        data_file=(data.get("name") or "") if data is not None else "")


def _paper_groups() -> dict:
    # the paper's 26 landmarks (docs/landmarks.md) carry their group; other names get none
    from .synth.semantics import LANDMARKS

    return {name: group for name, group, *_ in LANDMARKS}


def paper_landmark_names() -> tuple:
    """The 26 registration landmarks of the paper (Sec. II-B), in the documented order."""
    return tuple(_paper_groups())


def _listed(names, limit: int = 8) -> str:
    return ", ".join(names[:limit]) + (f", ... ({len(names)} in all)" if len(names) > limit else "")


def check_landmark_names(path, names, points, *, other_names: bool = False) -> list[str]:
    """Check picked landmarks for the registration; the warnings to give (each naming ``path``).

    Parameters
    ----------
    path : path-like
        The file, named in every message.
    names : sequence of str
        The landmark names, in file order.
    points : (k, 3) float
        Their positions (the snapped vertices' positions), mm.
    other_names : bool
        Let names other than the paper's 26 stand beside them (a warning, not a refusal).

    Returns
    -------
    list of str
        Warnings: names not among the paper's 26 (with the closest of them), the paper's names
        missing when the file uses them.

    Raises
    ------
    InputError
        Naming the file: fewer than :data:`MIN_LANDMARKS` landmarks, fewer than 3 distinct
        positions or all on one line, or the paper's names mixed with others (a misspelling)
        without ``other_names``.
    """
    import difflib

    names = list(names)
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(names) < MIN_LANDMARKS:
        raise InputError(path, f"{len(names)} landmark(s) ({', '.join(names)}): the registration's rigid fit needs at "
                               f"least {MIN_LANDMARKS}, not on one line (the paper marks 26, docs/landmarks.md)")
    distinct = np.unique(P, axis=0)
    extent = float(np.ptp(distinct, axis=0).max())
    sv = np.linalg.svd(distinct - distinct.mean(0), compute_uv=False) if len(distinct) >= 3 else np.zeros(2)
    # the second singular value is the spread off the best line through the points
    if len(distinct) < MIN_LANDMARKS:
        raise InputError(path, f"the {len(names)} landmarks snap to only {len(distinct)} distinct vertex(es): the "
                               f"registration's rigid fit needs at least {MIN_LANDMARKS}, not on one line")
    if sv[1] <= 1e-6 * max(extent, 1e-12) * np.sqrt(len(distinct)):
        raise InputError(path, f"the {len(names)} landmarks lie on one line: the registration's rigid fit needs at "
                               f"least {MIN_LANDMARKS} not on one line")
    paper = paper_landmark_names()
    other = [n for n in names if n not in paper]
    out = []
    if other:
        hints = []
        for n in other:
            close = difflib.get_close_matches(n, paper, n=1, cutoff=0.6)
            hints.append(f"{n} (did you mean {close[0]}?)" if close and close[0] not in names else n)
        if len(other) == len(names):
            out.append(f"{path}: none of the {len(names)} names is one of the paper's 26 landmarks (docs/landmarks.md): "
                       f"{_listed(hints)}; the registration pairs this file with the other mesh's by name (by order "
                       "if no name matches), so that one must use the same names")
        elif not other_names:
            raise InputError(path, f"{len(other)} landmark name(s) not among the paper's 26 (docs/landmarks.md) beside "
                                   f"{len(names) - len(other)} that are: {_listed(hints)}. The registration pairs the "
                                   "model's and the donor's landmarks by name, and would pair this file with one of the "
                                   "paper's names by order only: rename them in MeshLab, or pass --other-names "
                                   "(other_names=True) if the other mesh's file uses the same names")
        else:
            out.append(f"{path}: {len(other)} name(s) not among the paper's 26 landmarks (docs/landmarks.md): "
                       f"{_listed(hints)}; the other mesh's landmark file must use the same names")
    used = [n for n in paper if n in names]
    if used and len(used) < len(paper):
        missing = [n for n in paper if n not in names]
        out.append(f"{path}: only {len(used)} of the paper's 26 landmarks; missing: {_listed(missing)}; the "
                   "registration pairs the model's and the donor's files by name, so the other mesh's file must list "
                   f"the same {len(names)}")
    return out


def write_pickpoints_template(path: str | os.PathLike, names=None) -> Path:
    """Write a MeshLab PickPoints template (``.pptpl``) of landmark names, atomically.

    In MeshLab's PickPoints dialog, *Load Template* lists the names; each right-click on the
    mesh then places the selected one.

    Parameters
    ----------
    path : path-like
    names : sequence of str, optional
        Default: :func:`paper_landmark_names`.

    Raises
    ------
    InputError
        Naming the file: an empty, non-unique or non-text list of names.
    """
    from xml.sax.saxutils import quoteattr

    from .atomic import write_text

    names = paper_landmark_names() if names is None else tuple(names)
    if not names or not all(isinstance(n, str) and n.strip() for n in names) or len(set(names)) != len(names):
        raise InputError(path, "template names must be a non-empty list of unique, non-empty strings")
    rows = "".join(f" <point name={quoteattr(n)}/>\n" for n in names)
    return write_text(path, f"<!DOCTYPE PickPointsTemplate>\n<PickPointsTemplate>\n{rows}</PickPointsTemplate>\n")


def import_pickpoints(pp_path: str | os.PathLike, V, *, n_vertices: int | None = None, mesh: str = "",
                      max_snap_mm: float = DEFAULT_MAX_SNAP_MM,
                      other_names: bool = False) -> tuple[Landmarks, np.ndarray]:
    """A PickPoints file as femtools landmarks: each point snapped to its nearest vertex of ``V``.

    Parameters
    ----------
    pp_path : path-like
        MeshLab PickPoints ``.pp`` file picked on the mesh whose vertices are ``V``.
    V : (n, 3) float, mm
        The mesh's vertices in the order the landmark file must index (the mesh
        ``femtools export-mesh`` wrote).
    n_vertices : int, optional
        Vertex count the landmarks are meant for (the model's or the donor's); ``V`` must have
        it. Recorded in the landmark file (default ``len(V)``).
    mesh : str
        What mesh the indices refer to (recorded); default: the ``.pp`` file's DataFileName.
    max_snap_mm : float
        Warn (:class:`PickPointsWarning`) for points farther than this from their vertex.
    other_names : bool
        Accept names other than the paper's 26 beside them (with a warning): the other mesh's
        landmark file uses the same names. Without it such a mix is refused (a misspelling).

    Returns
    -------
    landmarks : Landmarks
        Names in file order, the snapped ``vertices``, ``positions = V[vertices]``, groups of the
        paper's 26 names (others: ""); write it with :func:`femtools.landmarks.write_landmarks`.
    snap_mm : (k,) float64, mm
        Distance from each picked point to its vertex.

    Warns
    -----
    PickPointsWarning
        Inactive points skipped; snaps above ``max_snap_mm``; two landmarks on one vertex; names
        not among the paper's 26, or some of the 26 missing (:func:`check_landmark_names`).

    Raises
    ------
    InputError
        Naming the file (see :func:`read_pickpoints`; fewer than 3 landmarks, on one line, or
        the paper's names mixed with others without ``other_names``), or ``V`` when it is not
        ``(n, 3)`` finite or has another vertex count than ``n_vertices``.
    """
    from scipy.spatial import cKDTree

    from .mesh.validate import validate_vertices

    path = Path(pp_path)
    if not (math.isfinite(max_snap_mm) and max_snap_mm >= 0):
        raise OptionsError(f"max_snap_mm must be a finite number >= 0, got {max_snap_mm}")
    Va = validate_vertices(V, name=mesh or "V")
    if n_vertices is not None and len(Va) != int(n_vertices):
        raise InputError(mesh or "V", f"has {len(Va)} vertices, the landmarks are for {int(n_vertices)}")
    if len(Va) == 0:
        raise InputError(mesh or "V", "the mesh has no vertices")
    picked = read_pickpoints(path)
    if picked.skipped:
        warnings.warn(PickPointsWarning(f"{path}: skipped {len(picked.skipped)} inactive point(s): "
                                        f"{', '.join(picked.skipped)}"), stacklevel=2)
    snap, idx = cKDTree(Va).query(picked.points)
    idx = np.asarray(idx, dtype=np.int64)
    far = [f"{n} ({d:.2f} mm)" for n, d in zip(picked.names, snap) if d > max_snap_mm]
    if far:
        warnings.warn(PickPointsWarning(f"{path}: {len(far)} point(s) more than {max_snap_mm:g} mm from the nearest "
                                        f"vertex (picked on another mesh?): {', '.join(far)}"), stacklevel=2)
    vals, counts = np.unique(idx, return_counts=True)
    for v in vals[counts > 1]:
        shared = [n for n, i in zip(picked.names, idx) if i == v]
        warnings.warn(PickPointsWarning(f"{path}: {', '.join(shared)} snap to the same vertex {int(v)}"),
                      stacklevel=2)
    for w in check_landmark_names(path, picked.names, Va[idx], other_names=other_names):
        warnings.warn(PickPointsWarning(w), stacklevel=2)
    groups = _paper_groups()
    lm = Landmarks(names=picked.names, groups=tuple(groups.get(n, "") for n in picked.names), vertices=idx,
                   positions=Va[idx], mesh=mesh or picked.data_file or path.name, n_vertices=len(Va))
    return lm, np.asarray(snap, dtype=np.float64)

