"""Equation (1) of the paper: the translation of the body under penalty contact.

    m x'' = kappa * V * F_hat  -  R * x'  +  m g  -  c_air * x'              (1)

* ``V``: volume of the undeformed body (rest mesh at the current pose) inside the collider.
* ``F_hat``: unit vector from the centroid of that volume to the centre of mass.
* ``kappa`` (N/m^3) and ``R`` (N s/m) act only while V > 0 (contact); they are the
  per-segment constants the refit changes. ``c_air`` (N s/m) is a constant linear drag.
* Rotation is kinematic: in contact the body rolls, omega = n x v_t / rho; in flight it
  keeps its angular velocity.

Where each term is computed (all in this file unless named):

* ``kappa * V * F_hat``: ``BounceModel._rhs_factory`` (``rhs``): V and the centroid come
  from clipping the rest mesh at the pose against each collider (``contact.ClippingMesh.clip``,
  or ``LocalClip.clip`` on the faces near the plane); ``push = kappa V / |arm| * arm`` with
  ``arm`` = centre of mass - centroid, summed over colliders, optionally tilted
  (``ContactParams.tilt``, ``tangent_basis``).
* ``- R x'`` and ``- c_air x'``: ``drag`` in the same ``rhs``; R only while V > 0.
* ``m g``: ``BounceModel.gravity``, in ``rhs`` and in the closed-form flight (V = 0).
* Rolling ``omega = n x v_t / rho`` and dq/dt = [0, omega] q / 2: the end of the same ``rhs``.
* Contact phases: ``BounceModel.contact`` integrates them (adaptive Dormand-Prince 5(4),
  ``integrator``); ``BounceModel._locate_end`` finds their end on the quintic dense output,
  then hits it exactly with one more step.
* Flight phases (gravity plus linear drag in closed form, ``BounceModel.flight``) and the
  search for the next contact start on them (``BounceModel.next_contact``: conservative
  advancement and bracketing): ``dynamics_flight``.
* The same right-hand side for many perturbed members at once (the refit's derivatives):
  ``dynamics_batch`` (``BounceModel.contact_batch``).

Event times are resolved to ``EVENT_TOL`` seconds (defined in ``dynamics_flight``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import flight as _flight
from .. import rotation as rot
from .penetration import ClippingMesh, PlaneCollider
from .flight import EVENT_TOL
from ..errors import ParameterError, SimulationError
from .integrator import bracket_root, dopri_step, hermite_cubic, hermite_quintic

MAX_STEPS_PER_CONTACT = 200_000
MAX_PHASES = 20_000
CLIP_BAND = 0.02            # contact clips start with the faces within this x size of the plane
                            # (the band also grows with the depth; 0.1 cost a soft 10k-vertex drop 25 %)


@dataclass(frozen=True)
class ContactParams:
    """Constants of one bounce.

    ``kappa`` N/m^3 (> 0), contact damping ``damping`` N s/m (>= 0), and an optional
    ``tilt`` (2,) rad: a deflection of F_hat about two axes tangent to the collider (a
    bumpy-floor tilt; only the refit sets it, within a user limit).
    """

    kappa: float
    damping: float = 0.0
    tilt: tuple = (0.0, 0.0)

    def __post_init__(self):
        if not np.isfinite(self.kappa) or self.kappa <= 0:
            raise ParameterError("kappa", f"must be a positive stiffness in N/m^3, got {self.kappa}")
        if not np.isfinite(self.damping) or self.damping < 0:
            raise ParameterError("damping", f"must be zero or a positive N s/m, got {self.damping}")
        tilt = tuple(float(a) for a in self.tilt)
        if len(tilt) != 2 or not all(np.isfinite(tilt)) or max(map(abs, tilt)) > 0.5 * np.pi:
            raise ParameterError("tilt", f"must be two angles within +-90 degrees (rad), got {self.tilt}")
        object.__setattr__(self, "tilt", tilt)


def tangent_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,) spanning the plane perpendicular to ``normal`` (deterministic)."""
    helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


