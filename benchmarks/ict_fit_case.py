"""The model-mismatch case of the one-frame fit (issue 9): a femtools build from ICT-FaceKit identities,
and Kinect-like RGB-D frames rendered from ICT geometry the model has not seen.

Used by ``benchmarks/bench_fit_ict.py`` and ``tests/test_fitting_ict.py``; needs the ICT Face Model
Light (``../shared/data/ict_facekit/ict_face_light.npz``, MIT, centimetres; ``load_ict`` converts to mm).

The build (:func:`ict_build`)
    * **FaceWarehouse layout**: ``write_ict_as_facewarehouse`` with ``n_identities`` ICT identities
      (identity 0 the generic neutral, the others every identity mode drawn from N(0, 1), seed 0) x
      ``n_expressions`` (neutral and the combined blendshapes of ``ICT_EXPRESSIONS`` at weight 1).
    * **Donor** (BFM-2009 layout, :func:`ict_donor`): another ICT person on the kit's face area
      (vertices 0..9408, open eyes and mouth), with a smooth synthetic albedo PCA (ICT has no
      albedo), as ``tests/test_build_open_donor.py`` does; landmarks: the kit's 68 iBUG vertices on
      both meshes (same vertex numbering).
    * **Semantics** (:func:`ict_semantics`), imported the documented way for real data: one text
      item file (``docs/semantics.md``, :func:`femtools.semantics.io.export_items`) given to the
      build as ``PipelineOptions(semantics=...)``, so the real-data build runs its semantics stage
      and the pyramid carries them. The 49 inner landmarks are the kit's iBUG vertices 18-60,
      62-64, 66-68. Contour line k is the surface curve cut by the plane through iBUG jaw point k
      that contains the viewing axis (model z) and the frontal direction from the nose tip to
      that point, from where its in-plane normal turns ``front_deg`` (25) away from the front (the
      cheek, or the chin's front) to where it turns ``back_deg`` (100, behind the frontal
      silhouette: under the chin) or 25 mm past the jaw point (on the sides, in front of the
      ear), sampled by rays in that plane from a pivot 40 mm inside the jaw, snapped to
      vertices and joined along **quad** edges (so the path is an edge path of any triangulation
      of the kit's quads). The upper face is everything above a cut 4 mm under the subnasale,
      rising to the height of iBUG 2 in front of the ears (the jaw and mouth left out).
      Computed on the kit's generic neutral; the indices hold for every ICT face.

The frames (:func:`render_frame`)
    A held-out ICT person (every identity mode from N(0, 1) with its own seed: neither a training
    identity nor the donor) with a random expression of the kit's raw blendshapes (a few of the
    57 at random weights, gaze, pupils and the jawOpen corrective mouthClose left out: mostly outside
    the model's span of combined, weight-1 expressions),
    posed by ``synth_frames_sample.head_pose``, a smooth albedo of its own (not the model's PCA)
    and SH lighting from ``synth_frames_sample.sample_light``, rendered by the ray-cast
    ``Renderer`` in the Kinect v1 cameras of ``synth-frames`` (colour 640x480; depth camera
    f = 580 px, 25 mm to the side) with its sensor functions (``synth_frames_sensor``: disparity
    noise 1.5 mm at 1 m growing with z^2, 1/8 px disparity quantisation, whole mm, grazing and
    edge holes, dropout; colour noise and 8 bits). Landmarks (scheme ``ibug68``): the kit's 68
    vertices projected, the 17 jaw points replaced by the silhouette vertex of each contour line
    (``geometry.silhouette.silhouette_vertices`` on the true mesh, so they follow the outline as a
    detector's do), Gaussian noise 1.5 px, missing where hidden (``Renderer.visible_vertices``, as
    ``synth-frames`` does).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ICT_NPZ = Path(__file__).resolve().parents[1].parent / "shared/data/ict_facekit/ict_face_light.npz"
#: vertices 0..ICT_FACE_AREA-1 are the kit's face area (the donor's extent)
ICT_FACE_AREA = 9409
#: raw ICT blendshapes a random expression never uses: pupil dilation and gaze move the eyeballs,
#: which the light model's region does not hold; mouthClose is ARKit's corrective for jawOpen (alone
#: it pushes the lips through each other and hides the mouth landmarks)
EXCLUDED_BLENDSHAPES = ("PupilDilate", "eyeLook", "mouthClose")


# ------------------------------------------------------------------------------------------- mesh
def ict_triangles(quads: np.ndarray) -> np.ndarray:
    """``(2m, 3) int64`` triangles of the kit's quads, split along ``a-c`` (keeps the CCW order)."""
    q = np.asarray(quads, dtype=np.int64)
    return np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


