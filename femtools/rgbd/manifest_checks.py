"""``femtools datasets check`` for the RGB-D datasets: Biwi and FaceWarehouse TrainingPose.

The checkers have the signature of those in :mod:`femtools.datasets.manifest`,
``check(path, manifest, checks)``, where ``checks`` is a :class:`~femtools.datasets.manifest.Checks`
(``add(check, ok, detail)``, ``count(check, got, release)``, a ``strict`` flag and
``progress(done, total, label)``); they read headers, file sizes and run lengths, and decode one
frame per sequence. A Biwi depth ``.bin`` is run-length coded, so a file cut short or corrupted in
any frame is found only by walking its run headers (:func:`scan_depth_bin`: no pixel is decoded,
a fraction of a decode's time; BENCHMARKS.md, "checks"), which every frame gets. :data:`CHECKERS`
maps manifest names to the checkers and :func:`detect` tells whether a folder is one of these
datasets; :mod:`femtools.datasets_check` runs them.
"""

from __future__ import annotations

import os
import re
import struct
from pathlib import Path

from ..errors import FemtoolsError

__all__ = ["CHECKERS", "detect", "check_biwi", "check_facewarehouse_trainingpose", "scan_depth_bin"]

_RUN = struct.Struct("<ii")
_BIWI_FILE = re.compile(r"^frame_(\d+)_(rgb\.png|rgb\.jpe?g|depth\.bin)$", re.IGNORECASE)


def _problems(c, check: str, problems: list[str], ok_detail: str) -> None:
    detail = "; ".join(problems[:3]) + (f" ... ({len(problems)} problems)" if len(problems) > 3 else "")
    c.add(check, not problems, detail or ok_detail)


def scan_depth_bin(path: Path, size: tuple[int, int]) -> str | None:
    """Walk the run headers of a Biwi ``frame_NNNNN_depth.bin`` without decoding it.

    The format (:mod:`femtools.rgbd.biwi`): ``int32 width, height``, then pairs ``int32 n_empty,
    n_full`` each followed by ``n_full`` int16 depths, until ``width * height`` pixels are filled.

    Parameters
    ----------
    path : Path
    size : (width, height)
        The sequence's frame size (its first frame's header).

    Returns
    -------
    str or None
        The problem, naming the file (``"...: truncated depth file: 12000 of 19200 pixels ..."``), or
        None when the header has ``size`` and the runs fill the image and end exactly at the end of
        the file. The depth values themselves are not read (the first frame is decoded in full).
    """
    try:
        data = path.read_bytes()
    except OSError as exc:
        return f"{path}: cannot read the depth file ({exc.strerror or exc})"
    if len(data) < 8:
        return f"{path}: truncated depth file: {len(data)} bytes, the header alone is 8"
    w, h = _RUN.unpack_from(data, 0)
    if (w, h) != tuple(size):
        return f"{path}: depth is {w}x{h}, the sequence's first frame is {size[0]}x{size[1]}"
    n, p, off, end = w * h, 0, 8, len(data)
    unpack = _RUN.unpack_from
    # sequential by nature: each run's length says where the next header starts
    while p < n:
        if off + 8 > end:
            return f"{path}: truncated depth file: {p} of {n} pixels ({w}x{h}) when the data ended"
        empty, full = unpack(data, off)
        if empty < 0 or full < 0 or p + empty + full > n:
            return (f"{path}: corrupt run at byte {off}: {empty} empty + {full} full pixels overrun the "
                    f"{n}-pixel image")
        off += 8
        if off + 2 * full > end:
            return (f"{path}: truncated depth file: {p + empty} of {n} pixels ({w}x{h}) when a run of {full} "
                    f"depths needs {2 * full} bytes, {end - off} left")
        off += 2 * full
        p += empty + full
    if off != end:
        return f"{path}: {end - off} trailing bytes after the {w}x{h} depth image"
    return None


def _biwi_files(seq: Path) -> dict[int, dict[str, Path]]:
    out: dict[int, dict[str, Path]] = {}
    for p in seq.iterdir():
        m = _BIWI_FILE.match(p.name)
        if m:
            out.setdefault(int(m.group(1)), {})["depth" if m.group(2).lower() == "depth.bin" else "rgb"] = p
    return out


def _scan_frames(seqs: list, c) -> tuple[list[str], int]:
    """Every frame of the opened sequences: the depth runs and the colour size; (problems, frames)."""
    from .biwi import read_depth_bin_header
    from .images import image_size

    total = sum(len(seq) for _, seq in seqs)
    problems: list[str] = []
    done = 0
    progress = getattr(c, "progress", None) or (lambda *a, **k: None)
    for s, seq in seqs:
        files = _biwi_files(s)
        first = files[seq.numbers[0]]
        depth_size, rgb_size = read_depth_bin_header(first["depth"]), None
        for n in seq.numbers:
            f = files[n]
            why = scan_depth_bin(f["depth"], depth_size)
            if why:
                problems.append(why)
            try:
                got = image_size(f["rgb"])
                rgb_size = rgb_size or got
                if got != rgb_size:
                    problems.append(f"{f['rgb']}: RGB is {got[0]}x{got[1]}, the sequence's first frame is "
                                    f"{rgb_size[0]}x{rgb_size[1]}")
            except FemtoolsError as exc:
                problems.append(str(exc))
            done += 1
            if done % 50 == 0 or done == total:
                progress(done, total, s.name)
    return problems, total


