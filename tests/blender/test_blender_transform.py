"""operators/transform.py: quaternion helpers and channel solve (numpy, installed copy).

Quaternion -> matrix is the engine's ``rotation.to_matrices``."""

import importlib

import numpy as np

from blender_helpers import EXT_MODULE


def _tf():
    return importlib.import_module(EXT_MODULE + ".operators.transform")


def _to_matrices():
    return importlib.import_module(EXT_MODULE + ".elastic_anim.rotation").to_matrices


def test_quaternion_round_trip_and_continuity(ext):
    tf, to_matrices = _tf(), _to_matrices()
    rng = np.random.default_rng(1)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    back = tf.matrix_to_quat(to_matrices(q))
    assert np.allclose(np.abs(np.einsum("ij,ij->i", q, back)), 1.0, atol=1e-12)
    path = np.array([[np.cos(a / 2), 0, 0, np.sin(a / 2)] for a in np.linspace(0, 12, 300)])
    flipped = path * np.where(np.arange(300) % 3 == 0, -1.0, 1.0)[:, None]
    cont = tf.continuous_quats(flipped, reference=path[0])
    assert np.allclose(cont, path)


def test_basis_channels_reproduce_world_motion(ext):
    tf, to_matrices = _tf(), _to_matrices()
    rng = np.random.default_rng(2)
    parent = np.eye(4)
    parent[:3, :3] = 1.7 * to_matrices(rng.normal(size=(1, 4)))[0]
    parent[:3, 3] = [1.0, -2.0, 0.5]
    scale = np.array([0.5, 2.0, -1.0])
    basis0 = np.eye(4)
    basis0[:3, :3] = to_matrices(rng.normal(size=(1, 4)))[0] * scale
    basis0[:3, 3] = [0.3, 0.2, 4.0]
    m0 = parent @ basis0
    com0 = np.array([0.7, -0.1, 3.0])
    pos = com0 + rng.normal(size=(50, 3))
    quats = rng.normal(size=(50, 4))
    loc, rot = tf.basis_channels(m0, parent, scale, com0, pos, quats)
    for k in range(50):
        basis = np.eye(4)
        basis[:3, :3] = to_matrices(rot[k:k + 1])[0] * scale
        basis[:3, 3] = loc[k]
        world = parent @ basis
        # The rest centre of mass lands on the engine's position, rotated as the engine says.
        com_local = np.linalg.solve(m0, np.append(com0, 1.0))
        assert np.allclose((world @ com_local)[:3], pos[k], atol=1e-10)
        r = to_matrices(quats[k:k + 1])[0]
        assert np.allclose(world[:3, :3], r @ m0[:3, :3], atol=1e-10)
