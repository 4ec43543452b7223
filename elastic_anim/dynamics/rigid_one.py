"""The RIGID force law for a batch of one member on plane colliders, in Python floats.

A simulation (and every run of a refit) integrates one member: ``RigidContactForce`` on a
(1,13) state spends most of an evaluation in the call overhead of some fifty numpy
operations on 3-vectors (measured ~60 us per evaluation on this project's machine, next to a
45-150 us clip). This is the same law, term for term (``force`` module docstring, RIGID):
push kappa V n at the centroid, damping of the centroid point's normal velocity, the relaxed
Coulomb friction on its slip, omega = R I^-1 R^T L, dq/dt = [0, omega] q / 2, dL/dt the
torque, in scalar arithmetic (~15 us). The clips stay numpy. ``tests/engine/test_rigid.py``
holds it to the batch form (a batch of two equal members) to rounding. Where numba is
installed, a law on one plane runs compiled instead (``rigid_kernel``); this one then answers
several planes, the evaluations that rebuild a band, and contacts forced on with nothing
inside.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .. import rotation as rot


class Scalars(NamedTuple):
    """A one-member ``RigidContactForce``'s constants as Python floats (read every evaluation):
    kappa, R, mu, the slip relaxation rate, 1/m, the air drag rate, gravity (3 floats) and each
    plane's unit normal (3 floats)."""

    kappa: float
    damping: float
    friction: float
    relax_rate: float
    inv_mass: float
    drag: float
    gravity: tuple
    normals: tuple

    @staticmethod
    def of(law) -> "Scalars":
        return Scalars(float(law.kappa[0]), float(law.damping[0]), float(law.friction[0]),
                       float(law.relax_rate[0]), float(law.inv_mass), float(law.air_drag_rate),
                       tuple(law.gravity.tolist()),
                       tuple(tuple(np.reshape(n, 3).tolist()) for n in law.normals))


def rigid_one(law, Y: np.ndarray, touching: bool | None) -> np.ndarray:
    """dY/dt (1,13) of ``law`` (a one-member ``RigidContactForce`` whose colliders are all
    planes, untilted or tilted: ``law.normals`` (3,) or (1,3)) at Y (1,13); sets
    ``law.volume`` (1,) m^3. ``touching``: the contact terms on/off (None: where V > 0)."""
    x0, x1, x2, v0, v1, v2, qw, qx, qy, qz, l0, l1, l2 = Y[0].tolist()
    s = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw, qx, qy, qz = qw / s, qx / s, qy / s, qz / s
    r = rot.to_matrix((qw, qx, qy, qz))
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = (r @ law.inv_inertia @ r.T).tolist()
    w0 = a0 * l0 + a1 * l1 + a2 * l2
    w1 = b0 * l0 + b1 * l1 + b2 * l2
    w2 = c0 * l0 + c1 * l1 + c2 * l2
    R, X = r[None], Y[:, 0:3]
    clips = [c.clip_batch(R, X) for c in law.clippers]
    volumes = [float(clip[0][0]) for clip in clips]
    law.volume = np.array([sum(volumes)])
    if touching is None:
        touching = bool(law.volume[0] > 0.0)
    fx = fy = fz = tx = ty = tz = 0.0
    inv = ((a0, a1, a2), (b0, b1, b2), (c0, c1, c2))
    k = law.scalars
    for (n0, n1, n2), clip, vol in zip(k.normals, clips, volumes):
        cx, cy, cz = clip[1][0].tolist()
        ax, ay, az = cx - x0, cy - x1, cz - x2
        on = touching and (len(clips) == 1 or vol > 0.0)
        px, py, pz = push(k.kappa, k.damping, k.friction, k.relax_rate, k.inv_mass, (n0, n1, n2),
                          vol, (ax, ay, az), (v0, v1, v2), (w0, w1, w2), on, inv)
        fx, fy, fz = fx + px, fy + py, fz + pz
        tx, ty, tz = tx + (ay * pz - az * py), ty + (az * px - ax * pz), tz + (ax * py - ay * px)
    g0, g1, g2 = k.gravity
    m, drag = k.inv_mass, k.drag
    out = np.empty((1, 13))
    out[0] = (v0, v1, v2,
              g0 + fx * m - drag * v0, g1 + fy * m - drag * v1, g2 + fz * m - drag * v2,
              # the products in the order of force.QDOT_TABLE's rows (the same sums)
              0.5 * (-w0 * qx - w1 * qy - w2 * qz), 0.5 * (w0 * qw + w1 * qz - w2 * qy),
              0.5 * (-w0 * qz + w1 * qw + w2 * qx), 0.5 * (w0 * qy - w1 * qx + w2 * qw),
              tx, ty, tz)
    return out


def push(kappa, damping, mu, relax_rate, inv_mass, n, vol, arm, v, w, on, inv) -> tuple:
    """``RigidContactForce._push`` of one member: force (3 floats, N) of one plane with unit
    normal n (3 floats) on the volume ``vol`` (m^3) inside it, at the centroid ``arm`` (m from
    the centre of mass), body velocity v (m/s), angular velocity w (rad/s), world inverse
    inertia ``inv`` (3 rows of 3); the contact terms (damping, friction) only where ``on``.
    Constants: kappa N/m^3, R N s/m, mu, the slip relaxation rate 1/s, 1/m 1/kg.

    Plain floats and tuples only: the Python law calls it as it is and ``rigid_kernel``
    compiles it into its evaluation (one spelling of the law for both)."""
    n0, n1, n2 = n
    normal = kappa * vol
    if not on:
        return normal * n0, normal * n1, normal * n2
    ax, ay, az = arm
    w0, w1, w2 = w
    px = v[0] + (w1 * az - w2 * ay)                  # velocity of the centroid point
    py = v[1] + (w2 * ax - w0 * az)
    pz = v[2] + (w0 * ay - w1 * ax)
    vn = px * n0 + py * n1 + pz * n2
    normal = normal - damping * vn
    sx, sy, sz = px - vn * n0, py - vn * n1, pz - vn * n2
    speed = math.sqrt(sx * sx + sy * sy + sz * sz)
    if not speed > 0.0 or mu == 0.0:
        return normal * n0, normal * n1, normal * n2
    tx, ty, tz = sx / speed, sy / speed, sz / speed
    lx, ly, lz = ay * tz - az * ty, az * tx - ax * tz, ax * ty - ay * tx
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = inv
    turn = (lx * (a0 * lx + a1 * ly + a2 * lz) + ly * (b0 * lx + b1 * ly + b2 * lz)
            + lz * (c0 * lx + c1 * ly + c2 * lz))
    relaxed = relax_rate * speed / (inv_mass + turn)
    cap = mu * max(normal, 0.0)
    grip = cap * math.tanh(relaxed / cap) if cap > 0.0 else 0.0
    return normal * n0 - grip * tx, normal * n1 - grip * ty, normal * n2 - grip * tz