@dataclass
class State:
    """Rigid state at time ``t`` (s): centre of mass ``x`` (3,) m, velocity ``v`` (3,) m/s,
    orientation ``q`` (4,) w,x,y,z and angular velocity ``omega`` (3,) rad/s (world frame)."""

    t: float
    x: np.ndarray
    v: np.ndarray
    q: np.ndarray
    omega: np.ndarray

    def copy(self) -> "State":
        return State(self.t, self.x.copy(), self.v.copy(), self.q.copy(), self.omega.copy())


@dataclass
class FlightPhase:
    """Closed-form flight from ``start`` until ``t1`` (s)."""

    start: State
    t1: float


@dataclass
class ContactPhase:
    """Integrated contact: step end points, arrays (k,) t, (k,3) x, v, a, (k,4) q, dq/dt."""

    index: int
    collider: int
    params: ContactParams
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    peak_volume: float
    ended: bool                      # False when the simulated time ran out during contact
    end: State = field(repr=False, default=None)


class BounceModel:
    """Equation (1) for one rigid body against plane colliders.

    Args:
        body: an ``ElasticBody`` (its rest vertices define V).
        colliders: list of ``PlaneCollider``.
        gravity: (3,) m/s^2.
        air_drag: linear drag c_air, N s/m (flight and contact; never refit).
        rtol: relative accuracy of contact integration (lengths scaled by the body size).
        time_limit: wall-clock seconds one ``contact``/``next_contact`` call may take before
            it gives up with a SimulationError (None: no limit).
    """

    def __init__(self, body, colliders, gravity=(0.0, 0.0, -9.81), air_drag: float = 0.0,
                 rtol: float = 1e-6, time_limit: float | None = 300.0):
        self.body = body
        self.mass = float(body.mass)
        self.colliders = list(colliders)
        if not self.colliders:
            raise ParameterError("colliders", "at least one collider is needed")
        for c in self.colliders:
            if not isinstance(c, PlaneCollider):
                raise ParameterError("colliders", f"only plane colliders are supported, got {type(c).__name__}")
        self.gravity = np.asarray(gravity, dtype=np.float64).reshape(3)
        if not np.isfinite(self.gravity).all():
            raise ParameterError("gravity", f"must be 3 finite numbers, got {gravity!r}")
        if not np.isfinite(air_drag) or air_drag < 0:
            raise ParameterError("air_drag", f"must be zero or a positive N s/m, got {air_drag}")
        if not (1e-12 <= rtol <= 1e-2):
            raise ParameterError("rtol", f"must be within 1e-12..1e-2, got {rtol}")
        self.air_drag = float(air_drag)
        self.drag_rate = self.air_drag / self.mass          # 1/s
        self.rtol = float(rtol)
        self.mesh = ClippingMesh(body.local_vertices, body.faces)
        self.size = self.mesh.bounding_radius
        self.time_limit = time_limit
        #: None, or a dict in which ``contact`` keeps its phases so that a repeated call with
        #: the same inputs returns the same phase (the refit sets it while it runs).
        self.contact_memo = None

    def _deadline(self) -> float:
        return np.inf if self.time_limit is None else time.perf_counter() + self.time_limit

    def _check_deadline(self, deadline: float, what: str):
        if time.perf_counter() > deadline:
            raise SimulationError(f"{what} took longer than {self.time_limit:g} s; the contact is "
                                  f"too stiff for the mass or the range too long")

    # ------------------------------------------------------------------ geometry
    def lowest_height(self, x: np.ndarray, q: np.ndarray) -> tuple[float, int]:
        """Smallest signed height (m) of the rest mesh above any collider, and that collider."""
        r = _matrix(*np.asarray(q, dtype=np.float64).tolist())
        best, which = np.inf, 0
        for i, c in enumerate(self.colliders):
            h = self.mesh.lowest_height(r, x, c)
            if h < best:
                best, which = h, i
        return best, which

    # ------------------------------------------------------------------ flight (``dynamics_flight``)
    # Closed-form flight and the contact search, as methods: each is the function of
    # ``dynamics_flight`` with the model as its first argument.
    flight = _flight.flight                  # (s, t (k,)) -> x (k,3), v (k,3), q (k,4)
    next_contact = _flight.next_contact      # (s, t_end) -> first contact time in (s.t, t_end] or None
    _flight_one = _flight.flight_one
    _flight_height = _flight.flight_height
    _safe_time = _flight.safe_time
    _bracket_flight = _flight.bracket_flight

    # ------------------------------------------------------------------ contact (integrated)
    def _rhs_factory(self, params: ContactParams, dominant: list, clippers=None):
        """Right-hand side of (1) plus kinematic rolling, for y = [x(3), v(3), q(4)].

        ``clippers``: one ``LocalClip`` per collider (faces near it), or None for full clips.
        """
        m = self.mass
        kappa, damp = params.kappa, params.damping
        cols = self.colliders
        g = self.gravity
        c_air = self.air_drag
        volume_seen = [0.0]
        tilts = []
        for c in cols:
            if params.tilt == (0.0, 0.0):
                tilts.append(None)
            else:
                e1, e2 = tangent_basis(c.normal)
                tilts.append(rot.to_matrix(rot.from_rotation_vector(params.tilt[0] * e1 + params.tilt[1] * e2)))
        if clippers is None:
            clip_fns = [lambda r, x, c=c: self.mesh.clip(r, x, c) for c in cols]
        else:
            clip_fns = [lambda r, x, lc=lc: lc.clip(r, x) for lc in clippers]
        pairs = list(zip(range(len(cols)), clip_fns, tilts))
        normals = [c.normal for c in cols]
        points = [c.point for c in cols]
        floor = 1e-12 * self.size
        inv_m = 1.0 / m

        def rhs(t, y):
            x, v = y[0:3], y[3:6]
            qw, qx, qy, qz = y[6:10].tolist()
            qn = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw, qx, qy, qz = qw * qn, qx * qn, qy * qn, qz * qn
            r = _matrix(qw, qx, qy, qz)
            force = None
            vol_total, best_v, best = 0.0, -1.0, dominant[0]
            best_c = None
            for i, clip, tilt in pairs:
                p = clip(r, x)
                if p.volume > 0.0:
                    arm = x - p.centroid
                    dist = math.sqrt(float(arm @ arm))
                    if dist > 0.0:
                        push = (kappa * p.volume / dist) * arm
                        if tilt is not None:
                            push = tilt @ push
                        force = push if force is None else force + push
                    vol_total += p.volume
                    if p.volume > best_v:
                        best_v, best, best_c = p.volume, i, p.centroid
            n, point = normals[best], points[best]
            drag = ((damp if vol_total > 0.0 else 0.0) + c_air) * inv_m
            a = g - drag * v if force is None else g + force * inv_m - drag * v
            vn = v @ n
            v_t = v - vn * n
            if best_c is not None:
                patch = best_c - ((best_c - point) @ n) * n
                d = x - patch
                rho = math.sqrt(float(d @ d))
            else:
                # Trial stages may probe deep states; a sunk body is refused on accepted steps.
                rho = max(float((x - point) @ n), floor)
            ox, oy, oz = (_cross(n, v_t) / rho).tolist()
            volume_seen[0] = vol_total
            out = np.empty(10)
            out[0:3] = v
            out[3:6] = a
            out[6:10] = (0.5 * (-ox * qx - oy * qy - oz * qz), 0.5 * (ox * qw + oy * qz - oz * qy),
                         0.5 * (oy * qw + oz * qx - ox * qz), 0.5 * (oz * qw + ox * qy - oy * qx))
            return out

        return rhs, volume_seen

    def contact(self, s: State, params: ContactParams, index: int, t_end: float,
                h0: float | None = None) -> ContactPhase:
        """Integrate contact ``index`` from state ``s`` (touching, V = 0) until V returns to 0.

        Returns the phase with its step end points; ``phase.end`` is the state at the located
        end of contact (or at ``t_end`` when time runs out first, with ``ended`` False).
        """
        memo = self.contact_memo
        if memo is not None:
            key = (s.t, s.x.tobytes(), s.v.tobytes(), s.q.tobytes(), params, index, h0)
            hit = memo.get(key)
            # The same steps are taken for any t_end beyond every step the phase proposed.
            if hit is not None and (t_end == hit[2] or (hit[0].ended and t_end >= hit[1])):
                return hit[0]
            phase = self._contact(s, params, index, t_end, h0)
            memo[key] = (phase, phase.t_needed, t_end)
            return phase
        return self._contact(s, params, index, t_end, h0)

    def _contact(self, s: State, params: ContactParams, index: int, t_end: float,
                 h0: float | None = None) -> ContactPhase:
        _, which = self.lowest_height(s.x, s.q)
        dominant = [which]
        r0 = rot.to_matrix(s.q)
        # Only faces near each collider are clipped (rebuilt if the body goes deeper or turns).
        clippers = [self.mesh.local(r0, s.x, c, CLIP_BAND * self.size) for c in self.colliders]
        rhs, volume_seen = self._rhs_factory(params, dominant, clippers)
        lowest = self._local_lowest(clippers)
        y = np.concatenate([s.x, s.v, s.q])
        t = s.t
        f = rhs(t, y)
        vscale = max(float(np.linalg.norm(s.v)), np.sqrt(np.linalg.norm(self.gravity) * self.size), 1e-6)
        tol = self.rtol * np.concatenate([np.full(3, self.size), np.full(3, vscale), np.full(4, 1.0)])
        h = h0 if h0 else 0.01 * self.size / vscale
        h_max = max(0.05, 10 * h)
        ts, ys, fs = [t], [y], [f]
        peak = 0.0
        penetrated = False
        ended = False
        first_step = None
        t_needed = t
        self.rejected = getattr(self, "rejected", 0)
        deadline = self._deadline()
        for n_step in range(MAX_STEPS_PER_CONTACT):
            if n_step % 64 == 63:
                self._check_deadline(deadline, f"contact {index}")
            if t >= t_end:
                break
            t_needed = max(t_needed, t + min(h, h_max))
            h = min(h, t_end - t, h_max)
            y_new, f_new, err = dopri_step(rhs, t, y, f, h)
            en = float(np.sqrt(np.mean((err / tol) ** 2)))
            if not np.isfinite(en):
                h *= 0.1
                continue
            if en > 1.0:
                h *= max(0.2, 0.9 * en ** -0.2)
                self.rejected += 1
                continue
            if first_step is None:
                first_step = h
            t_new = t + h
            y_new[6:10] /= np.linalg.norm(y_new[6:10])
            g_new = lowest(y_new[0:3], y_new[6:10])
            if penetrated and g_new >= 0.0:
                t_e, y_e, f_e = self._locate_end(rhs, t, y, f, t_new, y_new, f_new, lowest)
                ts.append(t_e), ys.append(y_e), fs.append(f_e)
                t, y, f = t_e, y_e, f_e
                ended = True
                break
            if g_new < 0.0:
                penetrated = True
                self._check_not_sunk(y_new[0:3], t_new)
            peak = max(peak, volume_seen[0])
            ts.append(t_new), ys.append(y_new), fs.append(f_new)
            t, y, f = t_new, y_new, f_new
            h *= min(5.0, 0.9 * max(en, 1e-10) ** -0.2)
        else:
            raise SimulationError(
                f"contact {index} needed more than {MAX_STEPS_PER_CONTACT} steps; the contact is "
                f"too stiff for the mass (lower kappa or raise the mass)")
        ya, fa = np.array(ys), np.array(fs)
        phase = ContactPhase(index=index, collider=dominant[0], params=params, t=np.array(ts),
                             x=ya[:, 0:3], v=ya[:, 3:6], a=fa[:, 3:6], q=ya[:, 6:10],
                             qdot=fa[:, 6:10], peak_volume=peak, ended=ended)
        omega = _omega_from_qdot(y[6:10], f[6:10])
        phase.end = State(t, y[0:3].copy(), y[3:6].copy(), y[6:10].copy(), omega)
        phase.first_step = first_step or h
        phase.t_needed = t_needed
        return phase

    # ------------------------------------------------------------------ contact, many at once
    def contact_batch(self, y0: np.ndarray, t0: float, params: list, index: int, t_end: float,
                      h0: float | None = None):
        """Contact ``index`` for B nearby members in lockstep: y0 (B,10), params (B,) ->
        (B end States, ended). The refit's derivatives; see ``dynamics_batch.contact_batch``."""
        from .batch import contact_batch       # it builds on this module

        return contact_batch(self, y0, t0, params, index, t_end, h0)

    def height_rate(self, x, v, q, omega) -> float:
        """d/dt of the lowest height (that vertex moving with v + omega x r)."""
        r = _matrix(*(np.asarray(q) / np.linalg.norm(q)).tolist())
        best, rate = np.inf, 0.0
        for c in self.colliders:
            heights = self.mesh.local_vertices @ (c.normal @ r)
            i = int(np.argmin(heights))
            h = float((x - c.point) @ c.normal) + float(heights[i])
            if h < best:
                arm = r @ self.mesh.local_vertices[i]
                best, rate = h, float(c.normal @ (v + _cross(omega, arm)))
        return rate

    def _retry_end(self, b, t1, g_e, y_e, f_e, nudge):
        """Later end time after an exact step to ``b`` landed a hair inside (g_e < 0): a
        Newton step on the lowest height (slightly long, so the next try lands outside),
        at least a growing nudge; never past t1, where the height is known >= 0."""
        rate = self.height_rate(y_e[0:3], y_e[3:6], y_e[6:10], _omega_from_qdot(y_e[6:10], f_e[6:10]))
        step = nudge[0]
        nudge[0] *= 2.0
        if rate > 0.0:
            step = max(step, -1.01 * g_e / rate + EVENT_TOL)
        return min(b + step, t1)

    def _check_not_sunk(self, x: np.ndarray, t: float):
        for i, c in enumerate(self.colliders):
            if float((x - c.point) @ c.normal) <= 0.0:
                raise SimulationError(
                    f"the body sank through collider {i} at t = {t:.4f} s: kappa is too low "
                    f"for this mass and speed; raise kappa or lower the drop height")

    def _local_lowest(self, clippers):
        """lowest_height(x, q)[0] through the contact's clippers (same value, cheaper)."""
        if len(clippers) == 1:
            lc = clippers[0]
            return lambda x, q: lc.lowest_height(_matrix(*(q / np.linalg.norm(q)).tolist()), x)

        def lowest(x, q):
            r = _matrix(*(q / np.linalg.norm(q)).tolist())
            return min(lc.lowest_height(r, x) for lc in clippers)

        return lowest

    def _locate_end(self, rhs, t0, y0, f0, t1, y1, f1, lowest=None):
        """End of contact inside the step [t0, t1]: height(t0) < 0 <= height(t1).

        Bisect on the dense output, then take one exact step to the bracket's late end;
        if that lands still inside (interpolation error), bisect with exact steps.
        """
        h = t1 - t0
        if lowest is None:
            lowest = lambda x, q: self.lowest_height(x, q / np.linalg.norm(q))[0]

        def height(tt):
            sfrac = np.array([(tt - t0) / h])
            x, _ = hermite_quintic(y0[0:3], y0[3:6], f0[3:6], y1[0:3], y1[3:6], f1[3:6], h, sfrac)
            q = hermite_cubic(y0[6:10], f0[6:10], y1[6:10], f1[6:10], h, sfrac)[0]
            return lowest(x[0], q)

        a, b = bracket_root(height, t0, height(t0), t1, height(t1), EVENT_TOL)
        # The exact step can land a hair inside where the interpolant said outside: move
        # later (``_retry_end``), never past t1.
        nudge = [EVENT_TOL]
        for _ in range(60):
            y_e, f_e, _ = dopri_step(rhs, t0, y0, f0, b - t0)
            y_e[6:10] /= np.linalg.norm(y_e[6:10])
            g_e = lowest(y_e[0:3], y_e[6:10])
            if g_e >= 0.0:
                return b, y_e, f_e
            b = self._retry_end(b, t1, g_e, y_e, f_e, nudge)
            if b >= t1:
                break
        return t1, y1, f1


def _omega_from_qdot(q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """World angular velocity from dq/dt = 0.5 [0, omega] q: omega = 2 (dq/dt q*)_vec."""
    conj = q * np.array([1.0, -1.0, -1.0, -1.0])
    return 2.0 * rot.multiply(qdot, conj)[1:4]


def _matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Rotation matrix of a unit quaternion given as Python floats (``rot.to_matrix``, cheaper)."""
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two (3,) vectors without np.cross's per-call overhead."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def __getattr__(name):
    # ``rot_matrices`` lives in ``dynamics_batch`` (which imports this module); still reachable here.
    if name == "rot_matrices":
        from .batch import rot_matrices

        return rot_matrices
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