def _quad_edge_graph(quads: np.ndarray, V: np.ndarray):
    """Edge-length graph of the quads' own edges (no diagonals): a path along it is an edge path
    of every triangulation of the quads, whichever diagonal the model bundle chose."""
    from scipy.sparse import coo_matrix

    q = np.asarray(quads, dtype=np.int64)
    e = np.sort(np.concatenate([q[:, [0, 1]], q[:, [1, 2]], q[:, [2, 3]], q[:, [3, 0]]]), axis=1)
    e = np.unique(e, axis=0)
    w = np.maximum(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1), 1e-9)
    n = len(V)
    return coo_matrix((np.concatenate([w, w]), (np.concatenate([e[:, 0], e[:, 1]]),
                                                np.concatenate([e[:, 1], e[:, 0]]))), shape=(n, n)).tocsr()


# ------------------------------------------------------------------------------------- semantics
def contour_lines(V: np.ndarray, quads: np.ndarray, landmarks68: np.ndarray, *, front_deg: float = 25.0,
                  back_deg: float = 100.0, back_mm: float = 25.0, min_back_deg: float = 80.0,
                  pivot_depth_mm: float = 40.0, samples: int = 721) -> tuple:
    """The 17 contour lines (module docstring), each an ordered ``(k,) int64`` vertex path, front to back.

    Parameters
    ----------
    V : (n, 3) float64, mm
        The kit's neutral (model axes: +y up, +z out of the face).
    quads : (m, 4) int64
    landmarks68 : (68,) int64
        iBUG-68 vertices (jaw points 1-17 first).
    front_deg, back_deg : float
        In-plane normal angle from +z where a line starts and ends. A line must reach forward of
        the far-side silhouette at the largest yaw fitted (45 deg, minus the silhouette rule's
        grazing band of ~14 deg) and behind the frontal silhouette (90 deg).
    back_mm : float
        Nor more than this far (along the surface) behind the jaw point: a line on the side turned
        towards the camera never reaches its silhouette (at 90 deg + yaw) and gives its last vertex,
        which should stay at the jaw, in front of the ear, where a detector puts iBUG 1-3 and 15-17
        (at 100 deg the eye-level lines would end behind the ear, 60 mm from the kit's jaw vertex).
    min_back_deg : float
        Where the cut meets the underside of the jaw obliquely its in-plane normal angle peaks below
        ``back_deg`` (about 85 deg at jaw points 6-7 and 11-12): the line then ends at the peak,
        which must reach this.
    pivot_depth_mm : float
        The rays start this far inside the surface, behind the jaw point along its inward normal:
        near enough for the jaw's cross-section to be star-shaped about it, so each ray meets it once.
    samples : int
        Rays per line, over 0..180 deg.
    """
    import open3d as o3d
    from scipy.spatial import cKDTree

    from femtools.geometry.surface import vertex_normals
    from femtools.semantics.paths import connect_path

    V = np.asarray(V, dtype=np.float64)
    F = ict_triangles(quads)
    scene = o3d.t.geometry.RaycastingScene(nthreads=1)
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    Nv = vertex_normals(V, F)
    used = np.zeros(len(V), bool)
    used[F.ravel()] = True
    tree = cKDTree(V[used])
    used_idx = np.flatnonzero(used)
    graph = _quad_edge_graph(quads, V)
    nose = V[landmarks68[30]]
    z = np.array([0.0, 0.0, 1.0])
    th = np.radians(np.linspace(0.0, 180.0, samples))
    out = []
    for k in range(17):
        p = V[landmarks68[k]]
        d = np.array([p[0] - nose[0], p[1] - nose[1], 0.0])
        d /= np.linalg.norm(d)
        # the pivot: inward from the jaw point, kept in the plane spanned by d and z through p
        n_in = -(Nv[landmarks68[k]] @ d) * d - (Nv[landmarks68[k]] @ z) * z
        pivot = p + pivot_depth_mm * n_in / np.linalg.norm(n_in)
        dirs = np.cos(th)[:, None] * z + np.sin(th)[:, None] * d
        rays = np.hstack([np.tile(pivot, (len(th), 1)), dirs]).astype(np.float32)
        hit = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)
        t = hit["t_hit"].numpy().astype(np.float64)
        nrm = hit["primitive_normals"].numpy().astype(np.float64)
        ok = np.isfinite(t)
        ang = np.degrees(np.arctan2(nrm @ d, nrm @ z))
        P = pivot + np.where(ok, t, 0.0)[:, None] * dirs
        # walk from the ray nearest the jaw point to the front and to the back, along rays that hit
        i0 = int(np.argmin(np.where(ok, np.linalg.norm(P - p, axis=1), np.inf)))
        lo = i0
        while lo > 0 and ok[lo - 1] and ang[lo] > front_deg:
            lo -= 1
        # to the back: up to back_deg or back_mm past the jaw point, whichever comes first; where the
        # cut meets the jaw's underside obliquely and its in-plane normal never gets to back_deg, to
        # the steepest point before the cut turns into the neck
        hi, top, arc = i0, i0, 0.0
        while (hi < samples - 1 and ok[hi + 1] and ang[hi] < back_deg and ang[hi] > ang[top] - 15.0
               and arc < back_mm):
            arc += float(np.linalg.norm(P[hi + 1] - P[hi]))
            hi += 1
            top = hi if ang[hi] > ang[top] else top
        hi = hi if ang[hi] >= back_deg or arc >= back_mm else top
        if ang[lo] > front_deg or ang[hi] < min_back_deg:
            raise ValueError(f"contour {k + 1}: the cut through jaw point {landmarks68[k]} does not span normal "
                             f"angles {front_deg}..{min_back_deg} deg (it spans {ang[lo]:.0f}..{ang[hi]:.0f})")
        _d, j = tree.query(P[lo:hi + 1])
        out.append(connect_path(graph, used_idx[j]))
    return tuple(out)


