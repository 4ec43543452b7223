"""Flight phases of ``BounceModel`` (V = 0 in equation (1)) and the search for the next contact.

Without contact, equation (1) is  m x'' = m g - c_air x'  with b = c_air / m (1/s,
``BounceModel.drag_rate``), solved in closed form from a start state at s.t (tau = t - s.t, s):

    x(t) = x0 + phi1(tau) v0 + phi2(tau) g,    v(t) = exp(-b tau) v0 + phi1(tau) g,
    phi1 = (1 - exp(-b tau)) / b,    phi2 = (tau - phi1) / b     (tau and tau^2 / 2 when b = 0),

and the body keeps its angular velocity: q(t) = exp(tau omega / 2) q0 (PAPER, and RIGID for an
isotropic body); a RIGID body that wobbles keeps its angular momentum and its orientation
comes from ``BounceModel.free_rotation`` (``free_rotation.FreeRotation``). Units: x m, v m/s,
g m/s^2, omega rad/s, q w,x,y,z; t s.

* ``flight``: times (k,) -> x (k,3), v (k,3), q (k,4); a scalar time without drag takes the
  scalar-arithmetic ``flight_one`` (same formulas; the contact search's hot path), (1,…) arrays.
* ``next_contact``: the first time in (s.t, t_end] at which the lowest vertex of the rest
  mesh reaches a collider, or None. ``safe_time`` first jumps in closed form (no drag) to
  when the centre of mass can come within the bounding radius of a plane (``integrator.first_positive_root``
  of its height quadratic; no jump with a mesh collider); then conservative advancement
  steps by the lowest height (m; for a mesh collider the exact gap, ``model.lowest_height``)
  over a bound on how fast it can fall (m/s: the speed along the planes' normals, or the
  whole speed when a mesh collider, which can be met from any side, is present; plus the
  spin times the radius), so no contact is stepped over at any speed; the crossing is
  bracketed by ``bracket_flight`` to ``EVENT_TOL`` s and its early end returned (V = 0 there).

Over planes only and without drag, the advancement runs compiled (``flight_kernel``: the same
steps to rounding), at a constant spin or wobbling (the orientation then read from the
flight's stored free-rotation steps).

``BounceModel.flight`` / ``next_contact`` delegate here. This module does not import the
model; it only uses its attributes and its ``lowest_height``.
"""

from __future__ import annotations

import math

import numpy as np

from .. import rotation as rot
from ..errors import SimulationError
from . import flight_kernel
from .contact import EVENT_TOL
from .integrator import bracket_root, first_positive_root
from .state import Deadline

#: The contact search gives up (with an error naming the initial state) after this many steps.
MAX_SEARCH_STEPS = 1_000_000
#: Leaving a contact the height starts at ~0: each search step advances at least this
#: fraction of the body size at the body's speed scale, so the search never stalls there.
MIN_ADVANCE = 1e-4
#: A closed-form jump backs off by this relative hair so rounding never passes the contact.
JUMP_BACKOFF = 1e-9
#: Below this drag-rate x time the drag factors use their Taylor series (no cancellation).
SERIES_LIMIT = 1e-4


def flight(model, s, t):
    """Closed-form flight from state ``s`` to times ``t`` (k,) -> x (k,3), v (k,3), q (k,4)."""
    free = model.free_rotation(s)
    if model.drag_rate == 0.0 and np.ndim(t) == 0 and free is None:
        return flight_one(model, s, float(t))
    tau = np.atleast_1d(np.asarray(t, dtype=np.float64)) - s.t
    b = model.drag_rate
    bt = b * tau
    if b == 0.0:
        phi1, phi2 = tau, 0.5 * tau * tau
    else:
        small = np.abs(bt) < SERIES_LIMIT
        phi1 = np.where(small, tau * (1 - bt / 2 + bt * bt / 6), -np.expm1(-bt) / max(b, 1e-300))
        phi2 = np.where(small, tau * tau * (0.5 - bt / 6 + bt * bt / 24),
                        (tau - phi1) / max(b, 1e-300))
    decay = np.exp(-bt)
    x = s.x + phi1[:, None] * s.v + phi2[:, None] * model.gravity
    v = decay[:, None] * s.v + phi1[:, None] * model.gravity
    if free is not None:
        return x, v, np.array([free.at(tt) for tt in tau + s.t])
    q = rot.multiply(rot.from_rotation_vector(tau[:, None] * s.omega), s.q)
    return x, v, q


def flight_one(model, s, t: float):
    """``flight`` at one time without drag, in scalar arithmetic (the contact search's hot path)."""
    tau = t - s.t
    x = s.x + tau * s.v + (0.5 * tau * tau) * model.gravity
    v = s.v + tau * model.gravity
    ax, ay, az = (tau * s.omega).tolist()
    angle = math.sqrt(ax * ax + ay * ay + az * az)
    half = 0.5 * angle
    k = 0.5 - angle * angle / 48.0 if angle < 1e-8 else math.sin(half) / angle
    aw, ax, ay, az = math.cos(half), ax * k, ay * k, az * k
    bw, bx, by, bz = s.q.tolist()
    q = np.array([[aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                   aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw]])
    return x[None], v[None], q


