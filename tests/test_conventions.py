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


def test_unit_conversion():
    np.testing.assert_allclose(C.to_mm([1.0], "cm"), [10.0])
    np.testing.assert_allclose(C.to_mm([2500.0], "um"), [2.5])
    np.testing.assert_allclose(C.to_mm([0.2], "m"), [200.0])
    with pytest.raises(ValueError, match="unknown unit"):
        C.to_mm([1.0], "furlong")


def test_tensor_flattening_is_row_major_xyz():
    V = np.arange(12.0).reshape(4, 3)
    x = C.flatten_vertices(V)
    np.testing.assert_array_equal(x[:6], [0, 1, 2, 3, 4, 5])  # x0 y0 z0 x1 y1 z1
    np.testing.assert_array_equal(C.unflatten_vertices(x), V)
    T = np.zeros((2, 3, 4, 3))
    assert C.flatten_vertices(T).shape == (2, 3, 12)
    with pytest.raises(ValueError):
        C.unflatten_vertices(np.zeros(7))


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
