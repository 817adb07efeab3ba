"""``femtools datasets check`` for the RGB-D datasets: Biwi and FaceWarehouse TrainingPose.

The checkers have the signature of those in :mod:`femtools.datasets.manifest`,
``check(path, manifest, checks)``, where ``checks`` has ``add(check, ok, detail)`` and
``count(check, got, release)`` and a ``strict`` flag; they read headers, file sizes and one frame per sequence,
never whole sequences. :data:`CHECKERS` maps manifest names to them and :func:`detect` tells
whether a folder is one of these datasets, for ``detect_dataset``.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import FemtoolsError

__all__ = ["CHECKERS", "detect", "check_biwi", "check_facewarehouse_trainingpose"]


def _problems(c, check: str, problems: list[str], ok_detail: str) -> None:
    detail = "; ".join(problems[:3]) + (f" ... ({len(problems)} problems)" if len(problems) > 3 else "")
    c.add(check, not problems, detail or ok_detail)


def check_biwi(path: Path, man: dict, c) -> None:
    """Sequences, calibration files, frame pairing, frame size, and the first frame decoded."""
    from .biwi import list_biwi_sequences, read_biwi, read_depth_bin_header

    seqs = list_biwi_sequences(path)
    counts = man["counts"]
    c.count("sequences", len(seqs), counts.get("sequences") if len(seqs) > 1 else None)
    total, no_pose, problems, sizes = 0, 0, [], set()
    for s in seqs:
        try:
            seq = read_biwi(s)
            total += len(seq)
            no_pose += sum(seq.head_pose_path(n) is None for n in seq.numbers)
            first = seq.numbers[0]
            sizes.add(read_depth_bin_header(s / f"frame_{first:05d}_depth.bin"))
            seq[0]  # decodes one .bin and one PNG: the format, the sizes and the depth unit
        except FemtoolsError as exc:
            problems.append(str(exc))
    _problems(c, "sequence files", problems, f"{len(seqs)} sequences readable (calibration, frame pairs, "
                                             "first frame)")
    c.count("frames", total, counts.get("frames"))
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
