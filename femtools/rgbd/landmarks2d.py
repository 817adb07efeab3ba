"""2-D facial landmarks of images: schemes, validation, and three file formats.

Schemes (:data:`SCHEMES`, name -> point count):

``ibug68``
    The 68-point iBUG / 300-W markup (jaw 1-17, brows 18-27, nose 28-36, eyes 37-48, mouth
    49-68, 1-based as in the 300-W documentation); what dlib's predictor gives.
``inner49_contour17``
    The paper's fitting scheme (section II-C): the 49 inner landmarks in the order of
    :data:`femtools.semantics.INNER49` (iBUG 18-60, 62-64, 66-68), then the 17 face-contour
    points in the order of :data:`femtools.semantics.CONTOUR_IBUG` (iBUG jaw 1-17), 66 points.
    :func:`ibug68_to_inner49_contour17` converts.
``facewarehouse74``
    The 74 points of FaceWarehouse ``TrainingPose/*.land`` files.

Pixel convention: OpenCV's, the centre of pixel (0, 0) at (0, 0). A missing point is a row of
NaN (both coordinates). At most ``max_missing`` (default :data:`MAX_MISSING_FRACTION`) of a
frame's points may be missing; beyond that the frame is refused, since fitting on a few
points is worse than not fitting that frame.

File formats:

iBUG ``.pts`` (one image)::

    version: 1
    n_points:  68
    {
    x y
    ...
    }

    Coordinates are **1-based** as in 300-W (the centre of the top-left pixel is (1, 1)):
    :func:`read_pts` subtracts 1 and :func:`write_pts` adds 1. A missing point is written as
    ``nan nan`` (not part of the iBUG format; tools other than femtools may not read it).

CSV (a sequence)::

    # scheme: ibug68                 optional comment line naming the scheme
    # contour: silhouette          optional: which kind of jaw points (below)
    # detector: dlib 20.0.1 ...      other comment lines (key: value), e.g. who made the points
    frame,x0,y0,x1,y1,...            header, k points
    12,301.5,220.25,...              one row per frame number; empty cell or nan = missing

    0-based pixels (femtools' convention). Without the comment the scheme is inferred from the
    point count.

femtools JSON (a sequence)::

    {"schema": "femtools.landmarks2d", "version": 1, "scheme": "ibug68", "units": "px",
     "pixel_origin": "centre of pixel (0,0) at (0,0)",
     "contour": "silhouette", "frames": [{"frame": 12, "points": [[x, y], null, ...]}, ...]}

    0-based pixels; ``null`` = missing point; ``"contour"`` optional.

The kind of the 17 jaw-contour points (:data:`CONTOUR_KINDS`, the CSV's ``# contour:`` line, the
JSON's ``"contour"`` key, :attr:`LandmarkTrack.contour`):

``silhouette``
    Each point lies on the face's visible outline, which moves over the surface as the head turns:
    what 2-D detectors give (dlib, FAN, the 300-W markup). ``femtools landmarks detect`` and the
    fit's detected ``landmarks.csv`` say so.
``fixed``
    Each point is one fixed vertex projected, whatever the pose: 3-D-annotated landmarks
    (ICT-FaceKit's and BFM's landmark vertex lists, 300W-LP / AFLW2000-3D style data).

A file without the field (and every ``.pts``, which has no header) says nothing: ``contour`` is
None, and the fit's ``contour_mode=auto`` takes it as silhouette (docs/landmarks.md).
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..arrays import readonly_copy
from ..errors import InputError

__all__ = [
    "SCHEMES", "MAX_MISSING_FRACTION", "JSON_SCHEMA", "JSON_VERSION", "LandmarkTrack", "scheme_for_count",
    "validate_landmarks", "ibug68_to_inner49_contour17", "read_pts", "write_pts", "read_landmarks_csv",
    "write_landmarks_csv", "read_landmarks_json", "write_landmarks_json", "read_landmarks2d", "write_landmarks2d",
    "PTS_FRAME_NAME", "pts_frame_number", "single_image_problem", "CONTOUR_KINDS", "check_contour_kind",
]

SCHEMES: dict[str, int] = {"ibug68": 68, "inner49_contour17": 66, "facewarehouse74": 74}
#: Largest fraction of a frame's landmarks that may be missing (NaN).
MAX_MISSING_FRACTION = 0.25
#: The kinds of jaw-contour points a landmark file may declare (module docstring).
CONTOUR_KINDS = ("silhouette", "fixed")
JSON_SCHEMA = "femtools.landmarks2d"
JSON_VERSION = 1
#: The names a per-frame ``.pts`` file is matched to its frame by (docs/tracking.md): the colour
#: image's stem, ``000012.pts`` (frame folder) or ``frame_00012_rgb.pts`` / ``frame_00012.pts``
#: (Biwi). Any other name carries no frame number: ``subject02.pts`` is not frame 2.
PTS_FRAME_NAME = re.compile(r"^(?:(\d+)|frame_(\d+)(?:_rgb)?)\.pts$", re.IGNORECASE)


def check_contour_kind(kind, *, source: str | os.PathLike = "landmarks") -> str | None:
    """``kind`` if it is one of :data:`CONTOUR_KINDS` or None; InputError naming ``source`` otherwise."""
    if kind is None or kind in CONTOUR_KINDS:
        return kind
    raise InputError(source, f"contour must be {' or '.join(CONTOUR_KINDS)}, got {kind!r}")


def scheme_for_count(n: int, *, source: str | os.PathLike = "landmarks") -> str:
    """The scheme with ``n`` points; InputError if none has that count."""
    for name, count in SCHEMES.items():
        if count == n:
            return name
    raise InputError(source, f"{n} landmarks match no known scheme "
                             f"({', '.join(f'{k}: {v}' for k, v in SCHEMES.items())})")


def validate_landmarks(points, scheme: str | None, *, source: str | os.PathLike = "landmarks",
                       max_missing: float = MAX_MISSING_FRACTION) -> tuple[np.ndarray, str]:
    """Check one frame's landmarks against their scheme and the missing-point policy.

    Parameters
    ----------
    points : (k, 2) array-like, px
        NaN rows are missing points.
    scheme : str or None
        One of :data:`SCHEMES`; None infers it from ``k``.
    source : str or PathLike
        Named in error messages (the file the landmarks came from).
    max_missing : float
        Largest allowed fraction of missing points.

    Returns
    -------
    points : (k, 2) float64, read-only
    scheme : str

    Raises
    ------
    InputError
        Wrong shape, a count that does not match the scheme, an unknown scheme, infinite
        values, a point with one coordinate missing, or too many missing points.
    """
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 2:
        raise InputError(source, f"landmarks must be (k, 2), got shape {P.shape}")
    if scheme is None:
        scheme = scheme_for_count(P.shape[0], source=source)
    elif scheme not in SCHEMES:
        raise InputError(source, f"unknown landmark scheme {scheme!r}; known: {', '.join(SCHEMES)}")
    if P.shape[0] != SCHEMES[scheme]:
        raise InputError(source, f"{P.shape[0]} landmarks but scheme {scheme} has {SCHEMES[scheme]}")
    if np.isinf(P).any():
        raise InputError(source, "landmarks contain infinite coordinates")
    nan = np.isnan(P)
    half = nan[:, 0] != nan[:, 1]
    if half.any():
        raise InputError(source, f"landmark {int(np.flatnonzero(half)[0])} has one coordinate missing")
    n_missing = int(nan[:, 0].sum())
    if n_missing > max_missing * P.shape[0]:
        raise InputError(source, f"{n_missing} of {P.shape[0]} landmarks missing (NaN); at most "
                                 f"{math.floor(max_missing * P.shape[0])} ({max_missing:.0%}) allowed")
    return readonly_copy(P), scheme


def ibug68_to_inner49_contour17(points) -> np.ndarray:
    """(68, 2) iBUG points -> (66, 2) in the ``inner49_contour17`` order (49 inner, 17 contour)."""
    from ..semantics.schema import CONTOUR_IBUG, INNER49

    P = np.asarray(points, dtype=np.float64)
    if P.shape[-2:] != (68, 2):
        raise InputError("landmarks", f"expected (68, 2) iBUG points, got {P.shape}")
    order = [i - 1 for _, _, i in INNER49] + [i - 1 for i in CONTOUR_IBUG]
    return P[..., order, :]


@dataclass(frozen=True, eq=False)
class LandmarkTrack:
    """Landmarks of a sequence: one ``(k, 2)`` set per listed frame number.

    Attributes
    ----------
    frames : (N,) int64
        Frame numbers (unique, in file order).
    points : (N, k, 2) float64, px
        NaN for missing points; 0-based OpenCV pixels.
    scheme : str
    source : str
        The file they were read from (for messages).
    single : bool
        One image's landmarks, not tied to a frame number (a ``.pts`` file): :meth:`for_frame`
        gives them for any frame, and a sequence reader refuses them for more than one frame.
    contour : {"silhouette", "fixed"} or None
        The kind of the jaw-contour points, as the file declares it (module docstring); None
        when it does not.
    """

    frames: np.ndarray
    points: np.ndarray
    scheme: str
    source: str = "landmarks"
    single: bool = False
    contour: str | None = None

    def __post_init__(self):
        f = readonly_copy(np.asarray(self.frames).reshape(-1), dtype=np.int64)
        P = np.asarray(self.points, dtype=np.float64)
        if P.ndim != 3 or P.shape[0] != f.shape[0]:
            raise InputError(self.source, f"points must be (N, k, 2) for N = {f.shape[0]} frames, got {P.shape}")
        if len(np.unique(f)) != len(f):
            dup = int(f[np.flatnonzero(np.diff(np.sort(f)) == 0)[0]])
            raise InputError(self.source, f"frame {dup} has landmarks twice")
        if self.single and f.shape[0] != 1:
            raise InputError(self.source, f"a single image's landmarks hold one frame, got {f.shape[0]}")
        check_contour_kind(self.contour, source=self.source)
        object.__setattr__(self, "frames", f)
        object.__setattr__(self, "points", readonly_copy(P))

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def for_frame(self, number: int) -> np.ndarray | None:
        """The ``(k, 2)`` landmarks of frame ``number``, or None when the file has none for it
        (a :attr:`single` image's landmarks are every frame's)."""
        if self.single:
            return self.points[0]
        hit = np.flatnonzero(self.frames == int(number))
        return self.points[hit[0]] if hit.size else None


def single_image_problem(sequence: str | os.PathLike, n_frames: int) -> str:
    """The message refusing one image's landmarks (a ``.pts`` file) for a sequence of ``n_frames``."""
    return (f"holds the landmarks of one image (a .pts file), but {sequence} has {n_frames} frames: give a .csv "
            "or .json landmark file with a row per frame, or one .pts per frame named by its frame number "
            "(000012.pts, frame_00012.pts)")


