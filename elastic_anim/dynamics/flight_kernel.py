"""The flight's contact search compiled (numba): ``flight.next_contact``'s conservative
advancement for a body over planes only, without air drag, spinning at a constant rate
(PAPER, or an isotropic RIGID body: ``PlaneSearch``) or wobbling (a RIGID body whose
orientation comes from its flight's ``free_rotation.FreeRotation``: ``WobbleSearch``).

In Python each advancement step costs two closed-form flights and a lowest height over the
whole mesh in small numpy calls, about 0.1 ms, and a bounce's search takes tens of steps
(near the top of a low bounce the steps are short: the height is small). ``_search`` runs
those steps in one call: the same closed form (``flight.flight_one``), the same lowest height
(``BounceModel.lowest_height``: every vertex against every plane), the same step bound and
closed-form jump (``flight.safe_time``), in the same order, so the same steps to rounding;
the crossing is then bracketed in Python on ``_height``. A wobbling body's orientation is
``FreeRotation.at``'s (one more rotation step from the stored step before the time, the same
compiled step), read from the stored steps; where the search needs a time past the last one it
stops (``SEARCH_TABLE``, or ``SEARCH_TABLE_JUMP`` before a closed-form jump) and Python stores
more steps and calls again from where it stopped.

Shapes: x, v, q, omega the flight's start (3,), (3,), (4,), (3,) (m, m/s, -, rad/s); points,
normals (k,3) the planes; vertices (n,3) m the rest mesh about its centre of mass.
"""

from __future__ import annotations

import math

import numpy as np

from .. import jit
from . import free_rotation
from .contact_kernel import readonly
from .integrator import first_positive_root
from .rigid_kernel import coefficients, rotation_matrix
from .tableaus import DOPRI5

#: ``_search``'s outcomes: t reached t_end, a crossing bracketed, ``chunk`` steps taken, and
#: (a wobbling body only) the next step, or the jump after the step taken, needs the
#: orientation past the stored rotation steps (``out[2]``: the time it needs).
SEARCH_END, SEARCH_FOUND, SEARCH_CHUNK, SEARCH_TABLE, SEARCH_TABLE_JUMP = 0, 1, 2, 3, 4
#: Advancement steps per compiled call (then Python checks the wall clock).
CHUNK = 4096
#: A wobbling body's rotation steps are stored this far (s) past the time the search needs
#: (fewer calls; the steps are the same however far ahead they are stored).
ROTATION_LOOKAHEAD = 0.1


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


def _next_time(t, g, t_end, t0, v, gravity, normals, spin, accel, min_dt):
    """The advancement's next time from t (s), lowest height g (m) there: g over a bound on
    how fast it can fall (the speed along the planes' normals plus ``spin`` m/s, growing by
    ``accel`` over the step), at least ``min_dt``, at most t_end."""
    tau = t - t0
    rate = 0.0
    for k in range(normals.shape[0]):
        vn = 0.0
        for i in range(3):
            vn += normals[k, i] * (v[i] + tau * gravity[i])
        rate = max(rate, abs(vn))
    rate += spin + 1e-12
    dt = max(g, 0.0) / rate
    rate += accel * dt                       # the speed can grow over the step
    dt = max(max(g, 0.0) / rate, min_dt)
    return min(t + dt, t_end)


def _wobble_orientation(tt, rotation, out, scratch):
    """out[3:7] = q at time tt (s) as ``FreeRotation.at`` gives it from the stored steps
    ``rotation`` (``_height``), which reach tt: one more rotation step from the stored step
    before tt (``free_rotation.rotation_step``, the one ``at`` takes), normalised; scratch (3,4)."""
    ts, qs, fs, a, e, inv_inertia, momentum = rotation
    if tt <= ts[0]:
        out[3:7] = qs[0]
        return
    lo, hi = 0, ts.shape[0]                      # searchsorted(ts, tt, side="right") - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if ts[mid] <= tt:
            lo = mid + 1
        else:
            hi = mid
    k = lo - 1
    if ts[k] == tt:
        out[3:7] = qs[k]
        return
    free_rotation.rotation_step(a, e, qs[k], fs[k], tt - ts[k], inv_inertia, momentum, scratch)
    norm = math.sqrt(scratch[0, 0] ** 2 + scratch[0, 1] ** 2 + scratch[0, 2] ** 2 + scratch[0, 3] ** 2)
    for j in range(4):
        out[3 + j] = scratch[0, j] / norm


def _height(t, t0, x, v, q, omega, gravity, points, normals, vertices, rotation, pose, scratch):
    """The lowest height (m) at time t (s) of the flight that starts at t0 (``_lowest``);
    pose (7,) and scratch (3,4) are scratch. The orientation turns at the constant spin omega
    where ``rotation`` holds no steps (``NO_ROTATION``), else it is a wobbling body's: the
    stored free-rotation steps (ts (k,) s, qs (k,4), fs (k,4), the tableau's a and e, the
    inverse inertia (3,3), the angular momentum (3,)) at (t - t0) + t0, as ``flight.flight``
    asks ``FreeRotation.at``."""
    tau = t - t0
    _pose(x, v, q, omega, gravity, tau, pose)
    if rotation[0].shape[0] > 0:
        _wobble_orientation(tau + t0, rotation, pose, scratch)
    return _lowest(pose, points, normals, vertices)


def _reached(t, t0, ts):
    """True when the stored rotation steps ts (none: a constant spin) reach the time
    ``_height`` reads at t."""
    return ts.shape[0] == 0 or (t - t0) + t0 <= ts[ts.shape[0] - 1]