def check_biwi(path: Path, man: dict, c) -> None:
    """Sequences, calibration files, frame pairing, frame size, the first frame decoded, and every
    frame's depth runs (:func:`scan_depth_bin`) and colour size."""
    from .biwi import list_biwi_sequences, read_biwi, read_depth_bin_header

    seqs = list_biwi_sequences(path)
    counts = man["counts"]
    c.count("sequences", len(seqs), counts.get("sequences") if len(seqs) > 1 else None)
    total, no_pose, problems, sizes, opened = 0, 0, [], set(), []
    for s in seqs:
        try:
            seq = read_biwi(s)
            total += len(seq)
            no_pose += sum(seq.head_pose_path(n) is None for n in seq.numbers)
            first = seq.numbers[0]
            sizes.add(read_depth_bin_header(s / f"frame_{first:05d}_depth.bin"))
            opened.append((s, seq))
            seq[0]  # decodes one .bin and one PNG: the format, the sizes and the depth unit
        except FemtoolsError as exc:
            problems.append(str(exc))
    _problems(c, "sequence files", problems, f"{len(seqs)} sequences readable (calibration, frame pairs, "
                                             "first frame)")
    c.count("frames", total, counts.get("frames"))
    bad, scanned = _scan_frames(opened, c)
    _problems(c, "every frame", bad, f"{scanned} frames: depth runs whole, colour sizes as the first frame's")
    c.add("ground-truth poses", no_pose == 0, f"{total - no_pose} of {total} frames have frame_<n>_pose.txt")
    if sizes:
        want = (counts.get("width"), counts.get("height"))
        got = sorted(sizes)
        c.add("depth size", len(got) == 1 and (None in want or got[0] == want or not c.strict),
              f"{' / '.join(f'{w}x{h}' for w, h in got)} (the release has {want[0]}x{want[1]})")


def check_facewarehouse_trainingpose(path: Path, man: dict, c) -> None:
    """Testers, poses per tester, ``.poses`` sizes, ``.land`` files, and the first frame decoded."""
    from .facewarehouse_poses import list_training_poses, read_land, read_poses, record_bytes

    testers = list_training_poses(path)
    counts = man["counts"]
    c.count("testers", len(testers), counts.get("testers"))
    per = sorted({len(p) for _, p in testers})
    if len(per) == 1:
        c.count("poses per tester", per[0], counts.get("poses_per_tester"))
    else:
        c.add("poses per tester", not c.strict, f"between {per[0]} and {per[-1]} "
                                                f"(the release has {counts.get('poses_per_tester')})")
    rec = record_bytes(counts.get("width") or 640, counts.get("height") or 480)
    problems, frames, lands = [], 0, 0
    for _, poses in testers:
        for p in poses:
            size = p.stat().st_size
            if size == 0 or size % rec:
                problems.append(f"{p}: {size} bytes is not a whole number of {rec}-byte frame records (truncated)")
                continue
            frames += size // rec
            land = p.with_suffix(".land")
            if not land.is_file():
                problems.append(f"{land}: missing")
                continue
            try:
                read_land(land)
                lands += 1
            except FemtoolsError as exc:
                problems.append(str(exc))
    _problems(c, "pose files", problems, f"{frames} frames in whole records, {lands} .land files readable")
    first = next((p for _, poses in testers for p in poses), None)
    if first is None:
        c.add("first frame", False, "no pose_<j>.poses files")
        return
    try:
        seq = read_poses(first)
        seq[0]
        c.add("first frame", True, f"{first.name}: {len(seq)} frames, frame {seq.numbers[0]} decoded")
    except FemtoolsError as exc:
        c.add("first frame", False, str(exc))


CHECKERS = {"biwi": check_biwi, "facewarehouse_trainingpose": check_facewarehouse_trainingpose}


def detect(path: str | os.PathLike) -> str | None:
    """``"biwi"`` for a Biwi folder (``hpdb``, its parent, or a sequence), else None.

    A FaceWarehouse root holds both ``Blendshape`` and ``TrainingPose`` folders, so
    ``facewarehouse_trainingpose`` is never guessed: name it explicitly.
    """
    path = Path(path)
    if not path.is_dir():
        return None
    base = path / "hpdb" if (path / "hpdb").is_dir() else path
    if (base / "depth.cal").is_file():
        return "biwi"
    if any((p / "depth.cal").is_file() for p in base.iterdir() if p.is_dir()):
        return "biwi"
    return None
