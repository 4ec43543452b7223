"""The two contact force laws, for a batch of members: the paper's equation (1) and RIGID.

PAPER (``ContactForce``, bit-identical to the paper's model):

    m x'' = kappa * V * F_hat  -  R * x'  +  m g  -  c_air * x'              (1)

* ``V`` (m^3): volume of the undeformed body (rest mesh at the current pose) inside the
  collider, from exact clipping (``penetration.LocalClip.clip_batch``).
* ``F_hat``: unit vector from the centroid of that volume to the centre of mass; with
  ``arm`` = centre of mass - centroid the push is ``kappa V arm / |arm|``, summed over the
  colliders, optionally tilted about two axes tangent to the collider
  (``ContactParams.tilt``, a refit control).
* ``kappa`` (N/m^3) and ``R`` (N s/m): the per-bounce constants the refit changes; R acts
  only while V > 0. ``c_air`` (N s/m): a constant linear drag, never refit. ``g`` (m/s^2).
* Rotation is kinematic (the paper's rolling): omega = n x v_t / rho, with n the normal of
  the collider holding most of V and rho the distance from the centre of mass to the
  contact patch (the centroid projected on the plane); dq/dt = [0, omega] q / 2.

The state of one member is y = [x (3) m, v (3) m/s, q (4) w,x,y,z]; a batch is Y (B,10).

RIGID (``RigidContactForce``): per collider the push kappa V acts along the collider's
normal n at the centroid c of the penetrating volume (a torque (c - x) x F about the centre
of mass); R damps the normal velocity v_n of the body at c; Coulomb friction acts against
its tangential slip v_t there with |F_t| = mu N tanh(m_eff |v_t| / (tau mu N)) (N the normal
force, never negative; ``FRICTION_RELAXATION``): mu N while it slides, viscous as the slip
stops, so it only removes energy. Rotation is dynamic: the state carries the world angular momentum L (3)
kg m^2/s, omega = R I^-1 R^T L with I the rest mesh's inertia about its centre of mass, and
dL/dt is the torque. State y = [x (3), v (3), q (4), L (3)], a batch Y (B,13).

Mesh colliders (``mesh_collider.MeshCollider``; their clip gives volume, centroid and the
area-weighted outward normal of the collider surface inside the body): RIGID pushes along
that normal at the centroid (the plane's law with a per-pose normal; exactly conservative
where the surface inside the body is flat, as on a plane); PAPER keeps kappa V F_hat toward
the centre of mass and rolls about that normal (``ContactForce._mesh_call``). The colliders'
pushes add up, each with its own damping and friction (RIGID).

A single simulation is a batch of one (RIGID on planes: the same law in Python floats,
``rigid_one``, without numpy's per-call cost); the refit's derivatives integrate a reference
member and its perturbations together (``contact.integrate_contact``). Flight (V = 0) is in closed
form in ``flight``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .. import rotation as rot
from .rigid_kernel import CompiledPlaneLaw
from .rigid_one import Scalars, rigid_one
from .state import ContactParams

#: Lengths below this fraction of the body size count as zero (a rolling radius, an arm).
LENGTH_FLOOR = 1e-12
#: RIGID friction relaxes the slip of the contact point with the time constant
#: tau = FRICTION_RELAXATION * sqrt(m / (kappa size^2)) (a fraction of the contact's own time
#: scale) below the Coulomb cap: |F_t| = mu N tanh(m_eff |v_t| / (tau mu N)), m_eff the body's
#: effective mass for a push at that point along the slip. It opposes the slip (never adds
#: energy), never exceeds mu N, and is smooth where sliding turns to rolling: a plain
#: min(mu N, m_eff |v_t| / tau) has a kink there that the contact's steps retry across (a
#: third more steps per rolling contact). Its rate 1/tau stays within the explicit steps the
#: contact takes anyway.
FRICTION_RELAXATION = 0.5
#: State sizes of the two models: [x, v, q] and [x, v, q, L].
PAPER_STATE = 10
RIGID_STATE = 13


def _qdot_table() -> np.ndarray:
    """(12, 4): dq/dt = 0.5 [0, omega] q as a linear map of the products omega_j q_k."""
    table = np.zeros((3, 4, 4))
    w, x, y, z = 0, 1, 2, 3
    for out, items in {0: [(0, x, -1), (1, y, -1), (2, z, -1)], 1: [(0, w, 1), (1, z, 1), (2, y, -1)],
                       2: [(1, w, 1), (2, x, 1), (0, z, -1)], 3: [(2, w, 1), (0, y, 1), (1, x, -1)]}.items():
        for j, k, c in items:
            table[j, k, out] += 0.5 * c
    return table.reshape(12, 4)


QDOT_TABLE = _qdot_table()


def _dot(a: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Row-wise dot products (B,) of a (B,3) with n (3,) or (B,3)."""
    return a @ n if n.ndim == 1 else (a * n).sum(axis=1)


