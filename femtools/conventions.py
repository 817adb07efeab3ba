"""The conventions every femtools function follows. Fixed on day one; tested in
``tests/test_conventions.py``.

Geometry
    Vertices ``V`` are ``(n, 3) float64`` in **millimetres**, right-handed, **+y up**, **+z out
    of the face towards the viewer** (so +x is the subject's left). Faces ``F`` are
    ``(m, 3) int64``, 0-based, **counter-clockwise seen from outside** (normals point out).
Tensors
    A face-shape tensor is ``(I, E, n, 3) float32`` (identities, expressions, vertices, xyz);
    its vertex mode, when flattened, is ``x0, y0, z0, x1, ...`` (row-major ``(n, 3)``), which
    is ``T.reshape(I, E, 3 * n)``.
Images
    ``(h, w, 3)`` RGB float in [0, 1]; depth ``(h, w)`` float millimetres with **NaN meaning
    "no measurement"** inside femtools (files and sensors store 0; readers convert 0 to NaN and
    writers NaN to 0). Pinhole intrinsics fx, fy, cx, cy in pixels, with **the centre of pixel
    (0, 0) at (0, 0)** (OpenCV); landmark files counting from 1 (iBUG ``.pts``) are converted on
    read and on write. Cameras use OpenCV axes at the boundary (+x right, +y down, +z
    forward); :func:`opencv_to_model` converts to model axes, and a face looking into the
    camera has the model-to-camera rotation :data:`MODEL_TO_CAMERA_FACING` = diag(1, -1, -1)
    (see :class:`femtools.geometry.camera.Camera` and ``Pose``).
Albedo
    Per-vertex RGB float in [0, 1] (BFM's 0..255 is divided by 255 on load).
Units on load
    BFM 2009 is in micrometres, ICT-FaceKit in centimetres; loaders scale to millimetres and
    record the factor in their ``source`` metadata.
Vertex order
    Never merged, dropped or reordered implicitly on load; operations that change topology
    return correspondence maps.
"""

from __future__ import annotations

import numpy as np

#: dtype of vertex arrays.
VERTEX_DTYPE = np.float64
#: dtype of face (index) arrays.
FACE_DTYPE = np.int64
#: dtype of stored shape tensors (halves memory; geometry is accurate to ~1e-5 mm).
TENSOR_DTYPE = np.float32
#: Length unit inside femtools.
UNIT = "mm"

#: Scale factors from a named unit to millimetres.
TO_MM = {"um": 1e-3, "mm": 1.0, "cm": 10.0, "dm": 100.0, "m": 1000.0}

#: Model axes: +y up, +z towards the viewer.
UP = np.array([0.0, 1.0, 0.0])
FORWARD = np.array([0.0, 0.0, 1.0])

#: Rotation taking OpenCV camera axes (+y down, +z forward) to model axes (+y up, +z to viewer).
OPENCV_TO_MODEL = np.diag([1.0, -1.0, -1.0])

#: Model-to-camera rotation of a face looking straight into an OpenCV camera: model +y (up) to
#: camera -y (image up), model +z (towards the viewer) to camera -z (towards the camera).
#: The same matrix as :data:`OPENCV_TO_MODEL` (the flip is its own inverse).
MODEL_TO_CAMERA_FACING = np.diag([1.0, -1.0, -1.0])


def opencv_to_model(points: np.ndarray) -> np.ndarray:
    """Convert ``(k, 3)`` points from OpenCV camera axes to model axes (same units)."""
    return np.asarray(points, dtype=np.float64) @ OPENCV_TO_MODEL.T


def model_to_opencv(points: np.ndarray) -> np.ndarray:
    """Inverse of :func:`opencv_to_model` (the conversion is its own inverse)."""
    return np.asarray(points, dtype=np.float64) @ OPENCV_TO_MODEL.T


def face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unnormalised face normals ``(m, 3)``; they point outwards for CCW faces."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