def _track(frames, points, scheme, source, max_missing, contour=None) -> LandmarkTrack:
    checked = []
    for f, P in zip(frames, points):
        Pv, scheme = validate_landmarks(P, scheme, source=f"{source} (frame {f})" if len(frames) > 1 else source,
                                        max_missing=max_missing)
        checked.append(Pv)
    if not checked:
        raise InputError(source, "no landmarks in the file")
    return LandmarkTrack(frames=np.asarray(frames, dtype=np.int64), points=np.stack(checked), scheme=scheme,
                         source=str(source), contour=check_contour_kind(contour, source=source))


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, "landmark file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot be read as text ({exc})") from None


def pts_frame_number(path: str | os.PathLike) -> int | None:
    """The frame number of a per-frame ``.pts`` file's name (:data:`PTS_FRAME_NAME`), or None."""
    m = PTS_FRAME_NAME.match(Path(path).name)
    return None if m is None else int(m.group(1) or m.group(2))


# ----------------------------------------------------------------------------- .pts
def read_pts(path: str | os.PathLike, *, scheme: str | None = "ibug68",
             max_missing: float = MAX_MISSING_FRACTION) -> np.ndarray:
    """Read an iBUG ``.pts`` file; returns (k, 2) float64 0-based px (1 subtracted on read).

    Raises
    ------
    InputError
        Naming the file: no ``n_points``/braces, a malformed line, a count that disagrees
        with ``n_points`` or with ``scheme``, too many missing points.
    """
    path = Path(path)
    lines = [ln.strip() for ln in _read_text(path).splitlines()]
    lines = [ln for ln in lines if ln]
    header = {}
    i = 0
    while i < len(lines) and lines[i] != "{":
        key, sep, value = lines[i].partition(":")
        if not sep:
            raise InputError(path, f"not a .pts file: expected 'key: value' or '{{', got {lines[i]!r}")
        header[key.strip().lower()] = value.strip()
        i += 1
    if i == len(lines):
        raise InputError(path, "not a .pts file: no '{' opening the point list")
    try:
        n = int(header["n_points"])
    except (KeyError, ValueError):
        raise InputError(path, "not a .pts file: no integer n_points") from None
    try:
        end = lines.index("}", i + 1)
    except ValueError:
        raise InputError(path, "truncated .pts file: no '}' closing the point list") from None
    rows = lines[i + 1 : end]
    if len(rows) != n:
        raise InputError(path, f"n_points is {n} but the file lists {len(rows)} points")
    pts = np.empty((n, 2))
    for k, row in enumerate(rows):
        parts = row.split()
        try:
            if len(parts) != 2:
                raise ValueError
            pts[k] = [float(parts[0]), float(parts[1])]
        except ValueError:
            raise InputError(path, f"point {k + 1}: expected 'x y', got {row!r}") from None
    P, _ = validate_landmarks(pts - 1.0, scheme, source=path, max_missing=max_missing)
    return P