def _search(t, g, pending, t_end, t0, x, v, q, omega, gravity, points, normals, vertices, spin,
            accel, min_dt, size, backoff, steps, rotation, out):
    """Up to ``steps`` advancement steps from t (s), lowest height g (m) there (the
    orientation as ``_height``'s); ``pending``: the jump after the last step is still to be
    taken (the call before stopped there with ``SEARCH_TABLE_JUMP``). Returns the
    ``SEARCH_*`` outcome with out (3,) = [t, t_next] (the bracket), [t, g, time needed]
    (``SEARCH_TABLE*``) or [t, g] (where it stopped)."""
    pose, scratch = np.empty(7), np.empty((3, 4))
    ts = rotation[0]
    for _ in range(steps):
        if not pending:
            if t >= t_end:
                out[0], out[1] = t, g
                return SEARCH_END
            t_next = _next_time(t, g, t_end, t0, v, gravity, normals, spin, accel, min_dt)
            if not _reached(t_next, t0, ts):
                out[0], out[1], out[2] = t, g, t_next
                return SEARCH_TABLE
            g_next = _height(t_next, t0, x, v, q, omega, gravity, points, normals, vertices, rotation, pose,
                             scratch)
            if g_next < 0.0:
                out[0], out[1] = t, t_next
                return SEARCH_FOUND
            t, g = t_next, g_next
        pending = False
        t_safe = _safe_time(t, t0, x, v, gravity, points, normals, size, t_end, backoff)
        if t_safe > t:                           # risen clear of every plane: jump
            if not _reached(t_safe, t0, ts):
                out[0], out[1], out[2] = t, g, t_safe
                return SEARCH_TABLE_JUMP
            t = t_safe
            g = _height(t, t0, x, v, q, omega, gravity, points, normals, vertices, rotation, pose, scratch)
    out[0], out[1] = t, g
    return SEARCH_CHUNK


if jit.ENABLED:
    first_positive_root = jit.compile_kernel(first_positive_root, inline=True)
    _pose = jit.compile_kernel(_pose, inline=True)
    _lowest = jit.compile_kernel(_lowest)
    _safe_time = jit.compile_kernel(_safe_time)
    _next_time = jit.compile_kernel(_next_time, inline=True)
    _reached = jit.compile_kernel(_reached, inline=True)
    _wobble_orientation = jit.compile_kernel(_wobble_orientation)
    height_kernel = _height = jit.compile_kernel(_height)
    search_kernel = jit.compile_kernel(_search)
else:
    height_kernel = search_kernel = None

#: ``_height``'s rotation of a body spinning at a constant rate: no stored steps.
NO_ROTATION = (np.zeros(0), np.zeros((0, 4)), np.zeros((0, 4)), *coefficients(DOPRI5), np.zeros((3, 3)),
               np.zeros(3))


class PlaneSearch:
    """``flight.next_contact``'s search from state ``s`` compiled (``of`` returns None where
    it does not apply: a mesh collider, air drag, a large mesh's tree, a wobbling body that
    does not spin (its orientation stays), or without numba)."""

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
        self._pose, self._scratch = np.empty(7), np.empty((3, 4))

    @staticmethod
    def of(model, s):
        """The compiled search from ``s`` (a ``WobbleSearch`` for a body that wobbles), or None."""
        if search_kernel is None or model.has_mesh or model.drag_rate != 0.0 or model.mesh.tree is not None:
            return None
        free = model.free_rotation(s)
        if free is None:
            return PlaneSearch(model, s)
        return WobbleSearch(model, s, free) if np.isfinite(free.h) else None

    def _rotation(self, t: float) -> tuple:
        """``_height``'s rotation, reaching time t (s): none for a constant spin."""
        return NO_ROTATION

    def height(self, t: float) -> float:
        """The lowest height (m) at time t (s)."""
        t = float(t)
        return height_kernel(t, self.t0, *self.start, self.gravity, self.points, self.normals,
                             self.vertices, self._rotation((t - self.t0) + self.t0), self._pose,
                             self._scratch)

    def steps(self, t: float, g: float, t_end: float, spin: float, accel: float,
              min_dt: float, backoff: float) -> tuple[int, float, float]:
        """Up to ``CHUNK`` advancement steps from t (s), height g (m) there: (``SEARCH_*``,
        then t, t_next for ``SEARCH_FOUND``, else t, g where it stopped). Where the search
        needs rotation steps not yet stored, they are stored and it goes on from where it
        stopped."""
        out = np.empty(3)
        pending, reach = False, float(t)
        while True:
            outcome = search_kernel(float(t), float(g), pending, float(t_end), self.t0, *self.start,
                                    self.gravity, self.points, self.normals, self.vertices,
                                    float(spin), float(accel), float(min_dt), self.size,
                                    float(backoff), CHUNK, self._rotation(reach), out)
            if outcome not in (SEARCH_TABLE, SEARCH_TABLE_JUMP):
                return int(outcome), float(out[0]), float(out[1])
            t, g, reach = float(out[0]), float(out[1]), (float(out[2]) - self.t0) + self.t0
            pending = outcome == SEARCH_TABLE_JUMP


class WobbleSearch(PlaneSearch):
    """``PlaneSearch`` for a body that wobbles in flight: its orientation from the flight's
    ``FreeRotation`` (``free``), whose steps are stored as far as the search needs them."""

    def __init__(self, model, s, free):
        super().__init__(model, s)
        self.free = free
        self._tableau = coefficients(DOPRI5)

    def _rotation(self, t: float) -> tuple:
        """The stored rotation steps, reaching time t (s)."""
        free = self.free
        if free.ts[-1] < t:
            free.extend_to(t + ROTATION_LOOKAHEAD)
        return (*free.table(), *self._tableau, free.inv_inertia, free.momentum)