def upper_face(V: np.ndarray, landmarks68: np.ndarray, *, below_subnasale_mm: float = 4.0,
               side_x: tuple = (35.0, 60.0)) -> np.ndarray:
    """Upper-face vertex indices (module docstring): above ``y = subnasale - 4 mm`` in front, rising
    smoothly over ``side_x`` (|x|, mm) to the height of iBUG 2 (beside the eyes, in front of the ears)."""
    V = np.asarray(V, dtype=np.float64)
    front = V[landmarks68[33], 1] - below_subnasale_mm
    side = 0.5 * (V[landmarks68[1], 1] + V[landmarks68[15], 1])
    s = np.clip((np.abs(V[:, 0]) - side_x[0]) / (side_x[1] - side_x[0]), 0.0, 1.0)
    s = s * s * (3.0 - 2.0 * s)
    return np.flatnonzero(V[:, 1] > front + (side - front) * s)


def ict_semantics(ict):
    """Semantics of the ICT topology (module docstring), ``source="imported"`` as the build reads them."""
    from femtools.semantics.schema import INNER49, Semantics

    lm = np.asarray(ict.landmarks68, dtype=np.int64)
    inner = np.array([lm[ib - 1] for _n, _g, ib in INNER49], dtype=np.int64)
    return Semantics(n_vertices=len(ict.neutral), upper_face=upper_face(ict.neutral, lm), landmarks=inner,
                     contours=contour_lines(ict.neutral, ict.quads, lm), source="imported",
                     mesh=f"ICT-FaceKit light topology ({len(ict.neutral)} vertices)",
                     provenance={"generator": "benchmarks/ict_fit_case.py", "landmarks": "ICT landmarks_multipie68"})


# ----------------------------------------------------------------------------------------- donor
def _fields(V: np.ndarray, k: int, seed: int, wavelength_mm: float = 40.0) -> np.ndarray:
    """``(n, k)`` smooth fields ``sin(w . V + phase)`` of random directions, ~``wavelength_mm`` * 2 pi."""
    r = np.random.default_rng(seed)
    waves, phase = r.uniform(-1, 1, (k, 3)) / wavelength_mm, r.uniform(0, 6, k)
    return np.sin(V @ waves.T + phase)