def write_pts(path: str | os.PathLike, points) -> Path:
    """Write (k, 2) 0-based px landmarks as an iBUG ``.pts`` (1 added: 1-based), atomically."""
    from ..atomic import write_text

    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 2:
        raise InputError(path, f"landmarks must be (k, 2), got shape {P.shape}")
    rows = ["nan nan" if np.isnan(p).any() else f"{p[0] + 1.0:.6f} {p[1] + 1.0:.6f}" for p in P]
    return write_text(path, "version: 1\nn_points:  %d\n{\n%s\n}\n" % (len(P), "\n".join(rows)))


# ----------------------------------------------------------------------------- CSV
def read_landmarks_csv(path: str | os.PathLike, *, scheme: str | None = None,
                       max_missing: float = MAX_MISSING_FRACTION) -> LandmarkTrack:
    """Read the ``frame,x0,y0,...`` CSV (0-based px); ``scheme`` overrides the comment line."""
    path = Path(path)
    text = _read_text(path)
    lines = text.splitlines()
    file_scheme = contour = None
    while lines and lines[0].lstrip().startswith("#"):
        m = re.match(r"#\s*(scheme|contour)\s*:\s*(\S+)", lines[0].strip())
        if m and m.group(1) == "scheme":
            file_scheme = m.group(2)
        elif m:
            contour = check_contour_kind(m.group(2), source=path)
        lines = lines[1:]
    if scheme is not None and file_scheme is not None and scheme != file_scheme:
        raise InputError(path, f"file says scheme {file_scheme} but {scheme} was asked for")
    scheme = scheme or file_scheme
    rows = [r for r in csv.reader(io.StringIO("\n".join(lines))) if r]
    if not rows:
        raise InputError(path, "empty landmark CSV (no header)")
    head = [h.strip() for h in rows[0]]
    if not head or head[0] != "frame" or (len(head) - 1) % 2:
        raise InputError(path, "header must be 'frame,x0,y0,x1,y1,...'")
    k = (len(head) - 1) // 2
    want = ["frame"] + [f"{c}{i}" for i in range(k) for c in "xy"]
    if head != want:
        bad = next(i for i, (a, b) in enumerate(zip(head, want)) if a != b)
        raise InputError(path, f"header column {bad + 1} is {head[bad]!r}, expected {want[bad]!r}")
    frames, points = [], []
    for line_no, row in enumerate(rows[1:], start=2):
        if len(row) != len(head):
            raise InputError(path, f"row {line_no}: {len(row)} columns, the header has {len(head)}")
        try:
            frames.append(int(row[0]))
            vals = [float(c) if c.strip() else math.nan for c in row[1:]]
        except ValueError:
            raise InputError(path, f"row {line_no}: not numbers ({','.join(row)[:60]})") from None
        points.append(np.array(vals).reshape(k, 2))
    return _track(frames, points, scheme, path, max_missing, contour)


