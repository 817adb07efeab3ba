"""Known-truth registration cases -- TEST AND BENCHMARK CODE ONLY.

femtools cannot know the true correspondence on real data: a real donor is another person's
scan in another topology. These cases make it known by construction. A *new person* is drawn
(a left-out identity of the synthetic preset, or a fresh draw of every ICT identity mode), the
model is built from *other* people, and the donor is the new person's own mesh

* moved rigidly (12 degrees about a tilted axis, 20 mm),
* isotropically remeshed with pymeshlab (another topology and density of the same surface),
* optionally cropped to a smaller region than the model covers,
* written in the BFM 2009 layout: micrometres, 1-based, BFM's clockwise winding
  (:func:`femtools.datasets.bfm2009.write_bfm2009` converts from mm / CCW; the reader converts
  back, so this exercises the unit and winding handling of the real format),
* with open eyes and mouth (the holes of the source mesh are kept).

The true correspondence of model vertex ``i`` is vertex ``i`` of the new person's mesh, moved:
the donor is a resampling of exactly that surface. Vertices whose true point is not on the
donor (outside the crop) have a NaN truth. Landmarks: the model's landmark vertices, and on
the donor each true landmark position snapped to its nearest donor vertex.

Used by ``tests/test_registration_*.py`` and ``benchmarks/bench_register_truth.py``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ICT = Path(__file__).resolve().parents[1].parent / "shared/data/ict_facekit/ict_face_light.npz"
#: Vertex counts of the ICT "face area" and "narrow face area" (the kit's README: vertices
#: 0..9408 and 0..6705); the cropped donor keeps the face area.
ICT_FACE_AREA = 9409
ICT_NARROW_FACE = 6706


@dataclass(frozen=True, eq=False)
class TruthCase:
    """One known-truth registration case on disk (test code: the truth is known by construction).

    Attributes
    ----------
    root : Path
    bundle : Path
        Model bundle (from other people than the donor).
    donor : Path
        BFM 2009 ``.mat`` (micrometres, BFM winding).
    landmarks_model, landmarks_donor : Path
        Landmark files, paired by name.
    truth : (n, 3) float64, mm
        True donor-frame position of every model vertex (as femtools reads the donor: mm); NaN
        rows where the model vertex has no counterpart on the donor.
    faces : (m, 3) int64
        Model triangles.
    landmark_vertices : (k,) int64
        Model landmark vertices.
    info : dict
        Vertex counts, edge length, motion, crop.
    """

    root: Path
    bundle: Path
    donor: Path
    landmarks_model: Path
    landmarks_donor: Path
    truth: np.ndarray
    faces: np.ndarray
    landmark_vertices: np.ndarray
    info: dict = field(default_factory=dict)

    def landmark_kwargs(self) -> dict:
        """``landmarks_model=`` / ``landmarks_donor=`` for :func:`register_stage`."""
        return {"landmarks_model": self.landmarks_model, "landmarks_donor": self.landmarks_donor}


def remesh(V: np.ndarray, F: np.ndarray, target_mm: float, iterations: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Another topology of the same surface: pymeshlab isotropic explicit remeshing (holes kept)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F)))
    ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PureValue(target_mm), iterations=iterations)
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64)


def rigid_motion(degrees: float = 12.0, shift_mm: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)``: a rotation by ``degrees`` about a tilted axis and a shift of ``shift_mm``."""
    axis = np.array([0.25, 1.0, 0.15])
    axis /= np.linalg.norm(axis)
    a = np.deg2rad(degrees)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)
    d = np.array([0.6, -0.4, 0.69])
    return R, shift_mm * d / np.linalg.norm(d)


def crop_faces(F: np.ndarray, keep) -> np.ndarray:
    """The faces whose three corners are kept: ``keep`` an ``(n,) bool`` mask or a count (the first vertices)."""
    if isinstance(keep, (int, np.integer)):
        return F[(F < keep).all(axis=1)]
    return F[np.asarray(keep, dtype=bool)[F].all(axis=1)]


