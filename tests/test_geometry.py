"""Rotations, quaternions, rigid transforms and batched Kabsch."""
import numpy as np
import pytest

from grasplib import geometry as g


def test_quaternion_known_rotations():
    # 90 degrees about z: [cos45, 0, 0, sin45]
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    R = g.quat_to_matrix(q)
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(g.quat_to_matrix([1, 0, 0, 0]), np.eye(3))
    # 180 degrees about x
    assert np.allclose(g.quat_to_matrix([0, 1, 0, 0]), np.diag([1, -1, -1]))


def test_quaternion_round_trip_batched(rng):
    q = g.quat_normalize(rng.standard_normal((50, 4)))
    R = g.quat_to_matrix(q)
    assert R.shape == (50, 3, 3)
    q2 = g.matrix_to_quat(R)
    assert np.allclose(q, q2, atol=1e-12)
    assert np.all(q2[:, 0] >= 0)
    assert np.allclose(g.quat_to_matrix(q2), R)
    # -q is the same rotation
    assert np.allclose(g.quat_to_matrix(-q), R)


def test_quaternion_nd_shapes(rng):
    q = rng.standard_normal((2, 5, 4))
    assert g.quat_to_matrix(q).shape == (2, 5, 3, 3)
    assert g.matrix_to_quat(g.quat_to_matrix(q)).shape == (2, 5, 4)


def test_pose_matrix_invert_transform(rng):
    R = g.random_rotation(rng, 7)
    t = rng.standard_normal((7, 3))
    T = g.pose_matrix(t, R)
    assert np.all(g.is_rigid(T))
    Ti = g.invert_rigid(T)
    assert np.allclose(T @ Ti, np.eye(4))
    x = rng.standard_normal((7, 11, 3))
    y = g.transform_points(T, x)
    assert np.allclose(y[3], x[3] @ R[3].T + t[3])
    assert np.allclose(g.transform_points(Ti, y), x)
    # one set of points under a batch of transforms
    y2 = g.transform_points(T, x[0])
    assert y2.shape == (7, 11, 3) and np.allclose(y2[2], x[0] @ R[2].T + t[2])
    # quaternion form
    q = g.matrix_to_quat(R[0])
    assert np.allclose(g.pose_matrix(t[0], q), T[0])
    p, q2 = g.pose_parts(T[0])
    assert np.allclose(p, t[0]) and np.allclose(q2, q)
    # single point
    assert np.allclose(g.transform_points(T[0], x[0, 0]), x[0, 0] @ R[0].T + t[0])


def test_is_rigid_rejects():
    T = np.eye(4)
    assert g.is_rigid(T)
    T2 = np.diag([1.0, 1.0, -1.0, 1.0])  # reflection
    assert not g.is_rigid(T2)
    T3 = np.eye(4) * 2
    T3[3, 3] = 1
    assert not g.is_rigid(T3)


def test_random_rotation_proper_and_uniformish(rng):
    R = g.random_rotation(rng, 4000)
    assert np.allclose(np.linalg.det(R), 1)
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12)
    # Haar: the image of a fixed axis is uniform on the sphere, mean ~ 0
    z = R[:, :, 2]
    assert np.all(np.abs(z.mean(axis=0)) < 0.05)
    assert g.random_rotation(rng).shape == (3, 3)


def test_kabsch_recovers_batched(rng):
    R = g.random_rotation(rng, 200)
    t = rng.standard_normal((200, 3))
    A = rng.standard_normal((200, 5, 3))
    B = np.matmul(A, np.swapaxes(R, 1, 2)) + t[:, None]
    R2, t2 = g.kabsch(A, B)
    assert np.allclose(R2, R, atol=1e-9)
    assert np.allclose(t2, t, atol=1e-9)


def test_kabsch_never_reflection(rng):
    A = rng.standard_normal((500, 4, 3))
    B = A.copy()
    B[..., 0] *= -1  # a mirror image: best orthogonal map is a reflection
    B += rng.standard_normal(B.shape) * 0.1
    R, t = g.kabsch(A, B)
    assert np.allclose(np.linalg.det(R), 1)
    # and three points (always planar) are still matched exactly
    R0 = g.random_rotation(rng, 100)
    A3 = rng.standard_normal((100, 3, 3))
    B3 = np.matmul(A3, np.swapaxes(R0, 1, 2))
    R3, t3 = g.kabsch(A3, B3)
    assert np.allclose(R3, R0, atol=1e-8) and np.allclose(t3, 0, atol=1e-9)


def test_kabsch_weights_and_noise(rng):
    R = g.random_rotation(rng)
    A = rng.standard_normal((30, 3))
    B = A @ R.T + [1, 2, 3]
    B[0] += 100  # an outlier with zero weight
    w = np.ones(30)
    w[0] = 0
    R2, t2 = g.kabsch(A, B, weights=w)
    assert np.allclose(R2, R) and np.allclose(t2, [1, 2, 3])


def test_kabsch_shape_errors():
    with pytest.raises(ValueError):
        g.kabsch(np.zeros((3, 3)), np.zeros((4, 3)))


def test_angle_between_accuracy():
    e = 1e-9
    assert np.isclose(g.angle_between([1, 0, 0], [1, e, 0]), e, rtol=1e-6)
    assert np.isclose(g.angle_between([1, 0, 0], [-1, e, 0]), np.pi - e, rtol=1e-12)
    assert np.isclose(g.angle_between([1, 0, 0], [0, 3, 0]), np.pi / 2)
    assert np.isclose(g.angle_between([0, 0, 0], [0, 3, 0]), np.pi / 2)


def test_rotation_angle_and_skew(rng):
    ang = 0.7
    q = [np.cos(ang / 2), np.sin(ang / 2), 0, 0]
    assert np.isclose(g.rotation_angle(g.quat_to_matrix(q)), ang)
    a, b = rng.standard_normal((2, 3))
    assert np.allclose(g.skew(a) @ b, np.cross(a, b))


def test_axis_angle_and_quat_multiply(rng):
    R = g.axis_angle_matrix([0, 0, 2.0], np.pi / 2)
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])
    axes = rng.standard_normal((10, 3))
    ang = rng.uniform(0, np.pi, 10)
    Rs = g.axis_angle_matrix(axes, ang)
    assert np.allclose(g.rotation_angle(Rs), ang)
    q1, q2 = rng.standard_normal((2, 10, 4))
    prod = g.quat_multiply(q1, q2)
    assert np.allclose(g.quat_to_matrix(prod), g.quat_to_matrix(q1) @ g.quat_to_matrix(q2))