def _rows_cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (B,3) arrays -> (B,3) (np.cross costs more per call)."""
    return a[:, _NEXT] * b[:, _PREV] - a[:, _PREV] * b[:, _NEXT]


_NEXT, _PREV = [1, 2, 0], [2, 0, 1]


class ContactForce:
    """dY/dt of equation (1) plus kinematic rolling for B members in contact.

    Args:
        model: the ``BounceModel`` (mass, gravity, air drag, colliders, size).
        params: B ``ContactParams``, one per member (kappa, R, tilt).
        dominant: index of the collider whose normal turns the body while no collider
            holds volume (the one the contact started on).
        clippers: one ``LocalClip`` per collider (the faces near it).

    ``self(Y)`` maps Y (B,10) to dY/dt (B,10); ``self.volume`` (B,) is the total V (m^3)
    of the last evaluation.
    """

    def __init__(self, model, params: Sequence[ContactParams], dominant: int, clippers):
        self.inv_mass = 1.0 / model.mass
        self.kappa = np.array([p.kappa for p in params])
        self.gravity = model.gravity
        #: Velocity damping rates (B,1) 1/s: R + c_air in contact, c_air alone otherwise.
        self.contact_drag = ((np.array([p.damping for p in params]) + model.air_drag) * self.inv_mass)[:, None]
        self.air_drag_rate = np.full((len(params), 1), model.air_drag * self.inv_mass)
        self.floor = LENGTH_FLOOR * model.size
        self.dominant = dominant
        self.clippers = clippers
        self.is_plane = list(model.is_plane)
        #: Any mesh collider takes the general path (``_mesh_call``); planes alone keep
        #: the published arithmetic, bit for bit.
        self.general = not all(self.is_plane)
        unused = np.zeros(3)
        self.normals = np.array([c.normal if p else unused for c, p in zip(model.colliders, self.is_plane)])
        self.points = np.array([c.point if p else unused for c, p in zip(model.colliders, self.is_plane)])
        n0 = self.normals[0]
        #: V @ cross_normal = n0 x V for rows V (B,3): the rolling axis on a single collider.
        self.cross_normal = np.array([[0.0, -n0[2], n0[1]], [n0[2], 0.0, -n0[0]], [-n0[1], n0[0], 0.0]]).T
        self.tilts = [self._tilt_matrices(c.normal, params) if p else None
                      for c, p in zip(model.colliders, self.is_plane)]
        self.tilt = tilt_vectors(params)
        self.volume = np.zeros(len(params))

    @staticmethod
    def _tilt_matrices(normal: np.ndarray, params) -> np.ndarray | None:
        """(B,3,3) rotations of F_hat by each member's tilt about ``normal``'s tangents, or None."""
        if all(p.tilt == (0.0, 0.0) for p in params):
            return None
        e1, e2 = rot.tangent_basis(normal)
        return np.array([rot.to_matrix(rot.from_rotation_vector(p.tilt[0] * e1 + p.tilt[1] * e2))
                         for p in params])

    def __call__(self, Y: np.ndarray, touching: bool | None = None) -> np.ndarray:
        """dY/dt (B,10) at states Y (B,10).

        The contact-only terms (damping, the rolling radius) switch for every member
        together, as member 0 does (or as ``touching`` says): a member switching on its own
        inside a shared step would make the members' differences jump, not vary smoothly.
        """
        B = len(Y)
        X, V, Q = Y[:, 0:3], Y[:, 3:6], Y[:, 6:10]
        Q = Q / np.sqrt((Q * Q).sum(axis=1))[:, None]
        # One member (a plain simulation) takes the scalar-float matrix: cheaper than arrays.
        R = rot.to_matrix(Q[0].tolist())[None] if B == 1 else rot.to_matrices(Q)
        if self.general:
            return self._mesh_call(R, X, V, Q, touching)
        force, volume, best, centroid = self._push(R, X)
        self.volume = volume
        if touching is None:
            touching = bool(volume[0] > 0.0)
        # One collider: its normal (3,) for every member; several: each member's (B,3).
        n, point = (self.normals[0], self.points[0]) if best is None else (self.normals[best], self.points[best])
        if touching:
            drag = self.contact_drag
            d = X - centroid + _dot(centroid - point, n)[:, None] * n      # to the contact patch
            rho = np.sqrt((d * d).sum(axis=1))
            if (rho <= self.floor).any():
                rho = np.where(rho > self.floor, rho, np.maximum(_dot(X - point, n), self.floor))
        else:
            drag = self.air_drag_rate
            rho = np.maximum(_dot(X - point, n), self.floor)
        out = np.empty((B, 10))
        out[:, 0:3] = V
        out[:, 3:6] = self.gravity + force * self.inv_mass - drag * V
        # omega = n x v_t / rho = n x v / rho; dq/dt = [0, omega] q / 2 (both linear maps).
        omega = (V @ self.cross_normal if best is None else _rows_cross(n, V)) / rho[:, None]
        out[:, 6:10] = (omega[:, :, None] * Q[:, None, :]).reshape(B, 12) @ QDOT_TABLE
        return out

    def _mesh_call(self, R, X, V, Q, touching) -> np.ndarray:
        """dY/dt (B,10) with mesh colliders among the colliders (poses R (B,3,3), X (B,3)).

        The push of every collider is kappa V F_hat, F_hat from the centroid of its volume to
        the centre of mass, as in equation (1); a tilt turns it about the tangents of the
        collider's normal (for a mesh: the clip's area-weighted normal of its surface inside
        the body). The rolling uses the collider holding the most volume (the contact's first
        collider while none holds any): omega = n x v / rho with n its normal and rho the
        distance from the centre of mass to the contact patch: for a plane the centroid
        projected on it (as above), for a mesh the centroid itself (a mesh has no single
        plane to project on); out of contact rho is the height of the centre of mass above
        the plane, or above the mesh's nearest face (the body's radius).
        """
        B = len(X)
        force, volume = np.zeros((B, 3)), np.zeros(B)
        best_v, best = np.full(B, -1.0), np.full(B, self.dominant)
        normals, patches, heights = [], [], []
        for i, clipper in enumerate(self.clippers):
            clip = clipper.clip_batch(R, X)
            vol, cen = clip[0], clip[1]
            push = self._kappa_v_f_hat(i, vol, cen, X)
            if self.is_plane[i]:
                n = np.broadcast_to(self.normals[i], (B, 3))
                d = X - cen + _dot(cen - self.points[i], n)[:, None] * n
                heights.append(_dot(X - self.points[i], n))
            else:
                n = clip[2]
                if self.tilt is not None:
                    push = turn(push, self.tilt, n)
                d = X - cen
                heights.append(_dot(d, n))
            force += push
            volume += vol
            normals.append(n)
            patches.append(d)
            better = (vol > 0.0) & (vol > best_v)
            best_v = np.where(better, vol, best_v)
            best = np.where(better, i, best)
        self.volume = volume
        pick = (best, np.arange(B))
        n, d, height = np.stack(normals)[pick], np.stack(patches)[pick], np.stack(heights)[pick]
        if touching is None:
            touching = bool(volume[0] > 0.0)
        lift = np.maximum(height, self.floor)
        if touching:
            drag = self.contact_drag
            rho = np.sqrt((d * d).sum(axis=1))
            rho = np.where(rho > self.floor, rho, lift)
        else:
            drag, rho = self.air_drag_rate, lift
        out = np.empty((B, 10))
        out[:, 0:3] = V
        out[:, 3:6] = self.gravity + force * self.inv_mass - drag * V
        omega = _rows_cross(n, V) / rho[:, None]
        out[:, 6:10] = (omega[:, :, None] * Q[:, None, :]).reshape(B, 12) @ QDOT_TABLE
        return out

    def _push(self, R: np.ndarray, X: np.ndarray):
        """kappa V F_hat summed over colliders for poses R (B,3,3), X (B,3).

        Returns force (B,3) N, total volume (B,) m^3, the index (B,) of the collider holding
        the most volume per member (the dominant one where none holds any; None when there
        is one collider) and the centroid (B,3) m of that collider's part (its lowest vertex
        where it holds none).
        """
        if len(self.clippers) == 1:
            vol, cen = self.clippers[0].clip_batch(R, X)
            return self._kappa_v_f_hat(0, vol, cen, X), vol, None, cen
        B = len(X)
        force = np.zeros((B, 3))
        total = np.zeros(B)
        best_v = np.full(B, -1.0)
        best = np.full(B, self.dominant)
        centroids = []
        for i, clipper in enumerate(self.clippers):
            vol, cen = clipper.clip_batch(R, X)
            force += self._kappa_v_f_hat(i, vol, cen, X)
            total += vol
            centroids.append(cen)
            better = (vol > 0.0) & (vol > best_v)
            best_v = np.where(better, vol, best_v)
            best = np.where(better, i, best)
        return force, total, best, np.stack(centroids)[best, np.arange(B)]

    def _kappa_v_f_hat(self, i: int, vol: np.ndarray, cen: np.ndarray, X: np.ndarray) -> np.ndarray:
        """The push (B,3) N of collider i: kappa V (X - centroid) / |X - centroid|, tilted."""
        arm = X - cen
        # Where V = 0 the centroid is a vertex, never the centre (dist > 0): the push is 0.
        dist = np.maximum(np.sqrt((arm * arm).sum(axis=1)), self.floor)
        push = (self.kappa * vol / dist)[:, None] * arm
        if self.tilts[i] is not None:
            push = np.matmul(self.tilts[i], push[:, :, None])[:, :, 0]
        return push


class RigidContactForce:
    """dY/dt of the RIGID model for B members in contact: Y (B,13) -> (B,13).

    Same arguments as ``ContactForce`` (``params`` also give mu, ``ContactParams.friction``;
    a member's ``tilt`` turns the collider's normal about its tangents, a bumpy floor, as it
    turns F_hat in the paper model). ``self.volume`` (B,) is
    the total V (m^3) of the last evaluation. The contact terms (damping; friction follows
    the normal force) switch for every member together as member 0 does, per collider.
    """

    def __init__(self, model, params: Sequence[ContactParams], dominant: int, clippers):
        self.inv_mass = 1.0 / model.mass
        self.kappa = np.array([p.kappa for p in params])
        self.damping = np.array([p.damping for p in params])
        self.friction = np.array([p.friction for p in params])
        #: 1 / tau (B,) 1/s, the slip relaxation rate (``FRICTION_RELAXATION``).
        self.relax_rate = np.sqrt(self.kappa * model.size ** 2 / model.mass) / FRICTION_RELAXATION
        self.gravity = model.gravity
        self.air_drag_rate = model.drag_rate
        self.inv_inertia = np.linalg.inv(model.body.inertia)
        self.dominant = dominant
        self.clippers = clippers
        #: Per collider the normal (3,), or each member's tilted normal (B,3); None for a
        #: mesh collider (its normal comes with each clip, turned by ``self.tilt``).
        self.normals = []
        for c, plane in zip(model.colliders, model.is_plane):
            tilt = ContactForce._tilt_matrices(c.normal, params) if plane else None
            self.normals.append(None if not plane else c.normal if tilt is None else tilt @ c.normal)
        self.tilt = tilt_vectors(params)
        self.volume = np.zeros(len(params))
        #: Every collider a plane: one member takes the scalar form (``rigid_one``), with its
        #: constants and normals as Python floats once (``rigid_one.Scalars``).
        self.planes_only = all(n is not None for n in self.normals) and len(params) == 1
        self.scalars = Scalars.of(self) if self.planes_only else None
        #: One plane, with numba: the whole law as one compiled call (``rigid_kernel``).
        self.compiled = CompiledPlaneLaw.of(self)

    def __call__(self, Y: np.ndarray, touching: bool | None = None) -> np.ndarray:
        """dY/dt (B,13) at states Y (B,13); ``touching`` forces the contact terms on/off."""
        B = len(Y)
        if self.compiled is not None and (out := self.compiled(Y, touching)) is not None:
            return out
        if B == 1 and self.planes_only:
            return rigid_one(self, Y, touching)
        X, V, Q, L = Y[:, 0:3], Y[:, 3:6], Y[:, 6:10], Y[:, 10:13]
        Q = Q / np.sqrt((Q * Q).sum(axis=1))[:, None]
        # World inverse inertia (B,3,3) = R I^-1 R^T; omega = that times L (one member: 2-D
        # products, cheaper than stacked ones).
        if B == 1:
            r = rot.to_matrix(Q[0].tolist())
            R, inv_world = r[None], (r @ self.inv_inertia @ r.T)[None]
            omega = L @ inv_world[0].T
        else:
            R = rot.to_matrices(Q)
            inv_world = np.matmul(np.matmul(R, self.inv_inertia), R.transpose(0, 2, 1))
            omega = np.matmul(inv_world, L[:, :, None])[:, :, 0]
        force = np.zeros((B, 3))
        torque = np.zeros((B, 3))
        clips = [c.clip_batch(R, X) for c in self.clippers]
        self.volume = sum(clip[0] for clip in clips)
        if touching is None:
            touching = bool(self.volume[0] > 0.0)
        for n, clip in zip(self.normals, clips):
            vol, cen = clip[0], clip[1]
            if n is None:                       # a mesh collider: the clip's own normal
                n = clip[2] if self.tilt is None else turn(clip[2], self.tilt, clip[2])
            arm = cen - X
            on = touching and (len(clips) == 1 or vol[0] > 0.0)
            push = self._push(n, vol, arm, V, omega, on, inv_world)
            force += push
            torque += _rows_cross(arm, push)
        out = np.empty((B, RIGID_STATE))
        out[:, 0:3] = V
        out[:, 3:6] = self.gravity + force * self.inv_mass - self.air_drag_rate * V
        out[:, 6:10] = (omega[:, :, None] * Q[:, None, :]).reshape(B, 12) @ QDOT_TABLE
        out[:, 10:13] = torque
        return out

    def _push(self, n, vol, arm, V, omega, on: bool, inv_world) -> np.ndarray:
        """Force (B,3) N of one collider (normal n (3,) or (B,3)) at the centroids ``arm`` (B,3) m
        from the centre of mass: kappa V n, and while ``on`` the damping -R v_n n and the
        Coulomb friction on the slip of the centroid point (relaxed below the cap);
        ``inv_world`` (B,3,3) the world inverse inertia."""
        normal = self.kappa * vol
        if not on:
            return normal[:, None] * n
        vp = V + _rows_cross(omega, arm)                        # velocity of the centroid point
        vn = _dot(vp, n)
        normal = normal - self.damping * vn
        slip = vp - vn[:, None] * n
        speed = np.sqrt((slip * slip).sum(axis=1))
        moving = speed > 0.0
        if not moving.any() or not self.friction.any():
            return normal[:, None] * n
        # Effective mass along the slip: 1/m_eff = 1/m + (r x t) . I_world^-1 (r x t).
        t_hat = slip / np.where(moving, speed, 1.0)[:, None]
        lever = _rows_cross(arm, t_hat)
        turned = lever @ inv_world[0].T if len(lever) == 1 else np.matmul(inv_world, lever[:, :, None])[:, :, 0]
        turn = (lever * turned).sum(axis=1)
        relaxed = self.relax_rate * speed / (self.inv_mass + turn)
        cap = self.friction * np.maximum(normal, 0.0)
        held = cap > 0.0
        grip = np.where(held, cap * np.tanh(relaxed / np.where(held, cap, 1.0)), 0.0)
        return normal[:, None] * n - grip[:, None] * t_hat


def tilt_vectors(params) -> np.ndarray | None:
    """(B,2) tilts (rad) of the members' ``ContactParams``, or None when none is tilted."""
    if all(p.tilt == (0.0, 0.0) for p in params):
        return None
    return np.array([p.tilt for p in params], dtype=np.float64)


def turn(vectors: np.ndarray, tilt: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``vectors`` (B,3) each turned by its member's tilt (B,2) rad about the two tangents
    (``rotation.tangent_basis``) of its unit normal (B,3): the mesh colliders' form of the
    plane's fixed tilt matrices (the normal varies with the pose there)."""
    out = np.empty_like(vectors)
    for b in range(len(vectors)):
        e1, e2 = rot.tangent_basis(normals[b])
        axis = tilt[b, 0] * e1 + tilt[b, 1] * e2
        out[b] = rot.to_matrix(rot.from_rotation_vector(axis)) @ vectors[b]
    return out


def contact_force(model, params: Sequence[ContactParams], dominant: int, clippers):
    """The model's force law (``ContactForce`` for 'paper', ``RigidContactForce`` for 'rigid')."""
    law = RigidContactForce if model.contact_model == "rigid" else ContactForce
    return law(model, params, dominant, clippers)
