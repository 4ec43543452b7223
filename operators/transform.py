# SPDX-License-Identifier: GPL-3.0-or-later
"""Engine trajectory -> the object's own transform channels (pure numpy, no bpy).

The engine moves the world-space rest body: at time t a rest point ``p`` (world space at the
first frame) is at ``x(t) + R(q(t)) (p - com0)``.  With ``M0`` the object's world matrix at the
first frame the world matrix at t is therefore::

    M(t) = T(x(t)) . R(q(t)) . T(-com0) . M0

Blender composes ``matrix_world = P . matrix_basis`` where ``P`` (parent, parent inverse,
constraints) is held fixed, and ``matrix_basis = T(location) . R(rotation) . S(scale)``.  So
``matrix_basis(t) = P^-1 . M(t)``; its translation is the location and its linear part divided
by the (constant) scale is the rotation, returned as a w, x, y, z quaternion.  This is exact
whenever ``P`` is a similarity (any parent without non-uniform scale); otherwise the rotation
is the nearest one (polar decomposition).
"""

from __future__ import annotations

import numpy as np

from ..elastic_anim import rotation


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """(k, 3, 3) rotation matrices -> (k, 4) unit quaternions w, x, y, z (w >= 0 branchwise)."""
    m = np.asarray(m, dtype=np.float64)
    k = len(m)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    best = np.argmax(diag, axis=1)
    q = np.empty((k, 4))
    # Shepperd's method: pick the largest of 4w^2, 4x^2, 4y^2, 4z^2 for stability.
    for case in range(4):
        sel = best == case
        if not np.any(sel):
            continue
        a = m[sel]
        if case == 0:
            s = 2.0 * np.sqrt(1.0 + tr[sel])
            q[sel] = np.stack([0.25 * s, (a[:, 2, 1] - a[:, 1, 2]) / s,
                               (a[:, 0, 2] - a[:, 2, 0]) / s, (a[:, 1, 0] - a[:, 0, 1]) / s], 1)
        elif case == 1:
            s = 2.0 * np.sqrt(np.maximum(1.0 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2], 1e-300))
            q[sel] = np.stack([(a[:, 2, 1] - a[:, 1, 2]) / s, 0.25 * s,
                               (a[:, 0, 1] + a[:, 1, 0]) / s, (a[:, 0, 2] + a[:, 2, 0]) / s], 1)
        elif case == 2:
            s = 2.0 * np.sqrt(np.maximum(1.0 + a[:, 1, 1] - a[:, 0, 0] - a[:, 2, 2], 1e-300))
            q[sel] = np.stack([(a[:, 0, 2] - a[:, 2, 0]) / s, (a[:, 0, 1] + a[:, 1, 0]) / s,
                               0.25 * s, (a[:, 1, 2] + a[:, 2, 1]) / s], 1)
        else:
            s = 2.0 * np.sqrt(np.maximum(1.0 + a[:, 2, 2] - a[:, 0, 0] - a[:, 1, 1], 1e-300))
            q[sel] = np.stack([(a[:, 1, 0] - a[:, 0, 1]) / s, (a[:, 0, 2] + a[:, 2, 0]) / s,
                               (a[:, 1, 2] + a[:, 2, 1]) / s, 0.25 * s], 1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def continuous_quats(q: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """Flip signs so consecutive quaternions (and the first vs ``reference``) stay close.

    ``q`` and ``-q`` are the same rotation, but linear interpolation between keys needs
    neighbours in the same hemisphere.
    """
    q = np.array(q, dtype=np.float64)
    if len(q) == 0:
        return q
    if reference is not None and np.dot(q[0], reference) < 0:
        q[0] = -q[0]
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    signs = np.where(dots < 0, -1.0, 1.0)
    q[1:] *= np.cumprod(signs)[:, None]
    return q


def nearest_rotation(m: np.ndarray) -> np.ndarray:
    """(k, 3, 3) -> closest proper rotations (polar decomposition via SVD)."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    return u @ vt


def basis_channels(m0: np.ndarray, parent: np.ndarray, scale: np.ndarray, com0: np.ndarray,
                   positions: np.ndarray, orientations: np.ndarray,
                   reference_quat: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Location and rotation_quaternion channels that realise the engine's trajectory.

    Args:
        m0: (4, 4) world matrix of the object at the first frame.
        parent: (4, 4) ``P = matrix_world . matrix_basis^-1`` (parent / parent inverse).
        scale: (3,) the object's (signed, non-zero) scale, kept constant.
        com0: (3,) world centre of mass at the first frame (m).
        positions: (k, 3) engine centre-of-mass positions (m, world).
        orientations: (k, 4) engine quaternions w, x, y, z about the centre of mass,
            relative to the first frame.
        reference_quat: optional (4,) quaternion the first key should stay near.

    Returns:
        ``(location (k, 3), rotation_quaternion (k, 4))`` for ``matrix_basis``.
    """
    positions = np.asarray(positions, dtype=np.float64)
    k = len(positions)
    world = np.zeros((k, 4, 4))
    rot = rotation.to_matrices(orientations)
    world[:, :3, :3] = rot
    # T(x) R T(-c0): translation x - R c0.
    world[:, :3, 3] = positions - np.einsum("kij,j->ki", rot, np.asarray(com0, dtype=np.float64))
    world[:, 3, 3] = 1.0
    world = world @ np.asarray(m0, dtype=np.float64)
    basis = np.linalg.inv(np.asarray(parent, dtype=np.float64)) @ world
    location = basis[:, :3, 3].copy()
    linear = basis[:, :3, :3] / np.asarray(scale, dtype=np.float64)[None, None, :]
    quats = matrix_to_quat(nearest_rotation(linear))
    return location, continuous_quats(quats, reference_quat)