def ict_donor(ict, *, seed: int = 7):
    """An ICT person on the face area as a BFM-2009-layout donor, and its 68 landmark vertices.

    The shape PCA is three identity modes (orthonormalised; registration reads only the mean), the
    albedo a skin tone with a 4-component smooth PCA: the transferred albedo model of the build.
    """
    from femtools.datasets.bfm import DonorModel

    lim = ICT_FACE_AREA
    q = ict.quads[(ict.quads < lim).all(1)]
    w = np.random.default_rng(seed).standard_normal(len(ict.identity_modes))
    V = (ict.neutral + np.tensordot(w, ict.identity_modes.astype(np.float64), 1))[:lim]
    n = len(V)
    tex = np.linalg.qr(np.repeat(_fields(V, 4, 1), 3, axis=0) * np.tile([1.0, 0.8, 0.6], n)[:, None])[0]
    shape = np.linalg.qr(ict.identity_modes[:3, :lim].reshape(3, -1).T.astype(np.float64))[0]
    albedo = np.clip([0.75, 0.55, 0.45] + 0.1 * _fields(V, 3, 2), 0, 1)
    donor = DonorModel(shape_mean=V, shape_basis=shape, shape_std=np.array([5.0, 3.0, 2.0]), tex_mean=albedo,
                       tex_basis=tex, tex_std=np.array([0.05, 0.04, 0.03, 0.02]), F=ict_triangles(q))
    return donor, np.asarray(ict.landmarks68, dtype=np.int64)


# ----------------------------------------------------------------------------------------- build
def ict_build(work: str | Path, *, n_identities: int = 60, n_expressions: int = 29, texture_size: int = 512,
              progress=None) -> Path:
    """Build (or resume) the femtools model of ICT identities in ``work/build``; inputs in ``work/inputs``.

    The inputs are written once per parameter set (``inputs/inputs.json``); ``run_pipeline`` skips
    every stage whose inputs and options are unchanged, so a rerun costs the loading only.

    Returns
    -------
    Path
        The build folder (``load_fit_build`` opens it).
    """
    from femtools.datasets.bfm2009 import write_bfm2009
    from femtools.datasets.ict import load_ict, write_ict_as_facewarehouse
    from femtools.landmarks import Landmarks, write_landmarks
    from femtools.pipeline import PipelineOptions, run_pipeline
    from femtools.semantics.io import export_items

    work = Path(work)
    inp = work / "inputs"
    params = {"n_identities": n_identities, "n_expressions": n_expressions, "donor_seed": 7, "version": 2}
    record = inp / "inputs.json"
    if not (record.is_file() and json.loads(record.read_text()) == params):
        inp.mkdir(parents=True, exist_ok=True)
        ict = load_ict(ICT_NPZ)
        ex = write_ict_as_facewarehouse(ICT_NPZ, inp / "fw", n_identities=n_identities, n_expressions=n_expressions,
                                        objs="neutral")
        donor, lm68 = ict_donor(ict)
        write_bfm2009(inp / "donor.mat", donor)
        names = tuple(f"ibug{i + 1:02d}" for i in range(68))
        for file, n in (("lm_model.json", ex.n_vertices), ("lm_donor.json", donor.n_vertices)):
            write_landmarks(inp / file, Landmarks(names=names, groups=("",) * 68, vertices=lm68, n_vertices=n))
        export_items(inp / "semantics_items.txt", ict_semantics(ict))
        record.write_text(json.dumps(params))
    opts = PipelineOptions(facewarehouse=str(inp / "fw"), donor=str(inp / "donor.mat"),
                           landmarks_model=str(inp / "lm_model.json"), landmarks_donor=str(inp / "lm_donor.json"),
                           semantics=str(inp / "semantics_items.txt"))
    run_pipeline(work / "build", opts, overrides=[f"uv.texture_size={texture_size}"], progress=progress)
    return work / "build"


# ---------------------------------------------------------------------------------------- frames
@dataclass(frozen=True)
class FrameSpec:
    """What one frame shows (JSON-ready through :meth:`summary`)."""

    index: int
    person_seed: int
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    distance_mm: float
    expression: dict  # raw ICT blendshape name -> weight

    def summary(self) -> dict:
        return {"index": self.index, "person_seed": self.person_seed, "yaw_deg": round(self.yaw_deg, 2),
                "pitch_deg": round(self.pitch_deg, 2), "roll_deg": round(self.roll_deg, 2),
                "distance_mm": round(self.distance_mm, 1),
                "expression": {k: round(v, 3) for k, v in self.expression.items()}}


