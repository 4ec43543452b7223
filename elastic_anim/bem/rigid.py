"""Rigid modes, their removal, and the inertia-relief body load of a free body.

Nodal vectors are flattened (3n,) = node-major (u_0x, u_0y, u_0z, u_1x, ...). ``c`` is the
centroid of the enclosed volume (the centre of mass of a uniform body).

Rigid-mode removal keeps, to first order, the centroid of the enclosed volume
(``∫_S (x - c)(u·n) dS = 0``) and the volume-mean rotation (``∫_V curl u dV = ∫_S n × u dS = 0``),
both exact surface integrals for linear elements.

Inertia relief: a load with resultant force F and moment M (about c) is balanced by the
d'Alembert body force of the rigid acceleration it causes, b(x) = b0 + beta × (x - c) [N/m^3],
b0 = -F / V, beta = -J^-1 M, J = ∫ (|x-c|^2 I - (x-c)(x-c)^T) dV. Its effect is added through
closed-form particular solutions of Navier's equation (x relative to c, E = 1 Pa):

    uniform b0:      u = -|x|^2 b0 / (8 mu + 2 lambda)
    b = beta × x:    u = -|x|^2 (beta × x) / (10 mu)
"""

from __future__ import annotations

import numpy as np

from ..mesh import mass_properties
from .geometry import face_normals_areas, vertex_normals


