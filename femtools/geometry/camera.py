"""The pinhole camera and the rigid model-to-camera pose used by rendering and fitting.

Conventions (see :mod:`femtools.conventions`, "Images"):

- OpenCV camera axes: +x right, +y down, +z forward (into the scene); coordinates in mm.
- Pixels: the centre of pixel ``(0, 0)`` is at ``(u, v) = (0, 0)``; ``u`` runs along a row
  (column index), ``v`` down the image (row index). Pixel ``(row i, column j)`` covers
  ``u in [j - 0.5, j + 0.5)``, ``v in [i - 0.5, i + 0.5)``.
- Projection (paper section III): ``u = fx X / Z + cx``, ``v = fy Y / Z + cy``. Points with
  ``Z <= 0`` are behind the camera and project to NaN.
- A :class:`Pose` maps model coordinates to camera coordinates: ``X_cam = R X_model + t``.

Intrinsics are stored in Open3D's ``PinholeCameraIntrinsic`` JSON layout
(``{"width", "height", "intrinsic_matrix": 9 floats, column-major}``), the file
``open3d.io.write_pinhole_camera_intrinsic`` writes, rather than a format of our own.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..conventions import MODEL_TO_CAMERA_FACING
from ..errors import InputError

__all__ = ["Camera", "Pose", "nearest_rotation"]


def _points(P: np.ndarray, name: str = "P") -> np.ndarray:
    P = np.asarray(P, dtype=np.float64)
    if P.ndim < 1 or P.shape[-1] != 3:
        raise InputError(name, f"expected (k, 3) points, got shape {P.shape}")
    return P


#: the names of the intrinsic matrix's entries (row, column), for messages
_K_NAMES = {(0, 0): "fx", (1, 1): "fy", (0, 2): "cx", (1, 2): "cy", (0, 1): "skew", (1, 0): "K[1][0]",
            (2, 0): "K[2][0]", (2, 1): "K[2][1]", (2, 2): "K[2][2]"}


@dataclass(frozen=True)
class Camera:
    """A perspective pinhole camera without distortion.

    Parameters
    ----------
    fx, fy : float
        Focal lengths in pixels (> 0).
    cx, cy : float
        Principal point in pixels, with the centre of pixel (0, 0) at (0, 0).
    width, height : int
        Image size in pixels (> 0).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = float(getattr(self, name))
            if not np.isfinite(value):
                raise InputError("camera", f"{name} = {value} is not finite")
            object.__setattr__(self, name, value)
        if self.fx <= 0 or self.fy <= 0:
            raise InputError("camera", f"focal lengths must be positive (fx={self.fx}, fy={self.fy})")
        for name in ("width", "height"):
            value = getattr(self, name)
            if int(value) != value or int(value) <= 0:
                raise InputError("camera", f"{name} = {value} is not a positive integer")
            object.__setattr__(self, name, int(value))

    # ----------------------------------------------------------------- basic quantities
    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64: the intrinsic matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)``: the shape of a depth image of this camera."""
        return (self.height, self.width)

    @classmethod
    def kinect_v1(cls) -> "Camera":
        """The Kinect v1 / PrimeSense default: 640x480, fx = fy = 525, cx = 319.5, cy = 239.5.

        Same values as Open3D's ``PinholeCameraIntrinsicParameters.PrimeSenseDefault``.
        """
        return cls(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)

    @classmethod
    def from_K(cls, K: np.ndarray, width: int, height: int, *, source: str = "K") -> "Camera":
        """Build from a (3, 3) intrinsic matrix; skew and a non-``[0, 0, 1]`` last row are refused."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise InputError(source, f"intrinsic matrix must be 3x3, got shape {K.shape}")
        bad = np.argwhere(~np.isfinite(K))
        if bad.size:
            # name the entry: "fx = nan" says what to fix where "not finite" alone did not
            i, j = (int(v) for v in bad[0])
            what = _K_NAMES.get((i, j), f"K[{i}][{j}]")
            more = f" (and {len(bad) - 1} more entries)" if len(bad) > 1 else ""
            raise InputError(source, f"intrinsic matrix: {what} = {K[i, j]} is not finite{more}")
        if abs(K[0, 1]) > 1e-9 * max(1.0, abs(K[0, 0])) or K[1, 0] != 0:
            raise InputError(source, "intrinsic matrix has skew; femtools cameras have none")
        if not np.allclose(K[2], [0.0, 0.0, 1.0]):
            raise InputError(source, f"intrinsic matrix last row is {K[2].tolist()}, expected [0, 0, 1]")
        try:
            return cls(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], width=width, height=height)
        except InputError as exc:
            raise InputError(source, exc.problem) from None

    # ----------------------------------------------------------------- projection
    def project(self, P: np.ndarray) -> np.ndarray:
        """Project camera-frame points to pixels.

        Parameters
        ----------
        P : (k, 3) float64, mm
            Points in camera coordinates (OpenCV axes).

        Returns
        -------
        uv : (k, 2) float64, px
            ``(fx X / Z + cx, fy Y / Z + cy)``; NaN rows for points with ``Z <= 0``.
        """
        return self.projection(_points(P))[0]

    def project_jacobian(self, P: np.ndarray) -> np.ndarray:
        """Jacobian of :meth:`project` with respect to the camera-frame point.

        Parameters
        ----------
        P : (k, 3) float64, mm

        Returns
        -------
        J : (k, 2, 3) float64, px / mm
            ``[[fx/Z, 0, -fx X/Z^2], [0, fy/Z, -fy Y/Z^2]]``; NaN for ``Z <= 0``.
        """
        return self.projection(_points(P), True)[1]

    def projection(self, P: np.ndarray, jacobian: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """:meth:`project` and, with ``jacobian``, :meth:`project_jacobian` in one pass, unchecked.

        The path of the solvers' inner loops (an LM evaluation projects a few dozen to a few
        thousand points, where the checks of :meth:`project` would cost as much as the
        projection): ``P`` is not converted or checked.

        Parameters
        ----------
        P : (..., 3) float64 ndarray, mm
        jacobian : bool

        Returns
        -------
        uv : (..., 2) float64, px
        J : (..., 2, 3) float64, px / mm, or None without ``jacobian``
            Both NaN where ``Z <= 0`` (or NaN).
        """
        X, Y, Z = P[..., 0], P[..., 1], P[..., 2]
        if not Z.size or Z.min() > 0:  # (NaN fails too) the usual case, without masks
            inv = 1.0 / Z
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = np.where(Z > 0, 1.0 / Z, np.nan)
        uv = np.empty(P.shape[:-1] + (2,))
        uv[..., 0] = self.fx * X * inv + self.cx
        uv[..., 1] = self.fy * Y * inv + self.cy
        if not jacobian:
            return uv, None
        J = np.zeros(P.shape[:-1] + (2, 3))
        J[..., 0, 0] = self.fx * inv
        J[..., 0, 2] = -self.fx * X * inv * inv
        J[..., 1, 1] = self.fy * inv
        J[..., 1, 2] = -self.fy * Y * inv * inv
        return uv, J

    def backproject(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Lift pixels with known depth to camera-frame points.

        Parameters
        ----------
        uv : (k, 2) float64, px
        z : (k,) float64, mm
            Depth along the optical axis (the Z coordinate, not the ray length).

        Returns
        -------
        P : (k, 3) float64, mm
            NaN where ``z`` is NaN.
        """
        uv = np.asarray(uv, dtype=np.float64)
        z = np.asarray(z, dtype=np.float64)
        if uv.shape[-1:] != (2,) or uv.shape[:-1] != z.shape:
            raise InputError("uv", f"expected uv (k, 2) and z (k,), got {uv.shape} and {z.shape}")
        X = (uv[..., 0] - self.cx) / self.fx * z
        Y = (uv[..., 1] - self.cy) / self.fy * z
        return np.stack([X, Y, z], axis=-1)

    def pixel_grid(self) -> np.ndarray:
        """(h, w, 2) float64: the ``(u, v)`` of every pixel centre (``grid[i, j] = (j, i)``)."""
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        return np.stack([u, v], axis=-1)

    def backproject_depth(self, depth: np.ndarray) -> np.ndarray:
        """Lift a whole depth image to a camera-frame point map.

        Parameters
        ----------
        depth : (h, w) float64, mm
            NaN where there is no measurement; ``(h, w)`` must equal :attr:`shape`.

        Returns
        -------
        points : (h, w, 3) float64, mm
            NaN where the depth is missing.
        """
        depth = np.asarray(depth, dtype=np.float64)
        if depth.shape != self.shape:
            raise InputError("depth", f"depth image is {depth.shape[::-1] if depth.ndim == 2 else depth.shape} "
                             f"(w, h) but the camera is {self.width}x{self.height}")
        # separable rays: X depends on the column only, Y on the row only (no (h, w, 2) grid)
        x = (np.arange(self.width) - self.cx) / self.fx
        y = (np.arange(self.height) - self.cy) / self.fy
        return np.stack([x[None, :] * depth, y[:, None] * depth, depth], axis=-1)

    def inside(self, uv: np.ndarray) -> np.ndarray:
        """(k,) bool: whether each pixel position lies on the image (NaN is outside)."""
        uv = np.asarray(uv, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            return ((uv[..., 0] >= -0.5) & (uv[..., 0] < self.width - 0.5)
                    & (uv[..., 1] >= -0.5) & (uv[..., 1] < self.height - 0.5))

    def scaled(self, factor: float) -> "Camera":
        """The camera of an image-pyramid level whose images are ``factor`` times the size.

        Width and height are scaled and rounded; with pixel centres at integers the principal
        point maps as ``c' = (c + 0.5) * factor - 0.5`` (the image edge at -0.5 stays at the
        edge) and the focal lengths as ``f' = f * factor``. A pixel-centre ray of level 0 thus
        passes through the corresponding position of the level.
        """
        factor = float(factor)
        if not np.isfinite(factor) or factor <= 0:
            raise InputError("camera", f"scale factor must be positive, got {factor}")
        width = max(1, int(round(self.width * factor)))
        height = max(1, int(round(self.height * factor)))
        return Camera(fx=self.fx * factor, fy=self.fy * factor, cx=(self.cx + 0.5) * factor - 0.5,
                      cy=(self.cy + 0.5) * factor - 0.5, width=width, height=height)

    # ----------------------------------------------------------------- I/O
    def to_json(self) -> dict[str, Any]:
        """Open3D ``PinholeCameraIntrinsic`` JSON: width, height, column-major intrinsic matrix."""
        return {"width": self.width, "height": self.height,
                "intrinsic_matrix": [float(x) for x in self.K.flatten(order="F")]}

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], *, source: str | os.PathLike = "intrinsics") -> "Camera":
        """Parse the layout of :meth:`to_json`; errors name ``source``."""
        if not isinstance(obj, Mapping):
            raise InputError(source, "intrinsics must be a JSON object")
        missing = [k for k in ("width", "height", "intrinsic_matrix") if k not in obj]
        if missing:
            raise InputError(source, f"intrinsics lack {', '.join(missing)}")
        raw = obj["intrinsic_matrix"]
        if isinstance(raw, list) and len(raw) == 9 and None in raw:
            # NumPy would read null as NaN; say what the file holds (column-major: entry i is K[i % 3][i // 3])
            i = raw.index(None)
            raise InputError(source, f"intrinsic matrix: {_K_NAMES[(i % 3, i // 3)]} = null is not a number")
        try:
            M = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(source, "intrinsic_matrix is not a list of numbers") from None
        if M.shape != (9,):
            raise InputError(source, f"intrinsic_matrix must have 9 numbers, got shape {M.shape}")
        width, height = obj["width"], obj["height"]
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (width, height)):
            raise InputError(source, f"width/height must be numbers, got {width!r}, {height!r}")
        return cls.from_K(M.reshape(3, 3, order="F"), width, height, source=str(source))

    def write(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_json` to ``path`` atomically (readable by Open3D)."""
        from ..atomic import write_json

        return write_json(path, self.to_json())

    @classmethod
    def read(cls, path: str | os.PathLike) -> "Camera":
        """Read an Open3D ``PinholeCameraIntrinsic`` JSON file."""
        from ..atomic import read_json

        if not Path(path).is_file():
            raise InputError(path, "intrinsics file not found")
        return cls.from_json(read_json(path), source=path)

    def to_open3d(self):
        """An ``open3d.camera.PinholeCameraIntrinsic`` with the same values."""
        import open3d as o3d

        return o3d.camera.PinholeCameraIntrinsic(self.width, self.height, self.fx, self.fy, self.cx, self.cy)

    @classmethod
    def from_open3d(cls, intrinsic) -> "Camera":
        """From an ``open3d.camera.PinholeCameraIntrinsic``."""
        return cls.from_K(np.asarray(intrinsic.intrinsic_matrix), intrinsic.width, intrinsic.height,
                          source="open3d intrinsic")


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation closest to ``M`` in the Frobenius norm (SVD projection, det = +1).

    Rotations read from text files carry 5-6 significant digits; this restores exact
    orthonormality before a :class:`Pose` is built from them.
    """
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


#: Largest ``|R^T R - I|`` accepted for a rotation matrix.
ROTATION_TOLERANCE = 1e-5


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform from model to camera coordinates: ``X_cam = R X_model + t``.

    Parameters
    ----------
    R : (3, 3) float64
        Rotation (orthonormal, det +1; checked to :data:`ROTATION_TOLERANCE`).
    t : (3,) float64, mm
        Translation.

    Notes
    -----
    The arrays are copied and made read-only, so a pose cannot change after construction.
    Equality is identity (``eq=False``): compare ``matrix`` with a tolerance instead.
    """

    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        R = np.array(self.R, dtype=np.float64)
        t = np.array(self.t, dtype=np.float64).reshape(-1)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)):
            raise InputError("pose", f"R must be a finite 3x3 matrix, got shape {R.shape}")
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise InputError("pose", f"t must be 3 finite numbers, got shape {t.shape}")
        err = np.abs(R.T @ R - np.eye(3)).max()
        if err > ROTATION_TOLERANCE or np.linalg.det(R) <= 0:
            raise InputError("pose", f"R is not a rotation (|R^T R - I| = {err:.2g}, det = {np.linalg.det(R):.3g})")
        R.flags.writeable = False
        t.flags.writeable = False
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    @classmethod
    def identity(cls) -> "Pose":
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def facing_camera(cls, distance_mm: float) -> "Pose":
        """A face looking straight into an OpenCV camera, its origin ``distance_mm`` ahead.

        ``R = diag(1, -1, -1)`` (:data:`femtools.conventions.MODEL_TO_CAMERA_FACING`): model +y
        (up) becomes camera -y (image up), model +z (towards the viewer) becomes camera -z
        (towards the camera); ``t = (0, 0, distance_mm)``.
        """
        return cls(MODEL_TO_CAMERA_FACING, np.array([0.0, 0.0, float(distance_mm)]))

    @classmethod
    def from_matrix(cls, M: np.ndarray) -> "Pose":
        """From a (4, 4) homogeneous matrix ``[[R, t], [0, 0, 0, 1]]``."""
        M = np.asarray(M, dtype=np.float64)
        if M.shape != (4, 4) or not np.allclose(M[3], [0.0, 0.0, 0.0, 1.0]):
            raise InputError("pose", f"expected a 4x4 rigid matrix with last row [0, 0, 0, 1], got {M.shape}")
        return cls(M[:3, :3], M[:3, 3])

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) float64 homogeneous matrix."""
        M = np.eye(4)
        M[:3, :3] = self.R
        M[:3, 3] = self.t
        return M

    def apply(self, P: np.ndarray) -> np.ndarray:
        """Transform (k, 3) points (mm): ``P @ R.T + t``."""
        return _points(P) @ self.R.T + self.t

    def rotate(self, v: np.ndarray) -> np.ndarray:
        """Rotate (k, 3) directions (normals) without translating: ``v @ R.T``."""
        return _points(v, "v") @ self.R.T

    def inverse(self) -> "Pose":
        """The camera-to-model transform ``(R^T, -R^T t)``."""
        return Pose(self.R.T, -self.R.T @ self.t)

    def compose(self, other: "Pose") -> "Pose":
        """``self after other``: the pose applying ``other`` first, then ``self``.

        ``self.compose(other).apply(P) == self.apply(other.apply(P))``; for example
        ``depth_to_color.compose(model_to_depth)`` is the model-to-colour pose.
        """
        return Pose(self.R @ other.R, self.R @ other.t + self.t)

    def __repr__(self) -> str:
        return f"Pose(R={self.R.round(6).tolist()}, t={self.t.round(4).tolist()})"