def flight_height(model, s, t: float) -> tuple[float, int]:
    """Lowest height (m) above any collider at time ``t`` of the flight from ``s``, and that collider."""
    x, _, q = flight(model, s, t)
    return model.lowest_height(x[0], q[0])


def next_contact(model, s, t_end: float) -> float | None:
    """First time in (s.t, t_end] at which the body touches a collider, or None.

    First a closed-form jump: the centre of mass must come within the bounding radius of
    a plane before any vertex can touch it. Then conservative advancement: a step never
    exceeds the lowest height divided by a bound on how fast that height can fall, so no
    contact is stepped over; the crossing is then bracketed to ``EVENT_TOL``. The
    returned time is the bracket's early end (V = 0 there).
    """
    t = max(s.t, safe_time(model, s, t_end))
    spin = model.spin_bound(s) * model.size
    accel = float(np.linalg.norm(model.gravity))
    # Leaving a contact, g starts at ~0 and grows: a minimum advance avoids stalling there.
    min_dt = MIN_ADVANCE * model.size / (float(np.linalg.norm(s.v)) + spin + np.sqrt(accel * model.size) + 1e-12)
    deadline = Deadline(model.time_limit)
    compiled = flight_kernel.PlaneSearch.of(model, s)
    if compiled is not None:
        return compiled_search(compiled, t, t_end, spin, accel, min_dt, deadline)
    normals = np.array([c.normal for c, plane in zip(model.colliders, model.is_plane) if plane])
    # A mesh collider can be met from any direction: bound the approach by the full speed.
    any_way = model.has_mesh
    g, _ = flight_height(model, s, t)
    jump = model.drag_rate == 0.0
    for n_iter in range(MAX_SEARCH_STEPS):
        deadline.check("the contact search", n_iter)
        if t >= t_end:
            return None
        _, v, _ = flight(model, s, t)
        speed = float(np.linalg.norm(v[0]))
        rate = (speed if any_way else float(np.abs(normals @ v[0]).max())) + spin + 1e-12
        dt = max(g, 0.0) / rate
        rate += (accel + model.drag_rate * speed) * dt          # the speed can grow over the step
        dt = max(max(g, 0.0) / rate, min_dt)
        t_next = min(t + dt, t_end)
        g_next, _ = flight_height(model, s, t_next)
        if g_next < 0.0:
            return bracket_flight(model, s, t, t_next)
        t, g = t_next, g_next
        if jump:
            # Risen clear of every plane (leaving a contact): jump to where it comes back.
            t_safe = safe_time(model, s, t_end, t)
            if t_safe > t:
                t = t_safe
                g, _ = flight_height(model, s, t)
    raise SimulationError("contact search did not converge; check the initial state")


def compiled_search(compiled, t: float, t_end: float, spin: float, accel: float, min_dt: float,
                    deadline) -> float | None:
    """``next_contact``'s advancement in compiled chunks (``flight_kernel.PlaneSearch``),
    then the crossing bracketed on its heights."""
    g = compiled.height(t)
    for n_iter in range(0, MAX_SEARCH_STEPS, flight_kernel.CHUNK):
        deadline.check_clock("the contact search")
        outcome, t, g = compiled.steps(t, g, t_end, spin, accel, min_dt, JUMP_BACKOFF)
        if outcome == flight_kernel.SEARCH_END:
            return None
        if outcome == flight_kernel.SEARCH_FOUND:
            a, b = t, g
            return bracket_root(compiled.height, a, compiled.height(a), b, compiled.height(b), EVENT_TOL)[0]
    raise SimulationError("contact search did not converge; check the initial state")


def safe_time(model, s, t_end: float, t: float | None = None) -> float:
    """Latest time before which no vertex can touch any collider (closed form, no drag).

    The centre of mass height over plane c is h0 + vn tau + gn tau^2 / 2 (tau from ``t``,
    default ``s.t``); no contact is possible while it exceeds the bounding radius.
    """
    t = s.t if t is None else t
    if model.drag_rate != 0.0 or model.has_mesh:
        return t            # a mesh collider: no jump, the advancement's clearance covers it
    if t != s.t:
        x, v, _ = flight(model, s, t)
        x, v = x[0], v[0]
    else:
        x, v = s.x, s.v
    first = t_end
    for c in model.colliders:
        h0 = float((x - c.point) @ c.normal) - model.size
        if h0 <= 0.0:
            return t
        vn, gn = float(v @ c.normal), float(model.gravity @ c.normal)
        root = first_positive_root(0.5 * gn, vn, h0)
        if root < np.inf:
            first = min(first, t + root)
    # Back off by a relative hair so rounding can never put the start past the contact.
    return max(t, first - JUMP_BACKOFF * max(1.0, first))


def bracket_flight(model, s, a: float, b: float) -> float:
    """Shrink [a, b] with height(a) >= 0 > height(b) to EVENT_TOL; return a (V = 0 there)."""
    def f(tt):
        return flight_height(model, s, tt)[0]

    a, _ = bracket_root(f, a, f(a), b, f(b), EVENT_TOL)
    return a



