"""The day-one conventions (femtools.conventions) hold and are self-consistent."""

import numpy as np
import pytest

from femtools import conventions as C


def test_dtypes_and_unit():
    assert C.VERTEX_DTYPE is np.float64
    assert C.FACE_DTYPE is np.int64
    assert C.TENSOR_DTYPE is np.float32
    assert C.UNIT == "mm"


def test_axes_right_handed_y_up_z_forward():
    x = np.cross(C.UP, C.FORWARD)
    # right-handed with +y up and +z towards the viewer: +x = y cross z
    np.testing.assert_allclose(x, [1.0, 0.0, 0.0])


def test_unit_factors_to_mm():
    # the loaders scale by these (BFM 2009 in micrometres, ICT-FaceKit in centimetres)
    assert C.TO_MM == {"um": 1e-3, "mm": 1.0, "cm": 10.0, "dm": 100.0, "m": 1000.0}


def test_opencv_conversion_flips_y_and_z_and_is_involution():
    p = np.array([[1.0, 2.0, 3.0]])
    q = C.opencv_to_model(p)
    np.testing.assert_allclose(q, [[1.0, -2.0, -3.0]])
    np.testing.assert_allclose(C.model_to_opencv(q), p)
    # a point in front of an OpenCV camera (z > 0) lies at negative model z (away from viewer)
    assert C.opencv_to_model(np.array([[0, 0, 500.0]]))[0, 2] < 0


def test_ccw_face_normal_points_out():
    # a triangle in the z=0 plane, CCW seen from +z (the viewer): normal must be +z
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    n = C.face_normals(V, np.array([[0, 1, 2]]))
    assert n[0, 2] > 0


def test_model_to_camera_facing_is_a_rotation_that_turns_the_face_to_the_camera():
    R = C.MODEL_TO_CAMERA_FACING
    np.testing.assert_allclose(R @ R.T, np.eye(3))
    assert np.linalg.det(R) == pytest.approx(1.0)
    # model up (+y) is image up (camera -y: OpenCV +y points down the image)
    np.testing.assert_allclose(R @ C.UP, [0.0, -1.0, 0.0])
    # model +z (towards the viewer) points back towards the camera (camera -z)
    np.testing.assert_allclose(R @ C.FORWARD, [0.0, 0.0, -1.0])
    # applying the facing rotation equals the documented OpenCV/model axis conversion
    p = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(p @ R.T, C.model_to_opencv(p))
