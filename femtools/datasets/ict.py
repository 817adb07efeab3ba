"""ICT-FaceKit "Face Model Light" (USC ICT, MIT licence) as real face geometry for tests.

The npz (see ``shared/data/ict_facekit/README.md``) is in centimetres with quads and uv;
``identity_modes`` are offsets with weights ~ N(0, 1) and ``expression_modes`` ARKit-style
blendshape offsets with weights in [0, 1]. :func:`write_ict_as_facewarehouse` turns it into a
FaceWarehouse-layout dataset so the whole pipeline can run on real faces.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..conventions import TO_MM
from ..errors import DatasetError
from .facewarehouse import write_facewarehouse

__all__ = ["IctModel", "IctExport", "load_ict", "write_ict_as_facewarehouse", "ICT_EXPRESSIONS"]

_KEYS = ("neutral", "quads", "uv", "quads_uv", "identity_modes", "identity_names", "expression_modes", "expression_names")

#: Expressions written after the neutral, in order: each a set of blendshapes at weight 1.
#: Chosen to be localised and visibly different (the kit's file order starts with pupil
#: dilation, which barely moves the surface); left/right pairs are combined.
ICT_EXPRESSIONS = (
    ("jawOpen", ("jawOpen",)),
    ("smile", ("mouthSmile_L", "mouthSmile_R")),
    ("eyeBlink", ("eyeBlink_L", "eyeBlink_R")),
    ("browsUp", ("browInnerUp_L", "browInnerUp_R", "browOuterUp_L", "browOuterUp_R")),
    ("browDown", ("browDown_L", "browDown_R")),
    ("mouthPucker", ("mouthPucker",)),
    ("mouthFunnel", ("mouthFunnel",)),
    ("cheekPuff", ("cheekPuff_L", "cheekPuff_R")),
    ("mouthFrown", ("mouthFrown_L", "mouthFrown_R")),
    ("jawLeft", ("jawLeft",)),
    ("jawRight", ("jawRight",)),
    ("eyeWide", ("eyeWide_L", "eyeWide_R")),
    ("mouthStretch", ("mouthStretch_L", "mouthStretch_R")),
    ("noseSneer", ("noseSneer_L", "noseSneer_R")),
    ("mouthLeft", ("mouthLeft",)),
    ("mouthRight", ("mouthRight",)),
    ("mouthRollLower", ("mouthRollLower",)),
    ("mouthRollUpper", ("mouthRollUpper",)),
    ("mouthUpperUp", ("mouthUpperUp_L", "mouthUpperUp_R")),
    ("mouthLowerDown", ("mouthLowerDown_L", "mouthLowerDown_R")),
    ("jawForward", ("jawForward",)),
    ("mouthPress", ("mouthPress_L", "mouthPress_R")),
    ("cheekSquint", ("cheekSquint_L", "cheekSquint_R")),
    ("eyeSquint", ("eyeSquint_L", "eyeSquint_R")),
    ("mouthDimple", ("mouthDimple_L", "mouthDimple_R")),
    ("mouthShrugLower", ("mouthShrugLower",)),
    ("mouthShrugUpper", ("mouthShrugUpper",)),
    ("mouthClose", ("mouthClose",)),
)


@dataclass(frozen=True, eq=False)
class IctModel:
    """The ICT Face Model Light in femtools units.

    Attributes
    ----------
    neutral : (n, 3) float64, mm
    quads : (m, 4) int64, 0-based
    uv : (t, 2) float64
    quads_uv : (m, 4) int64
    identity_modes : (P, n, 3) float32, mm, offsets for weights ~ N(0, 1)
    expression_modes : (Q, n, 3) float32, mm, offsets for weights in [0, 1]
    identity_names, expression_names : tuple of str
    landmarks68 : (68,) int64 or None
    source : dict
    """

    neutral: np.ndarray
    quads: np.ndarray
    uv: np.ndarray
    quads_uv: np.ndarray
    identity_modes: np.ndarray
    expression_modes: np.ndarray
    identity_names: tuple
    expression_names: tuple
    landmarks68: np.ndarray | None
    source: dict


def load_ict(npz_path: str | os.PathLike) -> IctModel:
    """Load ``ict_face_light.npz``, converting centimetres to millimetres.

    Raises
    ------
    DatasetError
        Missing file, missing keys, or inconsistent shapes, naming the file.
    """
    path = Path(npz_path)
    if not path.is_file():
        raise DatasetError(path, "ICT-FaceKit npz not found")
    try:
        npz = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DatasetError(path, f"not a readable npz ({exc})") from None
    with npz as d:
        missing = [k for k in _KEYS if k not in d.files]
        if missing:
            raise DatasetError(path, f"missing key(s) {', '.join(missing)}")
        a = {k: d[k] for k in _KEYS}
        lm = d["landmarks_multipie68"].astype(np.int64) if "landmarks_multipie68" in d.files else None
    n = a["neutral"].shape[0]
    if a["neutral"].shape != (n, 3) or a["identity_modes"].shape[1:] != (n, 3) or a["expression_modes"].shape[1:] != (n, 3):
        raise DatasetError(path, "neutral, identity_modes and expression_modes disagree on (n, 3)")
    if a["quads"].ndim != 2 or a["quads"].shape[1] != 4 or a["quads_uv"].shape != a["quads"].shape:
        raise DatasetError(path, f"quads and quads_uv must be (m, 4), got {a['quads'].shape}, {a['quads_uv'].shape}")
    cm = TO_MM["cm"]
    return IctModel(
        neutral=a["neutral"].astype(np.float64) * cm,
        quads=a["quads"].astype(np.int64),
        uv=a["uv"].astype(np.float64),
        quads_uv=a["quads_uv"].astype(np.int64),
        identity_modes=a["identity_modes"].astype(np.float32) * np.float32(cm),
        expression_modes=a["expression_modes"].astype(np.float32) * np.float32(cm),
        identity_names=tuple(str(s) for s in a["identity_names"]),
        expression_names=tuple(str(s) for s in a["expression_names"]),
        landmarks68=lm,
        source={"path": str(path), "unit": "cm", "unit_factor": cm},
    )


@dataclass(frozen=True)
class IctExport:
    """What :func:`write_ict_as_facewarehouse` wrote."""

    root: Path
    identity_weights: np.ndarray  # (I, P), N(0, 1) draws; row 0 zeros (the generic neutral)
    expression_names: tuple  # (E,), "neutral" first
    n_vertices: int


def write_ict_as_facewarehouse(
    npz_path: str | os.PathLike,
    out_root: str | os.PathLike,
    *,
    n_identities: int = 30,
    n_expressions: int = 12,
    seed: int = 0,
    objs: str = "all",
) -> IctExport:
    """Write ICT faces as a FaceWarehouse-layout dataset (mm).

    Identity 0 is the generic neutral; identities 1.. draw all identity weights from
    N(0, 1) with ``numpy.random.default_rng(seed)``. Expression 0 is the neutral and
    expression j >= 1 adds the blendshapes of ``ICT_EXPRESSIONS[j - 1]`` at weight 1 (the
    model is linear, so every identity gets the same offsets).

    Parameters
    ----------
    npz_path : path to ``ict_face_light.npz``
    out_root : output folder (replaced atomically)
    n_identities : int >= 1
    n_expressions : int, 1 .. 1 + len(ICT_EXPRESSIONS)
    seed : int
    objs : {"all", "neutral", "none"}, see :func:`write_facewarehouse`
    """
    ict = load_ict(npz_path)
    if n_identities < 1:
        raise DatasetError(out_root, f"n_identities must be >= 1, got {n_identities}")
    if not 1 <= n_expressions <= 1 + len(ICT_EXPRESSIONS):
        raise DatasetError(out_root, f"n_expressions must be 1..{1 + len(ICT_EXPRESSIONS)}, got {n_expressions}")
    index = {name: i for i, name in enumerate(ict.expression_names)}
    n = ict.neutral.shape[0]
    offsets = np.zeros((n_expressions, n, 3), dtype=np.float32)
    for j, (_, parts) in enumerate(ICT_EXPRESSIONS[: n_expressions - 1], start=1):
        for p in parts:
            if p not in index:
                raise DatasetError(npz_path, f"expression blendshape {p!r} not in expression_names")
            offsets[j] += ict.expression_modes[index[p]]
    rng = np.random.default_rng(seed)
    P = ict.identity_modes.shape[0]
    weights = np.zeros((n_identities, P))
    weights[1:] = rng.standard_normal((n_identities - 1, P))
    modes = ict.identity_modes.reshape(P, -1)
    tensor = np.empty((n_identities, n_expressions, n, 3), dtype=np.float32)
    for i in range(n_identities):
        ident = ict.neutral + (weights[i] @ modes).reshape(n, 3)
        tensor[i] = ident[None].astype(np.float32) + offsets
    write_facewarehouse(out_root, tensor, ict.quads, ict.uv, ict.quads_uv, objs=objs)
    names = ("neutral",) + tuple(name for name, _ in ICT_EXPRESSIONS[: n_expressions - 1])
    return IctExport(Path(out_root), weights, names, n)