def write_donor_case(root: Path, bundle: Path, V_person: np.ndarray, F: np.ndarray, landmark_vertices, *,
                     target_mm: float, crop=None, degrees: float = 12.0,
                     shift_mm: float = 20.0, info: dict | None = None) -> TruthCase:
    """Write the donor of one case (remeshed, cropped, moved, BFM 2009) and its landmark files.

    Parameters
    ----------
    root : Path
        Folder of the case (created).
    bundle : Path
        The model bundle the case registers.
    V_person : (n, 3) float64, mm
        The new person on the model's topology (the truth before the motion).
    F : (m, 3) int64
        Model triangles.
    landmark_vertices : (k,) int
        Model landmark vertices.
    target_mm : float
        Remeshing edge length.
    crop : int, (n,) bool or None
        Keep only the faces on the first ``crop`` vertices, or on the vertices of a mask (a donor
        covering less than the model).
    """
    from femtools.datasets.bfm import DonorModel
    from femtools.datasets.bfm2009 import write_bfm2009
    from femtools.landmarks import Landmarks, write_landmarks

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    lm = np.asarray(landmark_vertices, dtype=np.int64)
    F_src = F if crop is None else crop_faces(F, crop)
    Vd, Fd = remesh(V_person, F_src, target_mm)
    R, t = rigid_motion(degrees, shift_mm)
    Vd = Vd @ R.T + t
    truth = V_person @ R.T + t
    if crop is not None:
        covered = np.zeros(len(V_person), dtype=bool)
        covered[F_src.ravel()] = True
        truth[~covered] = np.nan
        lm = lm[covered[lm]]  # a landmark off the donor (an ear beyond a face crop) has no counterpart
    n = len(Vd)
    basis = np.linalg.qr(np.random.default_rng(0).standard_normal((3 * n, 2)))[0].astype(np.float32)
    donor = DonorModel(shape_mean=Vd, shape_basis=basis, shape_std=np.ones(2), tex_mean=np.full((n, 3), 0.5),
                       tex_basis=basis, tex_std=np.full(2, 0.1), F=Fd)
    donor_path = root / "BFM" / "01_MorphableModel.mat"
    donor_path.parent.mkdir(exist_ok=True)
    write_bfm2009(donor_path, donor)
    names = tuple(f"lm{i:02d}" for i in range(len(lm)))
    true_lm = V_person[lm] @ R.T + t
    from scipy.spatial import cKDTree

    donor_lm = cKDTree(Vd).query(true_lm)[1].astype(np.int64)
    sem = root / "semantics"
    sem.mkdir(exist_ok=True)
    write_landmarks(sem / "landmarks_model.json", Landmarks(names=names, groups=("",) * len(names), vertices=lm,
                                                            n_vertices=len(V_person)))
    # the donor file lists them in another order: they are paired by name
    write_landmarks(sem / "landmarks_donor.json", Landmarks(names=names[::-1], groups=("",) * len(names),
                                                            vertices=donor_lm[::-1], n_vertices=n))
    e = np.linalg.norm(Vd[Fd[:, [1, 2, 0]]] - Vd[Fd], axis=2)
    meta = {**(info or {}), "donor_vertices": int(n), "donor_faces": int(len(Fd)), "edge_mm": float(e.mean()),
            "target_mm": float(target_mm), "degrees": float(degrees), "shift_mm": float(shift_mm),
            "crop_vertices": None if crop is None else int(np.sum(crop) if np.ndim(crop) else crop),
            "model_vertices_with_truth": int(np.isfinite(truth[:, 0]).sum()),
            "landmark_snap_mm": float(np.linalg.norm(Vd[donor_lm] - true_lm, axis=1).mean())}
    np.save(root / "truth.npy", truth)
    np.save(root / "faces.npy", np.asarray(F, dtype=np.int64))
    (root / "case.json").write_text(json.dumps({"bundle": str(bundle), **meta}, indent=1))
    return TruthCase(root=root, bundle=Path(bundle), donor=donor_path, landmarks_model=sem / "landmarks_model.json",
                     landmarks_donor=sem / "landmarks_donor.json", truth=truth, faces=np.asarray(F, dtype=np.int64),
                     landmark_vertices=lm, info=meta)


