"""The TUM RGB-D benchmark layout (Sturm et al. 2012): reader and writer.

Layout (as the benchmark's ``rgbd_dataset_freiburg*`` folders)::

    root/
      rgb.txt          "timestamp filename" per line (seconds; '#' comments), colour images
      depth.txt        the same for the depth images
      rgb/T.png        8-bit colour (PNG or JPEG)
      depth/T.png      16-bit single-channel PNG, depth at 5000 per metre (0.2 mm), 0 = missing
      camera.json      optional (or intrinsics.json): the colour camera, Open3D's
                       PinholeCameraIntrinsic JSON (femtools.rgbd.folder); not part of TUM
      landmarks.csv    optional (or .json): 2-D landmarks by frame number (below); not part of TUM

Colour and depth are associated by the nearest timestamp as the benchmark's ``associate.py``
does (:func:`associate`). Frames are numbered by the colour image's position in ``rgb.txt``
sorted by time (0-based); a colour image with no depth within the tolerance is a gap of the
sequence. A frame keeps its colour image's timestamp. Depth is taken as registered to colour
(the benchmark's ROS default). The benchmark's published fr1/fr2/fr3 calibrations are not in
its folders: without a camera file or a camera given, the ROS default (fx = fy = 525,
cx = 319.5, cy = 239.5 at 640x480, scaled to another image size of the same aspect) is used,
with a warning.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import InputError
from ..geometry.camera import Camera
from .frame import Frame, FrameSequence

__all__ = ["read_tum", "write_tum", "associate", "read_tum_list", "TUM_DEPTH_PER_MM", "TUM_MARKERS",
           "TUM_CAMERA_FILES", "is_tum_folder"]

#: depth PNG units per millimetre (the benchmark's 5000 per metre)
TUM_DEPTH_PER_MM = 5.0
#: the files that make a folder a TUM RGB-D sequence
TUM_MARKERS = ("rgb.txt", "depth.txt")
#: camera files looked for beside the lists, first found wins
TUM_CAMERA_FILES = ("camera.json", "intrinsics.json")


def is_tum_folder(path: str | os.PathLike) -> bool:
    """True when ``path`` is a folder holding ``rgb.txt`` and ``depth.txt``."""
    p = Path(path)
    return all((p / name).is_file() for name in TUM_MARKERS)


def read_tum_list(path: str | os.PathLike) -> list[tuple[float, str]]:
    """``[(timestamp s, file name), ...]`` of ``rgb.txt`` or ``depth.txt``, in file order.

    Lines starting with ``#`` and blank lines are skipped; commas and tabs separate like spaces
    (as ``associate.py`` reads them).

    Raises
    ------
    InputError
        Naming the file: unreadable, a line that is not ``timestamp filename`` (with its line
        number), a timestamp listed twice, no entries.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not a readable TUM list ({exc})") from None
    out: list[tuple[float, str]] = []
    seen: dict[float, int] = {}
    for k, line in enumerate(text.split("\n"), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.replace(",", " ").replace("\t", " ").split()
        try:
            t = float(parts[0])
        except ValueError:
            t = float("nan")
        if len(parts) != 2 or not np.isfinite(t):
            raise InputError(path, f"line {k}: expected 'timestamp filename', got {line.strip()!r}")
        if t in seen:
            raise InputError(path, f"line {k}: timestamp {parts[0]} is listed twice (also line {seen[t]})")
        seen[t] = k
        out.append((t, parts[1]))
    if not out:
        raise InputError(path, "lists no images ('timestamp filename' lines)")
    return out


def associate(first, second, max_difference: float = 0.02, offset: float = 0.0) -> list[tuple[int, int]]:
    """Pair two timestamp lists as TUM's ``associate.py`` does.

    Every pair with ``|a - (b + offset)| < max_difference`` is a candidate; candidates are taken
    in increasing ``(difference, a, b)`` order (the tuple sort of ``associate.py``, which settles
    ties by the smaller timestamps), each timestamp used at most once. ``associate.py`` forms
    all n*m pairs; here each ``a`` only looks at the ``b`` in its window (sorted search), which
    yields the same candidates.

    Parameters
    ----------
    first, second : (n,) and (m,) float, seconds
        Distinct timestamps, in any order.
    max_difference : float, seconds
        Pairs this far apart or further are never made (strict, as ``associate.py``).
    offset : float, seconds
        Added to ``second`` (a sensor delay).

    Returns
    -------
    list of (i, j)
        Indices into ``first`` and ``second``, sorted by ``first``'s timestamp.
    """
    a = np.asarray(first, dtype=np.float64).reshape(-1)
    b = np.asarray(second, dtype=np.float64).reshape(-1)
    order = np.argsort(b, kind="stable")
    bs = b[order] + offset
    # a slightly wider window than the test below, so rounding never drops a candidate
    pad = max_difference + 1e-9 * max(1.0, float(np.abs(bs).max(initial=0.0)))
    lo = np.searchsorted(bs, a - pad, side="left")
    hi = np.searchsorted(bs, a + pad, side="right")
    cand = []
    for i in range(len(a)):
        for jj in range(lo[i], hi[i]):
            j = int(order[jj])
            d = abs(a[i] - (b[j] + offset))
            if d < max_difference:
                cand.append((d, a[i], b[j], i, j))
    cand.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, _, _, i, j in cand:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    pairs.sort(key=lambda ij: a[ij[0]])
    return pairs


def _span(ts) -> str:
    return f"{min(ts):.6f}..{max(ts):.6f} s"


def _nearest_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Smallest |a_i - b_j| (s), for the message of lists that do not pair."""
    bs = np.sort(b)
    k = np.searchsorted(bs, a)
    left, right = bs[np.clip(k - 1, 0, len(bs) - 1)], bs[np.clip(k, 0, len(bs) - 1)]
    return float(np.min(np.minimum(np.abs(a - left), np.abs(a - right))))


def _camera(root: Path, camera: Camera | None, first_color: Path) -> Camera:
    from .images import image_size

    w, h = image_size(first_color)
    if camera is not None:
        source = "the camera given"
    else:
        found = [root / n for n in TUM_CAMERA_FILES if (root / n).is_file()]
        if found:
            camera, source = Camera.read(found[0]), found[0].name
        else:
            default = Camera.kinect_v1()
            if w * default.height != h * default.width:
                raise InputError(first_color, f"colour images are {w}x{h}, not the 4:3 of TUM's ROS default camera "
                                              f"(640x480): put a camera.json beside rgb.txt or give the intrinsics")
            camera = default if w == default.width else default.scaled(w / default.width)
            warnings.warn(f"{root}: no camera.json or intrinsics.json; using TUM's ROS default camera (fx = fy = "
                          f"525, cx = 319.5, cy = 239.5 at 640x480{'' if w == 640 else f', scaled to {w}x{h}'}), "
                          "not the fr1/fr2/fr3 calibration", stacklevel=3)
            return camera
    if (w, h) != (camera.width, camera.height):
        raise InputError(first_color, f"colour image is {w}x{h} but {source} says {camera.width}x{camera.height}")
    return camera


def read_tum(path: str | os.PathLike, *, max_difference: float = 0.02, camera: Camera | None = None) -> FrameSequence:
    """Open a TUM RGB-D folder as a lazy :class:`~femtools.rgbd.frame.FrameSequence` (module docstring).

    Parameters
    ----------
    path : path-like
        The folder holding ``rgb.txt`` and ``depth.txt``.
    max_difference : float, seconds
        Largest colour-depth timestamp difference of a pair (``associate.py``'s default 0.02).
    camera : Camera, optional
        The colour (= depth) camera; default ``camera.json`` / ``intrinsics.json`` in the folder,
        else the ROS default with a warning.

    Returns
    -------
    FrameSequence
        Frames numbered by their colour image's position in time order; depth in mm (NaN missing),
        registered to colour; timestamps of the colour images.

    Raises
    ------
    InputError
        Naming the file: a malformed list line, a listed image that is missing, no colour image
        with a depth within ``max_difference`` (with both lists' time ranges), a camera file that
        disagrees with the images; on access, a bad image.
    """
    from .images import read_color, read_depth_png

    root = Path(path)
    if not is_tum_folder(root):
        raise InputError(root, "is not a TUM RGB-D folder: rgb.txt and depth.txt expected")
    if not max_difference > 0:
        raise InputError(root, f"max_difference must be > 0 s, got {max_difference}")
    rgb = sorted(read_tum_list(root / "rgb.txt"))
    depth = read_tum_list(root / "depth.txt")
    ta, tb = np.array([t for t, _ in rgb]), np.array([t for t, _ in depth])
    pairs = associate(ta, tb, max_difference)
    if not pairs:
        raise InputError(root / "rgb.txt", f"no colour timestamp pairs with a depth timestamp of depth.txt within "
                                           f"{max_difference:g} s: colour {_span(ta)}, depth {_span(tb)}, nearest "
                                           f"{_nearest_gap(ta, tb):.6g} s apart")
    files: dict[int, tuple[Path, Path]] = {}
    for i, j in pairs:
        cpath, dpath = root / rgb[i][1], root / depth[j][1]
        for p, lst in ((cpath, "rgb.txt"), (dpath, "depth.txt")):
            if not p.is_file():
                raise InputError(p, f"listed in {lst} but missing")
        files[i] = (cpath, dpath)
    if len(pairs) < len(rgb):
        warnings.warn(f"{root}: {len(rgb) - len(pairs)} of {len(rgb)} colour images have no depth within "
                      f"{max_difference:g} s; they are gaps of the sequence", stacklevel=2)
    numbers = sorted(files)
    cam = _camera(root, camera, files[numbers[0]][0])

    def load(n: int) -> Frame:
        cpath, dpath = files[n]
        rgb_img = read_color(cpath)
        d = read_depth_png(dpath) / TUM_DEPTH_PER_MM
        if d.shape != rgb_img.shape[:2]:
            raise InputError(dpath, f"depth is {d.shape[1]}x{d.shape[0]} but its colour image {cpath.name} is "
                                    f"{rgb_img.shape[1]}x{rgb_img.shape[0]} (TUM depth is registered to colour)")
        try:
            return Frame(rgb=rgb_img, depth=d, color_camera=cam, depth_camera=cam, index=n,
                         timestamp=rgb[n][0], source=str(dpath), max_missing_landmarks=1.0)
        except InputError as exc:
            raise InputError(cpath if exc.problem.startswith("rgb") else dpath, exc.problem) from None

    return FrameSequence(numbers, load, source=root)


def _list_text(what: str, rows: list[tuple[float, str]]) -> str:
    head = f"# {what}\n# file: written by femtools\n# timestamp filename\n"
    return head + "".join(f"{t:.6f} {name}\n" for t, name in rows)


def write_tum(root: str | os.PathLike, frames: Iterable[Frame], *, fps: float = 30.0,
              color_format: str = "png") -> Path:
    """Write frames in the TUM RGB-D layout, atomically (all or nothing).

    Depth not in the colour camera is registered to it first
    (:func:`~femtools.rgbd.frame.register_depth_to_color`), as TUM's depth is. The colour camera
    goes to ``camera.json``; landmarks, when the frames carry them, to ``landmarks.csv`` by the
    number :func:`read_tum` gives each frame (its position in time order).

    Parameters
    ----------
    root : path-like
        Output folder; an existing one is replaced only if femtools wrote it as a TUM folder, or
        it is empty.
    frames : iterable of Frame
        One camera set-up, timestamps strictly increasing (a frame without one is given
        ``index / fps``); depth up to 13107 mm (the 16-bit range at 5000 per metre).
    fps : float
        Frames per second for the frames without a timestamp.
    color_format : {"png", "jpg"}

    Returns
    -------
    Path
        ``root``.
    """
    from ..atomic import HIDDEN_RECORD, atomic_directory, check_replaceable, write_text
    from .frame import register_depth_to_color
    from .images import write_color, write_depth_png
    from .landmarks2d import LandmarkTrack, write_landmarks2d

    if color_format not in ("png", "jpg"):
        raise InputError(root, f"color_format must be png or jpg, got {color_format!r}")
    root = check_replaceable(root, "rgb.txt", "TUM RGB-D folder", kind="tum", record=HIDDEN_RECORD)
    rows, first, marks = [], None, ([], [], None)
    with atomic_directory(root, kind="tum", what="TUM RGB-D folder", record=HIDDEN_RECORD) as tmp:
        (tmp / "rgb").mkdir()
        (tmp / "depth").mkdir()
        for fr in frames:
            fr = register_depth_to_color(fr)
            t = fr.timestamp if fr.timestamp is not None else fr.index / fps
            if first is None:
                first = fr
                fr.color_camera.write(tmp / "camera.json")
            elif fr.color_camera != first.color_camera:
                raise InputError(fr.source, f"frame {fr.index}: camera differs from frame {first.index}'s; one "
                                            "TUM folder holds one camera")
            if rows and not t > rows[-1][0] or rows and f"{t:.6f}" == f"{rows[-1][0]:.6f}":
                raise InputError(fr.source, f"frame {fr.index}: timestamp {t:.6f} s does not follow the previous "
                                            f"frame's {rows[-1][0]:.6f} s (a TUM list is in time order)")
            name = f"{t:.6f}"
            far = float(np.nanmax(fr.depth, initial=0.0))
            if far * TUM_DEPTH_PER_MM > 65535:
                raise InputError(fr.source, f"frame {fr.index}: depth up to {far:.0f} mm; TUM's 16-bit PNG at 5000 per "
                                            f"metre holds at most {65535 / TUM_DEPTH_PER_MM:.0f} mm")
            write_color(tmp / "rgb" / f"{name}.{color_format}", fr.rgb)
            write_depth_png(tmp / "depth" / f"{name}.png", fr.depth * TUM_DEPTH_PER_MM)
            if fr.landmarks is not None:
                if marks[2] is not None and fr.landmark_scheme != marks[2]:
                    raise InputError(fr.source, f"frame {fr.index}: landmark scheme {fr.landmark_scheme} differs "
                                                f"from {marks[2]}")
                marks = (marks[0] + [len(rows)], marks[1] + [fr.landmarks], fr.landmark_scheme)
            rows.append((t, name))
        if first is None:
            raise InputError(root, "no frames to write")
        write_text(tmp / "rgb.txt", _list_text("color images", [(t, f"rgb/{n}.{color_format}") for t, n in rows]))
        write_text(tmp / "depth.txt", _list_text("depth maps", [(t, f"depth/{n}.png") for t, n in rows]))
        if marks[0]:
            write_landmarks2d(tmp / "landmarks.csv", LandmarkTrack(frames=np.array(marks[0]),
                                                                   points=np.stack(marks[1]), scheme=marks[2],
                                                                   source=str(root)))
    return root
