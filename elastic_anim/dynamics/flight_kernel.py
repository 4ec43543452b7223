"""The flight's contact search compiled (numba): ``flight.next_contact``'s conservative
advancement for a body over planes only, without air drag, spinning at a constant rate
(PAPER, or an isotropic RIGID body).

In Python each advancement step costs two closed-form flights and a lowest height over the
whole mesh in small numpy calls, about 0.1 ms, and a bounce's search takes tens of steps
(near the top of a low bounce the steps are short: the height is small). ``_search`` runs
those steps in one call: the same closed form (``flight.flight_one``), the same lowest height
(``BounceModel.lowest_height``: every vertex against every plane), the same step bound and
closed-form jump (``flight.safe_time``), in the same order, so the same steps to rounding;
the crossing is then bracketed in Python on ``_height``.

Shapes: x, v, q, omega the flight's start (3,), (3,), (4,), (3,) (m, m/s, -, rad/s); points,
normals (k,3) the planes; vertices (n,3) m the rest mesh about its centre of mass.
"""

from __future__ import annotations

import math

import numpy as np

from .. import jit
from .contact_kernel import readonly
from .integrator import first_positive_root
from .rigid_kernel import rotation_matrix

#: ``_search``'s outcomes: t reached t_end, a crossing bracketed, ``chunk`` steps taken.
SEARCH_END, SEARCH_FOUND, SEARCH_CHUNK = 0, 1, 2
#: Advancement steps per compiled call (then Python checks the wall clock).
CHUNK = 4096


def _pose(x, v, q, omega, gravity, tau, out):
    """``flight.flight_one`` at tau (s) after the start: out (7,) [x (3), q (4)]."""
    c = 0.5 * tau * tau
    for i in range(3):
        out[i] = x[i] + tau * v[i] + c * gravity[i]
    ax, ay, az = tau * omega[0], tau * omega[1], tau * omega[2]
    angle = math.sqrt(ax * ax + ay * ay + az * az)
    half = 0.5 * angle
    k = 0.5 - angle * angle / 48.0 if angle < 1e-8 else math.sin(half) / angle
    aw, ax, ay, az = math.cos(half), ax * k, ay * k, az * k
    bw, bx, by, bz = q[0], q[1], q[2], q[3]
    out[3] = aw * bw - ax * bx - ay * by - az * bz
    out[4] = aw * bx + ax * bw + ay * bz - az * by
    out[5] = aw * by - ax * bz + ay * bw + az * bx
    out[6] = aw * bz + ax * by - ay * bx + az * bw