def write_landmarks_csv(path: str | os.PathLike, track: LandmarkTrack, *, comments: dict | None = None) -> Path:
    """Write ``track`` in the CSV format above (with the scheme comment, and the contour comment
    when ``track.contour`` or ``comments["contour"]`` names the kind), atomically; the other
    ``comments`` (key -> text, one line each) become ``# key: text`` lines after them, which
    readers skip."""
    from ..atomic import write_text

    k = track.points.shape[1]
    contour = track.contour or check_contour_kind((comments or {}).get("contour"), source=path)
    notes = [f"# {key}: {' '.join(str(v).split())}" for key, v in (comments or {}).items()
             if key not in ("scheme", "contour")]
    head = [f"# scheme: {track.scheme}"] + ([f"# contour: {contour}"] if contour else [])
    out = [*head, *notes, ",".join(["frame"] + [f"{c}{i}" for i in range(k) for c in "xy"])]
    for f, P in zip(track.frames, track.points):
        out.append(",".join([str(int(f))] + ["" if math.isnan(v) else repr(float(v)) for v in P.reshape(-1)]))
    return write_text(path, "\n".join(out) + "\n")


# ----------------------------------------------------------------------------- JSON
def read_landmarks_json(path: str | os.PathLike, *, scheme: str | None = None,
                        max_missing: float = MAX_MISSING_FRACTION) -> LandmarkTrack:
    """Read the femtools ``femtools.landmarks2d`` JSON (0-based px)."""
    from ..atomic import read_json

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "landmark file not found")
    doc = read_json(path)
    if not isinstance(doc, dict) or doc.get("schema") != JSON_SCHEMA:
        raise InputError(path, f'not a 2-D landmark file: "schema" must be "{JSON_SCHEMA}"')
    if doc.get("version") != JSON_VERSION:
        raise InputError(path, f"unsupported version {doc.get('version')!r}; this femtools reads {JSON_VERSION}")
    if doc.get("units", "px") != "px":
        raise InputError(path, f'units must be "px", got {doc.get("units")!r}')
    file_scheme = doc.get("scheme")
    if scheme is not None and file_scheme is not None and scheme != file_scheme:
        raise InputError(path, f"file says scheme {file_scheme} but {scheme} was asked for")
    items = doc.get("frames")
    if not isinstance(items, list):
        raise InputError(path, '"frames" must be a list')
    frames, points = [], []
    for i, it in enumerate(items):
        if not isinstance(it, dict) or not isinstance(it.get("frame"), int) or not isinstance(it.get("points"), list):
            raise InputError(path, f"frames[{i}] must be {{\"frame\": int, \"points\": [[x, y] or null, ...]}}")
        pts = []
        for j, p in enumerate(it["points"]):
            if p is None:
                pts.append((math.nan, math.nan))
            elif (isinstance(p, list) and len(p) == 2
                  and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in p)):
                pts.append((float(p[0]), float(p[1])))
            else:
                raise InputError(path, f"frame {it['frame']} point {j}: expected [x, y] or null")
        frames.append(it["frame"])
        points.append(np.array(pts, dtype=np.float64).reshape(-1, 2))
    return _track(frames, points, scheme or file_scheme, path, max_missing, doc.get("contour"))