def frame_specs(ict, n: int, *, seed: int = 0, yaw_max_deg: float = 45.0, distance_mm=(800.0, 1100.0),
                n_blendshapes: int = 4, max_weight: float = 0.6) -> list[FrameSpec]:
    """``n`` frames: yaw evenly over 0..``yaw_max_deg`` with alternating sign, pitch within +-10 deg,
    roll within +-5 deg, distance uniform, ``n_blendshapes`` raw blendshapes at U(0.15, max_weight)."""
    rng = np.random.default_rng([seed, 9])
    names = [s for s in ict.expression_names if not s.startswith(EXCLUDED_BLENDSHAPES)]
    out = []
    for i in range(n):
        yaw = yaw_max_deg * (i / max(n - 1, 1)) * (1 if i % 2 == 0 else -1)
        pick = rng.choice(len(names), n_blendshapes, replace=False)
        expr = {names[j]: float(rng.uniform(0.15, max_weight)) for j in sorted(pick)}
        out.append(FrameSpec(index=i, person_seed=1000 + 17 * seed + i, yaw_deg=float(yaw),
                             pitch_deg=float(rng.uniform(-10, 10)), roll_deg=float(rng.uniform(-5, 5)),
                             distance_mm=float(rng.uniform(*distance_mm)), expression=expr))
    return out


def held_out_face(ict, spec: FrameSpec) -> np.ndarray:
    """``(n, 3) float64`` mm, model axes: the spec's person (all 100 identity modes ~ N(0, 1), seeded by
    ``person_seed``; training identities use seed 0, the donor 7) with its raw blendshapes added."""
    w = np.random.default_rng([spec.person_seed, 11]).standard_normal(len(ict.identity_modes))
    V = ict.neutral + np.tensordot(w, ict.identity_modes.astype(np.float64), axes=1)
    index = {s: i for i, s in enumerate(ict.expression_names)}
    for name, weight in spec.expression.items():
        V = V + weight * ict.expression_modes[index[name]].astype(np.float64)
    return V


def frame_albedo(V: np.ndarray, landmarks68: np.ndarray, seed: int) -> np.ndarray:
    """``(n, 3)`` smooth albedo in [0, 1] of the frames' own: a random skin tone, low-frequency variation
    (not the model's PCA fields) and redder lips (a Gaussian blob around the mouth landmarks)."""
    rng = np.random.default_rng([seed, 5])
    tone = np.array([0.72, 0.52, 0.42]) * rng.uniform(0.8, 1.15) + rng.normal(0, 0.02, 3)
    A = tone + 0.06 * _fields(V, 3, 100 + seed, wavelength_mm=25.0) @ rng.uniform(0.3, 1.0, (3, 3))
    mouth = V[landmarks68[48:60]].mean(axis=0)
    lips = np.exp(-np.sum((V - mouth) ** 2, axis=1) / (2 * 12.0 ** 2))[:, None]
    A = A * (1 - 0.35 * lips) + 0.35 * lips * np.array([0.62, 0.28, 0.3])
    return np.clip(A, 0.02, 1.0)