def load_case(root: Path) -> TruthCase | None:
    """A case written earlier by :func:`write_donor_case` (benchmarks cache them), else None."""
    root = Path(root)
    try:
        meta = json.loads((root / "case.json").read_text())
        truth = np.load(root / "truth.npy")
        faces = np.load(root / "faces.npy")
    except (OSError, ValueError):
        return None
    from femtools.landmarks import read_landmarks

    sem = root / "semantics"
    lm = read_landmarks(sem / "landmarks_model.json").vertices
    return TruthCase(root=root, bundle=Path(meta.pop("bundle")), donor=root / "BFM" / "01_MorphableModel.mat",
                     landmarks_model=sem / "landmarks_model.json", landmarks_donor=sem / "landmarks_donor.json",
                     truth=truth, faces=faces, landmark_vertices=lm, info=meta)


def synthetic_case(root: Path, *, train: int = 15, truth_identity: int = 18, target_mm: float = 3.0,
                   crop_front: float | None = None, name: str = "donor") -> TruthCase:
    """The ``small`` synthetic preset: model from ``train`` identities, donor a left-out one (neutral).

    ``crop_front``: keep only the front of the donor, the vertices whose depth ``z`` is above
    this quantile of the person's (a donor covering less than the model). The model bundle in
    ``root / "model"`` is shared by the cases of one ``root``.
    """
    from femtools.model.bundle import save_bundle
    from femtools.model.stage import BuildModelOptions, build_from_tensor
    from femtools.synth.stage import generate_tensor, preset_options

    template, _, tensor = generate_tensor(preset_options("small"))
    F = template.triangles()
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    if not (root / "model" / "bilinear.json").is_file():
        model, _, _ = build_from_tensor(np.ascontiguousarray(tensor[:train]), BuildModelOptions(qa=False), faces=F)
        save_bundle(root / "model", model)
    V_person = np.asarray(tensor[truth_identity, 0], dtype=np.float64)
    crop = None if crop_front is None else V_person[:, 2] >= np.quantile(V_person[:, 2], crop_front)
    return write_donor_case(root / name, root / "model", V_person, F, template.landmarks, target_mm=target_mm,
                            crop=crop, info={"source": "synthetic small preset", "train_identities": train,
                                             "truth_identity": truth_identity, "crop_front": crop_front})


def ict_model(root: Path, *, n_identities: int = 25, n_expressions: int = 15, seed: int = 0) -> dict:
    """Model bundle from ICT identities x expressions, through the FaceWarehouse layout (once per ``root``).

    Returns ``{"bundle", "faces", "landmarks", "ict"}`` (``ict``: the loaded ICT model, mm).
    """
    from femtools.datasets.ict import load_ict, write_ict_as_facewarehouse
    from femtools.model.stage import BuildModelOptions, build_model_stage

    root = Path(root)
    ict = load_ict(ICT)
    if not (root / "model" / "bilinear.json").is_file():
        write_ict_as_facewarehouse(ICT, root / "fw", n_identities=n_identities, n_expressions=n_expressions,
                                   seed=seed, objs="neutral")
        build_model_stage(root / "fw", root / "model", BuildModelOptions(qa=False))
    from femtools.model import load_bundle

    return {"bundle": root / "model", "faces": np.asarray(load_bundle(root / "model").faces, dtype=np.int64),
            "landmarks": ict.landmarks68, "ict": ict}


def ict_person(ict, seed: int = 2024) -> np.ndarray:
    """A new ICT person, ``(n, 3) float64`` mm: every identity mode drawn from N(0, 1) (not a training draw)."""
    w = np.random.default_rng([seed, 11]).standard_normal(ict.identity_modes.shape[0])
    return ict.neutral + np.tensordot(w, ict.identity_modes.astype(np.float64), axes=1)


def ict_case(root: Path, *, target_mm: float = 1.9, crop: int | None = None, person_seed: int = 2024,
             model: dict | None = None) -> TruthCase:
    """An ICT known-truth case in ``root / name`` (reused when already there); ``model`` from :func:`ict_model`.

    ``target_mm`` 1.9 gives the issue's ~57K-vertex donor over the whole region, 3.8 ~15K.
    """
    root = Path(root)
    model = model or ict_model(root)
    name = f"donor_{target_mm:g}mm" + (f"_crop{crop}" if crop else "") + f"_p{person_seed}"
    cached = load_case(root / name)
    if cached is not None:
        return cached
    V_person = ict_person(model["ict"], person_seed)
    return write_donor_case(root / name, model["bundle"], V_person, model["faces"], model["landmarks"],
                            target_mm=target_mm, crop=crop,
                            info={"source": "ICT-FaceKit light", "person_seed": person_seed})