def _cross_matrix(w: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) with [w]_x v = w × v."""
    z = np.zeros(w.shape[:-1])
    return np.stack([np.stack([z, -w[..., 2], w[..., 1]], -1),
                     np.stack([w[..., 2], z, -w[..., 0]], -1),
                     np.stack([-w[..., 1], w[..., 0], z], -1)], -2)


def _to_nodes(f: np.ndarray, n: int, per_slot: np.ndarray) -> np.ndarray:
    """Sum (F, 3 corners, a, b) per-corner blocks into (n, a, b) nodal blocks (bincount)."""
    tail = per_slot.shape[2:]
    flat = per_slot.reshape(f.size, -1)
    out = np.stack([np.bincount(f.ravel(), weights=flat[:, k], minlength=n)
                    for k in range(flat.shape[1])], axis=1)
    return out.reshape((n,) + tail)


class RigidBody:
    """Volume properties and rigid-mode operators of a closed surface.

    Args: v (n, 3) vertices [m], f (F, 3) outward triangles (validated by ``as_mesh``).

    Attributes: volume [m^3], centre (3,) [m], inertia (3, 3) [m^5] per unit density,
    x (n, 3) [m] vertices relative to the centre, vertex_normals (n, 3), first_moment (n, 3)
    [m^3], functionals (6, 3n) [m^2] (the rigid-mode functionals of the module doc), modes
    (3n, 6), mode_functionals (6, 6) = functionals @ modes, nodal_area (n,) [m^2].
    """

    def __init__(self, v: np.ndarray, f: np.ndarray):
        n = len(v)
        self.n = n
        vol, c, s2 = mass_properties(v, f)
        self.volume = vol                                   # [m^3]
        self.centre = c                                     # (3,) [m]
        self.inertia = np.trace(s2) * np.eye(3) - s2        # (3, 3) [m^5], per unit density
        x = v - c
        self.x = x                                          # (n, 3) relative to the centroid
        self.vertex_normals = vertex_normals(v, f)          # (n, 3)
        normals, areas = face_normals_areas(v, f)
        # g[e, b] = sum_a M^e_ab x_a  (consistent mass of a linear triangle: A/12 (1 + d_ab))
        g = corner_first_moments(x, f, areas)                                      # (F, 3, 3)
        self.first_moment = _to_nodes(f, n, g[:, :, :, None])[:, :, 0]  # ∫ N_b x dS (n, 3)
        trans = g[:, :, :, None] * normals[:, None, None, :]                       # (F,3,i,j)
        rot = (areas / 3.0)[:, None, None, None] * _cross_matrix(normals)[:, None]
        rot = np.broadcast_to(rot, (len(f), 3, 3, 3))
        lt = _to_nodes(f, n, trans)                         # (n, i, j)
        lr = _to_nodes(f, n, rot)
        self.functionals = np.concatenate([lt.transpose(1, 0, 2).reshape(3, 3 * n),
                                           lr.transpose(1, 0, 2).reshape(3, 3 * n)])  # (6, 3n)
        self.modes = rigid_modes(x)                         # (3n, 6)
        self.mode_functionals = self.functionals @ self.modes   # (6, 6)
        self.nodal_area = _to_nodes(f, n, np.broadcast_to(
            (areas / 3.0)[:, None, None], (len(f), 3, 1)))[:, 0]    # (n,) [m^2]

    def remove_rigid(self, u: np.ndarray) -> np.ndarray:
        """Remove the rigid component of nodal fields u (3n,) or (3n, k) (see module doc)."""
        coef = np.linalg.solve(self.mode_functionals, self.functionals @ u)
        return u - self.modes @ coef

    def load_operator(self) -> np.ndarray:
        """(6, 3n) map from nodal tractions [Pa] to (b0, beta) of the balancing body force."""
        return balancing_load(self.nodal_area, self.first_moment, self.volume, self.inertia)

    def particular_fields(self, nu: float) -> tuple[np.ndarray, np.ndarray]:
        """Nodal displacement [m] and traction [Pa] (each (3n, 6)) of the particular solutions
        for unit b0 (columns 0-2) and unit beta (columns 3-5), E = 1 Pa."""
        return particular_solutions(self.x, self.vertex_normals, nu)


def balancing_load(area: np.ndarray, first_moment: np.ndarray, volume: float,
                   inertia: np.ndarray) -> np.ndarray:
    """(6, 3m) map from m traction nodes [Pa] to (b0, beta) of the balancing body force.

    Args: area (m,) [m^2] = ∫ N_c dS of each traction node, first_moment (m, 3) [m^3] =
    ∫ N_c (x - centre) dS, volume [m^3], inertia (3, 3) [m^5] per unit density.
    """
    m = len(area)
    force = np.kron(area[None, :], np.eye(3))                      # (3, 3m): F = ∫ t dS
    moment = _cross_matrix(first_moment).transpose(1, 0, 2).reshape(3, 3 * m)
    return np.concatenate([-force / volume, -np.linalg.inv(inertia) @ moment])


def corner_first_moments(x: np.ndarray, f: np.ndarray, areas: np.ndarray) -> np.ndarray:
    """(F, 3 corners, 3) ∫_e N_a x dS of each face corner (consistent mass A/12 (1 + d_ab))."""
    return (areas[:, None, None] / 12.0) * (x[f].sum(axis=1)[:, None, :] + x[f])


def particular_solutions(x: np.ndarray, nrm: np.ndarray, nu: float) -> tuple[np.ndarray, np.ndarray]:
    """Displacement [m] and traction [Pa] (each (3p, 6)) at points x (p, 3) (relative to the
    centroid) with normals nrm (p, 3) of the particular solutions for unit b0 (columns 0-2)
    and unit beta (columns 3-5), E = 1 Pa (see the module doc)."""
    p = len(x)
    mu = 1.0 / (2.0 * (1.0 + nu))
    lam = nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    r2 = np.einsum("ij,ij->i", x, x)
    up = np.zeros((p, 3, 6))
    tp = np.zeros((p, 3, 6))
    alpha = -1.0 / (8.0 * mu + 2.0 * lam)
    cr = -1.0 / (10.0 * mu)
    xn = np.einsum("ij,ij->i", x, nrm)
    for k in range(3):
        b = np.zeros(3)
        b[k] = 1.0
        up[:, :, k] = alpha * r2[:, None] * b
        # sigma = 2 lam alpha (b.x) I + 2 mu alpha (b x^T + x b^T)
        tp[:, :, k] = (2 * lam * alpha * x[:, k])[:, None] * nrm \
            + 2 * mu * alpha * (b[None, :] * xn[:, None] + x * nrm[:, k:k + 1])
        w = np.cross(b, x)                                            # beta × x
        up[:, :, 3 + k] = cr * r2[:, None] * w
        wn = np.einsum("ij,ij->i", w, nrm)
        tp[:, :, 3 + k] = 2 * mu * cr * (w * xn[:, None] + x * wn[:, None])
    return up.reshape(3 * p, 6), tp.reshape(3 * p, 6)


def rigid_modes(x: np.ndarray) -> np.ndarray:
    """(3n, 6) translations e_k and rotations e_k × x of points x (n, 3)."""
    n = len(x)
    modes = np.zeros((n, 3, 6))
    for k in range(3):
        modes[:, k, k] = 1.0
        e = np.zeros(3)
        e[k] = 1.0
        modes[:, :, 3 + k] = np.cross(e, x)
    return modes.reshape(3 * n, 6)
