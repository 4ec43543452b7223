"""The refit's segment problem: evaluate one segment and its lockstep derivatives.

Segment j is contact j from its start state, then the closed-form flight to contact j+1
(``_Segments.run``); its markers are ``end j`` and ``start j+1``. ``_Layout`` maps the
segment's constants (kappa, R, optional tilt) to a scaled, bounded vector z, and
``_segment_problem`` gives the LM its residual and Jacobian in z, the Jacobian from one
lockstep integration of the constants perturbed by ``EPS`` (``_Segments.run_batch``,
``BounceModel.contact_batch``). ``_state_members``/``_state_vector`` perturb and compare
start states for the joint fit's chain rule (``refit_fit``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import rotation as rot
from ..dynamics import BounceModel, ContactParams, State

if TYPE_CHECKING:
    from .driver import RefitOptions

FAST_RTOL = 1e-5          # tolerance of ``_Segments.fast`` (rough answers only)
EPS = 1e-6               # perturbation of the scaled constants for lockstep derivatives


class _Segments:
    """Evaluates segments: contact j from a state, then the flight to contact j+1.

    Residuals and their lockstep derivatives come from ``model`` itself: a looser
    tolerance drifts by millimetres over a few bounces (the polyhedron's rolling), more than
    a marker tolerance. ``fast`` (``FAST_RTOL``, same prepared mesh) is kept for callers
    that only need a rough answer.
    """

    def __init__(self, model: BounceModel, horizon: float):
        self.model = model
        self.fast = BounceModel(model.body, model.colliders, model.gravity, model.air_drag,
                                rtol=max(model.rtol, FAST_RTOL), time_limit=model.time_limit)
        self.fast.mesh = model.mesh
        self.horizon = horizon

    def run(self, state: State, params: ContactParams, j: int, fast: bool = False, h0=None):
        """-> (end position (3,), next start state or None, next start position (3,)).

        ``h0`` is the first step size, as ``simulate.run`` passes it (the previous contact's
        first step): with the model's contact memo on, the refit's final ``run`` then finds
        the phases it already integrated. The phase's own first step is left in
        ``self.first_step``.
        """
        model = self.fast if fast else self.model
        phase = model.contact(state, params, j, self.horizon, h0)
        self.first_step = phase.first_step
        end = phase.end
        if not phase.ended:
            return end.x.copy(), None, end.x.copy()
        t_hit = model.next_contact(end, self.horizon)
        if t_hit is None:
            x, v, q = model.flight(end, self.horizon)
            return end.x.copy(), None, x[0]
        x, v, q = model.flight(end, t_hit)
        nxt = State(t_hit, x[0], v[0], q[0], end.omega.copy())
        return end.x.copy(), nxt, x[0]


    def run_batch(self, state: State, params: list, j: int, starts: np.ndarray | None = None):
        """Segment j for members in lockstep (``BounceModel.contact_batch``); member 0 is the
        reference run, the others nearby perturbations of its constants (``params``) or its
        start (``starts`` (B,10) x, v, q; default: all at ``state``).

        Returns (ends (B,3), next start States or None (B,), next start positions (B,3)); the
        members' contact ends and landings are placed to first order from member 0's.
        """
        model = self.model
        B = len(params)
        y0 = np.tile(np.concatenate([state.x, state.v, state.q]), (B, 1)) if starts is None else starts
        ends, ended = model.contact_batch(y0, state.t, params, j, self.horizon)
        end_x = np.array([e.x for e in ends])
        if not ended:
            return end_x, [None] * B, end_x.copy()
        e0 = ends[0]
        t_hit = model.next_contact(e0, self.horizon)
        if t_hit is None:
            pos = np.array([model.flight(e, self.horizon)[0][0] for e in ends])
            return end_x, [None] * B, pos
        x0, v0, q0 = (a[0] for a in model.flight(e0, t_hit))
        g0 = model.lowest_height(x0, q0)[0]
        rate = model.height_rate(x0, v0, q0, e0.omega)
        nxt, pos = [State(t_hit, x0, v0, q0, e0.omega.copy())], [x0]
        for e in ends[1:]:
            t_b = e.t + (t_hit - e0.t)
            if rate < 0.0:
                xb, _, qb = model.flight(e, t_b)
                t_b -= (model.lowest_height(xb[0], qb[0])[0] - g0) / rate
            xb, vb, qb = (a[0] for a in model.flight(e, t_b))
            nxt.append(State(t_b, xb, vb, qb, e.omega.copy()))
            pos.append(xb)
        return end_x, nxt, np.array(pos)


class _Layout:
    """Maps each segment's constants to a scaled, bounded parameter vector z."""

    def __init__(self, base: list, durations: list, mass: float, opt: RefitOptions):
        self.base = base
        self.tilt_max = np.radians(opt.max_deflection_deg)
        self.per = 2 + (2 if self.tilt_max > 0 else 0)
        self.r_scale = [mass / max(d, 1e-6) for d in durations]
        self.k_log = np.log(opt.kappa_range)
        self.r_max = opt.damping_range

    def z0(self, j: int) -> np.ndarray:
        p = self.base[j]
        z = [0.0, p.damping / self.r_scale[j]]
        if self.per == 4:
            z += [p.tilt[0] / self.tilt_max, p.tilt[1] / self.tilt_max]
        return np.array(z)

    def bounds(self, j: int):
        lo = [-self.k_log, 0.0] + ([-1.0, -1.0] if self.per == 4 else [])
        hi = [self.k_log, max(self.r_max, self.z0(j)[1] * 2)] + ([1.0, 1.0] if self.per == 4 else [])
        return np.array(lo), np.array(hi)

    def params(self, j: int, z: np.ndarray) -> ContactParams:
        tilt = (float(z[2] * self.tilt_max), float(z[3] * self.tilt_max)) if self.per == 4 else (0.0, 0.0)
        return ContactParams(float(self.base[j].kappa * np.exp(z[0])),
                             float(max(z[1], 0.0) * self.r_scale[j]), tilt)


class _SegmentCache:
    """Evaluations of one segment's problem: z bytes -> (residual, Jacobian, next start)."""

    def __init__(self):
        self.items = {}
        self.first_steps = {}
        self.last_jacobian = None

    def end(self, z):
        r, _, nxt, _ = self.items[z.tobytes()]
        return r, nxt

    def derivatives(self, z):
        """(d residual / dz, d next start (9) / dz or None) at z, if they were computed there."""
        _, J, _, D = self.items[z.tobytes()]
        return None if J is None else (J, D)


def _segment_problem(seg, layout, state, j, z_init, hi, seg_residual, reg, h0=None):
    """fun, jac (and their cache) of segment j from ``state`` for the LM.

    ``jac`` integrates the contact once for the constants and once more for each constant
    perturbed by EPS, in lockstep (``_Segments.run_batch``): the Jacobian and the residual
    there at about 2.5 times the cost of one contact, not one contact per column. ``fun``
    alone is one contact (the LM's trial steps).
    """
    cache = _SegmentCache()
    per = layout.per

    def evaluate(z, derivatives):
        key = z.tobytes()
        hit = cache.items.get(key)
        if hit is not None and (hit[1] is not None or not derivatives):
            return hit
        if not derivatives:
            end, nxt, pos = seg.run(state, layout.params(j, z), j, h0=h0)
            cache.items[key] = hit = (seg_residual(j, end, pos), None, nxt, None)
            cache.first_steps[key] = seg.first_step
            return hit
        steps = np.where(z + EPS > hi, -EPS, EPS)
        zs = [z] + [z + steps[i] * np.eye(per)[i] for i in range(per)]
        end_x, nxt, pos = seg.run_batch(state, [layout.params(j, zz) for zz in zs], j)
        r0 = seg_residual(j, end_x[0], pos[0])
        J = np.zeros((len(r0), per))
        for i in range(per):
            J[:, i] = (seg_residual(j, end_x[i + 1], pos[i + 1]) - r0) / steps[i]
        D = None
        if nxt[0] is not None and all(x is not None for x in nxt):
            D = np.array([_state_vector(nxt[i + 1], nxt[0]) for i in range(per)]).T / steps
        if hit is not None:           # keep the residual the LM already saw at this z
            r0, nxt0 = hit[0], hit[2]
            nxt = [nxt0] + list(nxt[1:])
        cache.items[key] = hit = (r0, J, nxt[0], D)
        cache.last_jacobian = np.vstack([J, reg * np.eye(per)])
        return hit

    def fun(z):
        return np.concatenate([evaluate(z, False)[0], reg * (z - z_init)])

    def jac(z):
        return np.vstack([evaluate(z, True)[1], reg * np.eye(per)])

    return fun, jac, cache


def _rotation_delta(q: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """Small world rotation vector taking q0 to q (2 vec(q q0*), sign-safe)."""
    d = rot.multiply(q, q0 * np.array([1.0, -1.0, -1.0, -1.0]))
    return 2.0 * d[1:4] * (1.0 if d[0] >= 0 else -1.0)


def _state_members(state: State, size: float, vscale: float):
    """Start rows (9,10) perturbing x, v and the orientation of ``state``, and their steps."""
    y = np.concatenate([state.x, state.v, state.q])
    rows, steps = [], []
    for k in range(3):
        r = y.copy()
        r[k] += EPS * size
        rows.append(r), steps.append(EPS * size)
    for k in range(3):
        r = y.copy()
        r[3 + k] += EPS * vscale
        rows.append(r), steps.append(EPS * vscale)
    for k in range(3):
        r = y.copy()
        r[6:10] = rot.multiply(rot.from_rotation_vector(EPS * np.eye(3)[k]), state.q)
        rows.append(r), steps.append(EPS)
    return np.array(rows), np.array(steps)


def _state_vector(s: State, ref: State) -> np.ndarray:
    """(9,) x, v and rotation of ``s`` relative to ``ref``."""
    return np.concatenate([s.x - ref.x, s.v - ref.v, _rotation_delta(s.q, ref.q)])