def write_landmarks_json(path: str | os.PathLike, track: LandmarkTrack) -> Path:
    """Write ``track`` as femtools JSON, atomically."""
    from ..atomic import write_json

    frames = [{"frame": int(f), "points": [None if np.isnan(p).any() else [float(p[0]), float(p[1])] for p in P]}
              for f, P in zip(track.frames, track.points)]
    doc = {"schema": JSON_SCHEMA, "version": JSON_VERSION, "scheme": track.scheme, "units": "px",
           "pixel_origin": "centre of pixel (0,0) at (0,0)"}
    if track.contour is not None:
        doc["contour"] = track.contour
    return write_json(path, {**doc, "frames": frames})


# ----------------------------------------------------------------------------- by suffix
def read_landmarks2d(path: str | os.PathLike, *, scheme: str | None = None,
                     max_missing: float = MAX_MISSING_FRACTION) -> LandmarkTrack:
    """Read any of the three formats by suffix (``.pts``, ``.csv``, ``.json``).

    A ``.pts`` file holds one image's landmarks and no frame number: the track is
    :attr:`~LandmarkTrack.single` (the frame being fitted takes them, whatever the file's name).
    Its ``frames`` holds the number of a per-frame name (:func:`pts_frame_number`), else 0, for
    information only.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".pts":
        P = read_pts(path, scheme=scheme or "ibug68", max_missing=max_missing)
        return LandmarkTrack(frames=np.array([pts_frame_number(path) or 0]), points=P[None],
                             scheme=scheme or "ibug68", source=str(path), single=True)
    if suffix == ".csv":
        return read_landmarks_csv(path, scheme=scheme, max_missing=max_missing)
    if suffix == ".json":
        return read_landmarks_json(path, scheme=scheme, max_missing=max_missing)
    raise InputError(path, f"unknown landmark file type {suffix or '(none)'}; expected .pts, .csv or .json")


def write_landmarks2d(path: str | os.PathLike, track: LandmarkTrack) -> Path:
    """Write ``track`` by suffix: ``.csv`` or ``.json`` (``.pts`` for a single frame)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        return write_landmarks_csv(path, track)
    if suffix == ".json":
        return write_landmarks_json(path, track)
    if suffix == ".pts":
        if len(track) != 1:
            raise InputError(path, f"a .pts file holds one frame, the track has {len(track)}")
        return write_pts(path, track.points[0])
    raise InputError(path, f"unknown landmark file type {suffix or '(none)'}; expected .csv, .json or .pts")