def _lowest(pose, points, normals, vertices):
    """Smallest height (m) of a vertex above any plane at pose (7,) (``rotation.to_matrix``'s
    matrix of the quaternion as it is)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_matrix(pose[3], pose[4], pose[5], pose[6])
    best = np.inf
    for k in range(points.shape[0]):
        n0, n1, n2 = normals[k, 0], normals[k, 1], normals[k, 2]
        b0 = n0 * r00 + n1 * r10 + n2 * r20                # the normal in the body frame
        b1 = n0 * r01 + n1 * r11 + n2 * r21
        b2 = n0 * r02 + n1 * r12 + n2 * r22
        low = np.inf
        for i in range(vertices.shape[0]):
            low = min(low, vertices[i, 0] * b0 + vertices[i, 1] * b1 + vertices[i, 2] * b2)
        h = (pose[0] - points[k, 0]) * n0 + (pose[1] - points[k, 1]) * n1 + (pose[2] - points[k, 2]) * n2
        best = min(best, h + low)
    return best


def _height(t, t0, x, v, q, omega, gravity, points, normals, vertices, pose):
    """The lowest height (m) at time t (s) of the flight that starts at t0; pose (7,) scratch."""
    _pose(x, v, q, omega, gravity, t - t0, pose)
    return _lowest(pose, points, normals, vertices)


def _safe_time(t, t0, x, v, gravity, points, normals, size, t_end, backoff):
    """``flight.safe_time`` from t (s): the latest time before which the centre of mass stays
    more than ``size`` (m) above every plane."""
    tau = t - t0
    c = 0.5 * tau * tau
    first = t_end
    for k in range(points.shape[0]):
        h0 = 0.0
        vn = gn = 0.0
        for i in range(3):
            h0 += (x[i] + tau * v[i] + c * gravity[i] - points[k, i]) * normals[k, i]
            vn += (v[i] + tau * gravity[i]) * normals[k, i]
            gn += gravity[i] * normals[k, i]
        h0 -= size
        if h0 <= 0.0:
            return t
        root = first_positive_root(0.5 * gn, vn, h0)
        if root < np.inf:
            first = min(first, t + root)
    return max(t, first - backoff * max(1.0, first))


def _search(t, g, t_end, t0, x, v, q, omega, gravity, points, normals, vertices, spin, accel,
            min_dt, size, backoff, steps, out):
    """Up to ``steps`` advancement steps from t (s), lowest height g (m) there: returns the
    ``SEARCH_*`` outcome with out (2,) = [t, t_next] (the bracket) or [t, g] (where it stopped)."""
    pose = np.empty(7)
    for _ in range(steps):
        if t >= t_end:
            out[0], out[1] = t, g
            return SEARCH_END
        tau = t - t0
        rate = 0.0
        for k in range(points.shape[0]):
            vn = 0.0
            for i in range(3):
                vn += normals[k, i] * (v[i] + tau * gravity[i])
            rate = max(rate, abs(vn))
        rate += spin + 1e-12
        dt = max(g, 0.0) / rate
        rate += accel * dt                       # the speed can grow over the step
        dt = max(max(g, 0.0) / rate, min_dt)
        t_next = min(t + dt, t_end)
        g_next = _height(t_next, t0, x, v, q, omega, gravity, points, normals, vertices, pose)
        if g_next < 0.0:
            out[0], out[1] = t, t_next
            return SEARCH_FOUND
        t, g = t_next, g_next
        t_safe = _safe_time(t, t0, x, v, gravity, points, normals, size, t_end, backoff)
        if t_safe > t:                           # risen clear of every plane: jump
            t = t_safe
            g = _height(t, t0, x, v, q, omega, gravity, points, normals, vertices, pose)
    out[0], out[1] = t, g
    return SEARCH_CHUNK


if jit.ENABLED:
    first_positive_root = jit.compile_kernel(first_positive_root, inline=True)
    _pose = jit.compile_kernel(_pose, inline=True)
    _lowest = jit.compile_kernel(_lowest)
    _safe_time = jit.compile_kernel(_safe_time)
    height_kernel = _height = jit.compile_kernel(_height)
    search_kernel = jit.compile_kernel(_search)
else:
    height_kernel = search_kernel = None


class PlaneSearch:
    """``flight.next_contact``'s search from state ``s`` compiled (``of`` returns None where
    it does not apply: a mesh collider, air drag, a wobbling body, a large mesh's tree, or
    without numba)."""

    def __init__(self, model, s):
        # Fresh writable copies and a read-only mesh, whatever the caller holds: numba
        # compiles one signature per writability, so every search takes the same one.
        self.points = np.array([c.point for c in model.colliders], dtype=np.float64)
        self.normals = np.array([c.normal for c in model.colliders], dtype=np.float64)
        self.vertices = readonly(model.mesh.local_vertices)
        self.gravity = np.array(model.gravity, dtype=np.float64)
        self.start = [np.array(a, dtype=np.float64) for a in (s.x, s.v, s.q, s.omega)]
        self.t0 = float(s.t)
        self.size = float(model.size)
        self._pose = np.empty(7)

    @staticmethod
    def of(model, s):
        if (search_kernel is None or model.has_mesh or model.drag_rate != 0.0
                or model.mesh.tree is not None or model.free_rotation(s) is not None):
            return None
        return PlaneSearch(model, s)

    def height(self, t: float) -> float:
        """The lowest height (m) at time t (s)."""
        x, v, q, omega = self.start
        return height_kernel(float(t), self.t0, x, v, q, omega, self.gravity, self.points,
                             self.normals, self.vertices, self._pose)

    def steps(self, t: float, g: float, t_end: float, spin: float, accel: float,
              min_dt: float, backoff: float) -> tuple[int, float, float]:
        """Up to ``CHUNK`` advancement steps from t (s), height g (m) there: (``SEARCH_*``,
        then t, t_next for ``SEARCH_FOUND``, else t, g where it stopped)."""
        x, v, q, omega = self.start
        out = np.empty(2)
        outcome = search_kernel(float(t), float(g), float(t_end), self.t0, x, v, q, omega,
                                self.gravity, self.points, self.normals, self.vertices,
                                float(spin), float(accel), float(min_dt), self.size,
                                float(backoff), CHUNK, out)
        return int(outcome), float(out[0]), float(out[1])
