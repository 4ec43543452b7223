"""Quaternion helpers against scipy's Rotation (x, y, z, w order there) and closed forms."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from elastic_anim import rotation as rot


def to_scipy(q):
    """(..., 4) w, x, y, z -> scipy Rotation."""
    q = np.asarray(q)
    return Rotation.from_quat(np.concatenate([q[..., 1:], q[..., :1]], axis=-1))


def random_quats(n, seed=0):
    return rot.normalize(np.random.default_rng(seed).normal(size=(n, 4)))


def test_normalize_unit_and_direction():
    q = np.random.default_rng(1).normal(size=(7, 4)) * 3.0
    u = rot.normalize(q)
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(u * np.linalg.norm(q, axis=1, keepdims=True), q, rtol=1e-14)
    # the sign of w is kept (continuity of a quaternion path)
    assert rot.normalize([-2.0, 0.0, 0.0, 0.0])[0] == -1.0


def test_to_matrix_and_to_matrices_match_scipy():
    q = random_quats(50)
    expect = to_scipy(q).as_matrix()
    np.testing.assert_allclose(rot.to_matrices(q), expect, rtol=0, atol=1e-14)
    for qi, m in zip(q, expect):
        np.testing.assert_allclose(rot.to_matrix(qi), m, rtol=0, atol=1e-14)
        np.testing.assert_allclose(rot.to_matrix(qi.tolist()), m, rtol=0, atol=1e-14)
    # to_matrices normalises its input
    np.testing.assert_allclose(rot.to_matrices(5.0 * q), expect, rtol=0, atol=1e-14)


def test_closed_form_matrices():
    np.testing.assert_array_equal(rot.to_matrix([1.0, 0.0, 0.0, 0.0]), np.eye(3))
    c = np.sqrt(0.5)
    quarter_z = rot.to_matrix([c, 0.0, 0.0, c])              # 90 degrees about +z
    np.testing.assert_allclose(quarter_z @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    half_x = rot.to_matrix([0.0, 1.0, 0.0, 0.0])             # 180 degrees about +x
    np.testing.assert_allclose(half_x, np.diag([1.0, -1.0, -1.0]), atol=1e-15)


def test_multiply_composes_like_scipy():
    a, b = random_quats(20, 2), random_quats(20, 3)
    ab = rot.multiply(a, b)
    np.testing.assert_allclose(rot.to_matrices(ab), (to_scipy(a) * to_scipy(b)).as_matrix(),
                               rtol=0, atol=1e-14)
    # rotation b first, then a; broadcasting of a single quaternion
    np.testing.assert_allclose(rot.to_matrices(rot.multiply(a[0], b)),
                               rot.to_matrix(a[0]) @ rot.to_matrices(b), rtol=0, atol=1e-14)
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(rot.multiply(identity, a), a)


@pytest.mark.parametrize("scale", [1.0, 1e-3, 1e-9, 0.0])
def test_from_rotation_vector_matches_scipy(scale):
    rv = np.random.default_rng(4).normal(size=(30, 3)) * scale
    q = rot.from_rotation_vector(rv)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rot.to_matrices(q), Rotation.from_rotvec(rv).as_matrix(),
                               rtol=0, atol=1e-14)
    np.testing.assert_allclose(q[:, 0], np.cos(0.5 * np.linalg.norm(rv, axis=1)), atol=1e-15)


def test_from_rotation_vector_closed_form():
    q = rot.from_rotation_vector([0.0, 0.0, np.pi])
    np.testing.assert_allclose(q, [0.0, 0.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_array_equal(rot.from_rotation_vector(np.zeros(3)), [1.0, 0.0, 0.0, 0.0])


def test_omega_from_qdot_inverts_the_kinematics():
    q = random_quats(25, 5)
    omega = np.random.default_rng(6).normal(size=(25, 3))
    # dq/dt = 0.5 [0, omega] q (world angular velocity)
    qdot = 0.5 * rot.multiply(np.concatenate([np.zeros((25, 1)), omega], axis=1), q)
    np.testing.assert_allclose(rot.omega_from_qdot(q, qdot), omega, rtol=0, atol=1e-14)
    # against a finite rotation over a short time, with scipy
    h = 1e-6
    q1 = rot.multiply(rot.from_rotation_vector(omega[0] * h), q[0])
    rel = to_scipy(q1) * to_scipy(q[0]).inv()
    np.testing.assert_allclose(rel.as_rotvec() / h, omega[0], rtol=1e-6)
    np.testing.assert_allclose(rot.omega_from_qdot(q[0], (q1 - q[0]) / h), omega[0], rtol=1e-5)
