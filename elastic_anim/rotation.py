"""Quaternion helpers (w, x, y, z order, unit quaternions, rotations of world vectors).

The one quaternion module of the engine: every quaternion -> matrix conversion goes
through :func:`to_matrix` (one, (4,) -> (3, 3)) or :func:`to_matrices` ((B, 4) -> (B, 3, 3)).
Angles are in radians, angular velocities in rad/s.
"""

from __future__ import annotations

import numpy as np

#: below this rotation angle [rad] sin(angle / 2) / angle is taken from its series
SMALL_ANGLE = 1e-8


def normalize(q: np.ndarray) -> np.ndarray:
    """(..., 4) -> (..., 4) unit quaternions; w made non-negative is NOT done (keeps continuity)."""
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a*b of (..., 4) arrays, broadcast -> (..., 4) (rotation b first,
    then a)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def to_matrix(q) -> np.ndarray:
    """(4,) unit quaternion -> (3, 3) rotation matrix (acts on column vectors).

    Takes a numpy array or a sequence of four Python floats (the fast path of the contact
    right-hand side passes ``y.tolist()`` slices: scalar arithmetic on floats is cheaper than
    on numpy scalars).
    """
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def from_rotation_vector(rv: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors (axis * angle, rad) -> (..., 4) unit quaternions."""
    rv = np.asarray(rv, dtype=np.float64)
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle, with its limit 1/2 at angle -> 0 (series keeps it smooth)
    small = angle < SMALL_ANGLE
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle * angle / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), rv * k], axis=-1)


def tangent_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors e1, e2 (3,) spanning the plane perpendicular to the unit ``normal``
    (3,), with e1 x e2 = normal; deterministic (the helper axis is the one least along it)."""
    helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def to_matrices(q: np.ndarray) -> np.ndarray:
    """(B, 4) quaternions w, x, y, z (normalised here) -> (B, 3, 3) rotation matrices."""
    q = normalize(np.asarray(q, dtype=np.float64).reshape(-1, 4))
    w, x, y, z = q.T
    m = np.empty((len(q), 3, 3))
    m[:, 0, 0] = 1 - 2 * (y * y + z * z)
    m[:, 0, 1] = 2 * (x * y - w * z)
    m[:, 0, 2] = 2 * (x * z + w * y)
    m[:, 1, 0] = 2 * (x * y + w * z)
    m[:, 1, 1] = 1 - 2 * (x * x + z * z)
    m[:, 1, 2] = 2 * (y * z - w * x)
    m[:, 2, 0] = 2 * (x * z - w * y)
    m[:, 2, 1] = 2 * (y * z + w * x)
    m[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def omega_from_qdot(q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """World angular velocity (..., 3) rad/s from dq/dt = 0.5 [0, omega] q:
    omega = 2 (dq/dt q*)_vec, for (..., 4) q and dq/dt."""
    conj = np.asarray(q, dtype=np.float64) * np.array([1.0, -1.0, -1.0, -1.0])
    return 2.0 * multiply(qdot, conj)[..., 1:4]