class IctFrameRenderer:
    """Renders :class:`FrameSpec` frames of ICT faces (solver object: renderers built once).

    Parameters
    ----------
    ict : IctModel
    semantics : Semantics
        Of the ICT topology (its contour lines pick the jaw landmarks).
    options : SynthFramesOptions, optional
        The cameras and the sensor (``synth-frames`` defaults: Kinect v1 at 640x480).
    """

    def __init__(self, ict, semantics, options=None):
        from femtools.geometry.raycast import Renderer
        from femtools.rgbd.synth_frames_options import SynthFramesOptions
        from femtools.rgbd.synth_frames_render import cameras

        self.ict, self.semantics = ict, semantics
        self.options = options or SynthFramesOptions()
        self.F = ict_triangles(ict.quads)
        self.color_camera, self.depth_camera, self.depth_to_color = cameras(self.options)
        self._color = Renderer(self.color_camera, self.F, nthreads=1)
        self._depth = Renderer(self.depth_camera, self.F, nthreads=1)
        self.landmarks68 = np.asarray(ict.landmarks68, dtype=np.int64)

    def render(self, spec: FrameSpec, *, seed: int = 0, vertices: np.ndarray | None = None,
               albedo: np.ndarray | None = None, exact_depth: bool = False) -> dict:
        """One frame: ``frame`` (Frame, ibug68 landmarks), ``vertices`` (the true posed mesh, colour
        camera, ``(n, 3)`` mm), ``faces``, ``landmark_vertices`` (68, -1 missing), ``sh``, ``albedo``.

        ``vertices`` (``(n, 3)`` mm, model axes) replaces the spec's face and ``albedo`` (``(n, 3)`` in
        [0, 1]) :func:`frame_albedo`; ``exact_depth`` keeps the sensor's holes but not its noise,
        quantisation and rounding (the ablation of ``benchmarks/bench_fit_ict_ablation.py``)."""
        from femtools.geometry.silhouette import silhouette_vertices
        from femtools.rgbd.frame import Frame
        from femtools.rgbd.synth_frames_render import project_landmarks
        from femtools.rgbd.synth_frames_sample import head_pose, sample_light
        from femtools.rgbd.synth_frames_sensor import color_sensor, sensed_depth

        o = self.options
        rng = np.random.SeedSequence([seed, spec.index, 3]).spawn(4)
        r_light, r_depth, r_color, r_lm = (np.random.default_rng(s) for s in rng)
        V = held_out_face(self.ict, spec) if vertices is None else np.asarray(vertices, dtype=np.float64)
        # the pivot of the pose: the centroid of the face area (the whole region reaches down the neck)
        centre = V[:ICT_FACE_AREA].mean(axis=0)
        pose = head_pose(spec.pitch_deg, spec.yaw_deg, spec.roll_deg, np.array([0.0, 0.0, spec.distance_mm]), centre)
        A = frame_albedo(V, self.landmarks68, spec.person_seed) if albedo is None else np.asarray(albedo, np.float64)
        sh = sample_light(r_light, o.light)["coeffs"]
        col = self._color.render(V, pose, albedo=A, coeffs=sh, background=o.color.background)
        rgb = color_sensor(col.color, r_color, noise=o.color.noise)
        dep = self._depth.cast(V, self.depth_to_color.inverse().compose(pose))
        if exact_depth:
            from femtools.rgbd.synth_frames_sensor import depth_holes, view_cosines

            d = o.depth
            holes = depth_holes(dep.depth, view_cosines(dep), r_depth, grazing_deg=d.grazing_deg, edge_px=d.edge_px,
                                edge_jump_mm=d.edge_jump_mm, dropout=d.dropout)
            depth = np.where(holes | ~(dep.depth > 0), np.nan, dep.depth)
        else:
            depth = sensed_depth(dep, r_depth, o.depth, edge_px=o.depth.edge_px)
        Vc = pose.apply(V)
        visible = self._color.visible_vertices(V, pose)
        jaw = silhouette_vertices(Vc, col.vertex_normals, visible, self.semantics.contours,
                                  grazing_cos=o.landmarks.grazing_cos)
        idx = self.landmarks68.copy()
        idx[:17] = jaw
        idx[17:] = np.where(visible[idx[17:]], idx[17:], -1)
        uv, idx = project_landmarks(self.color_camera, Vc, idx)
        noisy = uv + r_lm.normal(0.0, o.landmarks.noise_px * o.scale, uv.shape)
        noisy[~self.color_camera.inside(noisy)] = np.nan
        frame = Frame(rgb=rgb, depth=depth, color_camera=self.color_camera, depth_camera=self.depth_camera,
                      depth_to_color=self.depth_to_color, landmarks=noisy, landmark_scheme="ibug68",
                      index=spec.index, timestamp=spec.index / 30.0, source=f"ict frame {spec.index}",
                      max_missing_landmarks=1.0)
        return {"frame": frame, "vertices": Vc, "faces": self.F, "landmark_vertices": idx, "sh": sh, "albedo": A,
                "pose": pose, "depth_kept": float(np.isfinite(depth).sum() / max(np.isfinite(dep.depth).sum(), 1))}


def textured_albedo(V: np.ndarray, landmarks68: np.ndarray, seed: int, *, amplitude: float = 0.12) -> np.ndarray:
    """``(n, 3)`` :func:`frame_albedo` with fine detail on top: fields of a few mm (~10 mm periods) and
    dark freckles 2-3 mm across, ``amplitude`` in albedo units: texture that gives a colour term
    information along the surface (where the smooth albedo gives it only at the lips)."""
    rng = np.random.default_rng([seed, 6])
    A = frame_albedo(V, landmarks68, seed)
    fine = _fields(V, 8, 200 + seed, wavelength_mm=1.6).mean(axis=1) * np.sqrt(8.0)
    spots = np.zeros(len(V))
    for c in V[rng.choice(min(len(V), ICT_FACE_AREA), 120, replace=False)]:
        spots += np.exp(-np.sum((V - c) ** 2, axis=1) / (2 * 1.2 ** 2))
    A = A * (1 + 0.5 * amplitude * fine[:, None]) * (1 - 2.5 * amplitude * np.clip(spots, 0, 1)[:, None])
    return np.clip(A, 0.02, 1.0)


def surface_distance(P: np.ndarray, V_true: np.ndarray, F_true: np.ndarray) -> np.ndarray:
    """``(k,)`` mm: distance of each point ``P`` to the surface ``(V_true, F_true)`` (open3d, via
    :class:`femtools.geometry.surface.SurfaceQuery`)."""
    from femtools.geometry.surface import SurfaceQuery

    return np.asarray(SurfaceQuery(V_true, F_true, name="true mesh").closest_points(P).distance)


@dataclass(frozen=True)
class VertexErrorSplit:
    """Per-vertex error of a fit against the true mesh (same topology), split at each true vertex into
    the component along the true surface normal and the one in the tangent plane.

    Attributes
    ----------
    total, normal, tangential : (k,) float64, mm
        ``|e|``, ``|e . n|`` and ``|e - (e . n) n|`` of ``e = P - V_true[rows]``, ``n`` the true unit
        vertex normal: ``total^2 = normal^2 + tangential^2``. Depth sees the normal part; the tangential
        part is the fit sliding along the surface (what only the landmarks, contours and colour pin).
    """

    total: np.ndarray
    normal: np.ndarray
    tangential: np.ndarray

    def medians(self) -> tuple[float, float, float]:
        """Medians of ``total``, ``normal``, ``tangential``, mm."""
        return float(np.median(self.total)), float(np.median(self.normal)), float(np.median(self.tangential))

    @staticmethod
    def pooled(splits) -> "VertexErrorSplit":
        """The splits of several frames as one (their vertices concatenated)."""
        splits = list(splits)
        return VertexErrorSplit(*(np.concatenate([getattr(s, k) for s in splits]) for k in
                                  ("total", "normal", "tangential")))


def vertex_error_split(P: np.ndarray, V_true: np.ndarray, F_true: np.ndarray, rows=None) -> VertexErrorSplit:
    """Split the vertex-to-vertex error of ``P`` into normal and tangential parts (:class:`VertexErrorSplit`).

    Parameters
    ----------
    P : (k, 3) float, mm
        Fitted vertices: row ``j`` is true vertex ``rows[j]``.
    V_true : (n, 3) float, mm
        The true mesh, same frame as ``P``; ``F_true (m, 3) int`` its triangles (CCW: the normal's sign
        does not matter here).
    rows : (k,) int or (n,) bool, optional
        Which true vertices ``P`` holds (all of them by default).
    """
    from femtools.geometry.surface import vertex_normals

    V_true = np.asarray(V_true, dtype=np.float64)
    rows = np.arange(len(V_true)) if rows is None else np.asarray(rows)
    rows = np.flatnonzero(rows) if rows.dtype == bool else rows.astype(np.int64)
    N = vertex_normals(V_true, np.asarray(F_true, dtype=np.int64))[rows]
    e = np.asarray(P, dtype=np.float64) - V_true[rows]
    en = np.einsum("ij,ij->i", e, N)
    return VertexErrorSplit(total=np.linalg.norm(e, axis=1), normal=np.abs(en),
                            tangential=np.linalg.norm(e - en[:, None] * N, axis=1))
