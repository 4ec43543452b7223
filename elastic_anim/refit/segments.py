"""The refit's segment problem: evaluate one segment and its lockstep derivatives.

Segment j is contact j from its start state, then the closed-form flight to contact j+1
(``SegmentRunner.run``); its markers are ``end j`` and ``start j+1`` and ``SegmentTargets``
turns where they land into scaled residuals. ``SegmentLayout`` maps the segment's constants
(kappa, R, optional tilt) to a scaled, bounded vector z, and ``segment_problem`` gives the LM
its residual and Jacobian in z, the Jacobian from one lockstep integration of the constants
perturbed by ``EPS`` (``SegmentRunner.run_batch``, ``BounceModel.contact_batch``).
``state_members``/``state_vector`` perturb and compare start states for the joint fit's
chain rule (``joint``).
"""

from __future__ import annotations

import numpy as np

from .. import rotation as rot
from ..dynamics import DEFAULT_RTOL, BounceModel, ContactParams, State
from .options import MAX_FIT_FRICTION, RefitOptions

#: Perturbation of the scaled constants z (and, times the size / a speed, of a start state)
#: for lockstep derivatives: small against the fit's steps, large against rtol's noise.
EPS = 1e-6

#: The lockstep derivatives integrate at this tolerance, or the model's if tighter: at Draft's
#: 1e-6 the friction-dominated rows are wrong (d end vx / d log kappa of a sliding ball 4.5
#: times the central difference, against 16 % at 1e-8), and Draft refits of out-of-reach
#: drags crawled on the steps they misled (segment 0 of a 5 cm drag: 24 trial runs, not 5).
DERIVATIVE_RTOL = DEFAULT_RTOL

#: The refit looks for contacts up to ``duration + HORIZON_FACTOR * max(1 s, duration)``: a
#: target may ask for a contact later than the frame range had it.
HORIZON_FACTOR = 5.0

#: Scaled residual (bounce lengths) of a marker whose contact never happens: far worse than
#: any reachable answer, finite so the LM can still compare costs.
MISSING_RESIDUAL = 1e3

#: A trial contact still going after this many times the longest contact of the original
#: motion has come to rest on the floor (a trial damping near critical): its end marker
#: does not exist, and integrating the resting body to the horizon costs ten times a
#: bounce (the LM's rejected steps of a drag out of reach did exactly that). Contact
#: durations scale like kappa^(-1/3) on a round body, 2.7x over the whole kappa range.
STICK_FACTOR = 10.0

#: Shortest contact duration (s) used to scale R (guards a contact that ended at once).
MIN_CONTACT_SECONDS = 1e-6

#: R's upper bound is at least this multiple of its starting value (z units).
DAMPING_HEADROOM = 2

_CONJUGATE = np.array([1.0, -1.0, -1.0, -1.0])      # q -> q* (w, x, y, z)


def refit_horizon(duration: float) -> float:
    """Latest time (s) the refit integrates to, for a frame range of ``duration`` s."""
    return duration + HORIZON_FACTOR * max(1.0, duration)


class SegmentTargets:
    """The scaled residuals of each segment's markers against their targets.

    ``targets`` {(kind, j): (3,) m}; ``length`` m (residuals are in bounce lengths);
    ``n`` the number of contacts (segment n-1 has no ``start n``).
    """

    def __init__(self, targets: dict, length: float, n: int):
        self.targets = targets
        self.length = length
        self.n = n

    def __call__(self, j: int, end: np.ndarray | None, next_pos: np.ndarray | None) -> np.ndarray:
        """(3k,) residuals of segment j's targeted markers from ``end`` (3,) m, the end of
        contact j, and ``next_pos`` (3,) m, the start of contact j+1 (``kinds`` order);
        ``end`` None: contact j never ended (``missing``)."""
        if end is None:
            return self.missing(j)
        out = []
        if ("end", j) in self.targets:
            out.append((end - self.targets[("end", j)]) / self.length)
        if ("start", j + 1) in self.targets and j + 1 < self.n:
            out.append((next_pos - self.targets[("start", j + 1)]) / self.length)
        return np.concatenate(out) if out else np.zeros(0)

    def kinds(self, j: int) -> list:
        """The kinds of segment j's targeted markers, in residual order ("end", "start")."""
        return [k for k in ("end", "start")
                if (k, j + (k == "start")) in self.targets and (k == "end" or j + 1 < self.n)]

    def size(self, j: int) -> int:
        """Number of residuals of segment j (3 per targeted marker)."""
        return 3 * len(self.kinds(j))

    def missing(self, j: int) -> np.ndarray:
        """Residuals of segment j when its contact never happens."""
        return np.full(self.size(j), MISSING_RESIDUAL)


class SegmentRunner:
    """Evaluates segments: contact j from a state, then the flight to contact j+1.

    Residuals and their lockstep derivatives come from ``model`` itself: a looser tolerance
    drifts by millimetres over a few bounces (the polyhedron's rolling), more than a marker
    tolerance. ``horizon`` (s) bounds every contact and flight (``refit_horizon``);
    ``contact_limit`` (s, default: none) bounds each contact's duration in ``run`` (a
    contact longer than that has come to rest: ``STICK_FACTOR``).
    """

    def __init__(self, model: BounceModel, horizon: float, contact_limit: float | None = None):
        self.model = model
        self.horizon = horizon
        self.contact_limit = contact_limit
        #: First step size (s) of the last contact ``run`` integrated.
        self.first_step = None

    def contact_end(self, state: State) -> float:
        """Latest time (s) a contact starting at ``state`` is integrated to."""
        if self.contact_limit is None:
            return self.horizon
        return min(self.horizon, state.t + self.contact_limit)

    def run(self, state: State, params: ContactParams, j: int, h0=None):
        """-> (end position (3,) m, next start state or None, next start position (3,) m);
        (None, None, None) when the contact has not ended by ``contact_end``.

        ``h0`` is the first step size (s), as ``simulate.run`` passes it (the previous
        contact's first step): with the model's contact memo on, the refit's final ``run``
        then finds the phases it already integrated. The phase's own first step is left in
        ``self.first_step``.
        """
        model = self.model
        phase = model.contact(state, params, j, self.contact_end(state), h0)
        self.first_step = phase.first_step
        end = phase.end
        if not phase.ended:
            return None, None, None
        t_hit = model.next_contact(end, self.horizon)
        if t_hit is None:
            x, v, q = model.flight(end, self.horizon)
            return end.x.copy(), None, x[0]
        nxt = model.flight_state(end, t_hit)
        return end.x.copy(), nxt, nxt.x.copy()

    def run_batch(self, state: State, params: list, j: int, starts: np.ndarray | None = None):
        """Segment j for members in lockstep (``BounceModel.contact_batch``); member 0 is the
        reference run, the others nearby perturbations of its constants (``params``, B
        ``ContactParams``) or its start (``starts`` (B,10) x m, v m/s, q; default: all at
        ``state``).

        Returns (ends (B,3) m, next start States or None (B,), next start positions (B,3) m);
        the members' contact ends and landings are placed to first order from member 0's.
        Integrated at ``DERIVATIVE_RTOL`` whatever the model's tolerance.
        """
        model = self.model
        B = len(params)
        y0 = np.tile(model.row(state), (B, 1)) if starts is None else starts
        ends, ended = model.contact_batch(y0, state.t, params, j, self.horizon,
                                          rtol=min(model.rtol, DERIVATIVE_RTOL))
        end_x = np.array([e.x for e in ends])
        if not ended:
            return end_x, [None] * B, end_x.copy()
        e0 = ends[0]
        t_hit = model.next_contact(e0, self.horizon)
        if t_hit is None:
            pos = np.array([model.flight(e, self.horizon)[0][0] for e in ends])
            return end_x, [None] * B, pos
        first = model.flight_state(e0, t_hit)
        x0, v0, q0 = first.x, first.v, first.q
        g0 = model.lowest_height(x0, q0)[0]
        rate = model.height_rate(x0, v0, q0, first.omega)
        nxt, pos = [first], [x0]
        for e in ends[1:]:
            t_b = e.t + (t_hit - e0.t)
            if rate < 0.0:
                xb, _, qb = model.flight(e, t_b)
                t_b -= (model.lowest_height(xb[0], qb[0])[0] - g0) / rate
            nb = model.flight_state(e, t_b)
            nxt.append(nb)
            pos.append(nb.x)
        return end_x, nxt, np.array(pos)


class SegmentLayout:
    """Maps each segment's constants to a scaled, bounded parameter vector z.

    z = (log(kappa / kappa_0), R / (m / T_c)[, tilt_x / tilt_max, tilt_y / tilt_max][, mu]):
    ``per`` = 2, plus 2 with a tilt, plus 1 with ``fit_friction``. ``base``: each contact's
    starting ``ContactParams``; ``durations``: each contact's original duration T_c (s);
    ``mass`` kg. With ``opt.single_precision`` the constants a residual is evaluated at are
    rounded to float32 (``params``): the fit then simulates exactly what Blender will store,
    and the refit's final run finds those contacts already integrated (the model's contact
    memo) instead of integrating every contact again at constants a rounding away. The
    lockstep derivatives perturb by ``EPS`` (1e-6, below float32's 6e-8 only by 16x), so
    their members take the unrounded constants (``exact_params``).
    """

    def __init__(self, base: list, durations: list, mass: float, opt: RefitOptions):
        self.base = base
        self.single = bool(opt.single_precision)
        self.tilt_max = np.radians(opt.max_deflection_deg)
        self.tilted = self.tilt_max > 0
        self.fits_friction = bool(opt.fit_friction)
        self.per = 2 + (2 if self.tilted else 0) + (1 if self.fits_friction else 0)
        self.r_scale = [mass / max(d, MIN_CONTACT_SECONDS) for d in durations]
        self.k_log = np.log(opt.kappa_range)
        self.r_max = opt.damping_range

    def z0(self, j: int) -> np.ndarray:
        """(per,) z of segment j's starting constants."""
        p = self.base[j]
        z = [0.0, p.damping / self.r_scale[j]]
        if self.tilted:
            z += [p.tilt[0] / self.tilt_max, p.tilt[1] / self.tilt_max]
        if self.fits_friction:
            z += [p.friction]
        return np.array(z)

    def bounds(self, j: int):
        """(lo (per,), hi (per,)) of segment j's z."""
        lo = [-self.k_log, 0.0] + ([-1.0, -1.0] if self.tilted else [])
        hi = [self.k_log, max(self.r_max, self.z0(j)[1] * DAMPING_HEADROOM)] + ([1.0, 1.0] if self.tilted else [])
        if self.fits_friction:
            lo, hi = lo + [0.0], hi + [max(MAX_FIT_FRICTION, self.base[j].friction)]
        return np.array(lo), np.array(hi)

    def params(self, j: int, z: np.ndarray) -> ContactParams:
        """Segment j's ``ContactParams`` (kappa N/m^3, R N s/m, tilt rad, mu) at z (per,),
        rounded to float32 with single precision (what a residual is evaluated at)."""
        p = self.exact_params(j, z)
        return single_precision(p) if self.single else p

    def exact_params(self, j: int, z: np.ndarray) -> ContactParams:
        """``params`` without the float32 rounding (the lockstep derivatives' members)."""
        tilt = (float(z[2] * self.tilt_max), float(z[3] * self.tilt_max)) if self.tilted else (0.0, 0.0)
        friction = float(max(z[-1], 0.0)) if self.fits_friction else self.base[j].friction
        return ContactParams(float(self.base[j].kappa * np.exp(z[0])),
                             float(max(z[1], 0.0) * self.r_scale[j]), tilt, friction=friction)


def single_precision(p: ContactParams) -> ContactParams:
    """``p`` with kappa, R, tilt and mu rounded to the nearest float32."""
    f = [float(np.float32(x)) for x in (p.kappa, p.damping, p.tilt[0], p.tilt[1], p.friction)]
    return ContactParams(f[0], f[1], (f[2], f[3]), friction=f[4])


class SegmentCache:
    """Evaluations of one segment's problem: z bytes -> (residual, Jacobian, next start, dS/dz).

    ``first_steps``: z bytes -> first step (s) of that contact; ``last_jacobian``: the last
    Jacobian computed, with its regularization rows ((m + per, per)).
    """

    def __init__(self):
        self.items = {}
        self.first_steps = {}
        self.last_jacobian = None

    def end(self, z):
        """(residual (m,), next start State or None) at z."""
        r, _, nxt, _ = self.items[z.tobytes()]
        return r, nxt

    def derivatives(self, z):
        """(d residual / dz (m, per), d next start (9,) / dz (9, per) or None) at z, or None if
        they were not computed there."""
        _, J, _, D = self.items[z.tobytes()]
        return None if J is None else (J, D)


def segment_problem(seg: SegmentRunner, layout: SegmentLayout, state: State, j: int,
                    z_init: np.ndarray, hi: np.ndarray, seg_residual: SegmentTargets, reg: float,
                    h0=None):
    """fun, jac (and their ``SegmentCache``) of segment j from ``state`` for the LM.

    ``jac`` integrates the contact once for the constants and once more for each constant
    perturbed by EPS, in lockstep (``SegmentRunner.run_batch``): the Jacobian and the residual
    there at about 2.5 times the cost of one contact, not one contact per column. ``fun``
    alone is one contact (the LM's trial steps). ``reg`` weighs the pull towards ``z_init``.
    """
    cache = SegmentCache()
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
        end_x, nxt, pos = seg.run_batch(state, [layout.exact_params(j, zz) for zz in zs], j)
        r0 = seg_residual(j, end_x[0], pos[0])
        J = np.zeros((len(r0), per))
        for i in range(per):
            J[:, i] = (seg_residual(j, end_x[i + 1], pos[i + 1]) - r0) / steps[i]
        D = None
        if nxt[0] is not None and all(x is not None for x in nxt):
            D = np.array([state_vector(nxt[i + 1], nxt[0]) for i in range(per)]).T / steps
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
    """(3,) small world rotation vector (rad) taking q0 to q (2 vec(q q0*), sign-safe)."""
    d = rot.multiply(q, q0 * _CONJUGATE)
    return 2.0 * d[1:4] * (1.0 if d[0] >= 0 else -1.0)


def state_members(model: BounceModel, state: State, vscale: float):
    """Start rows (9, model.state_size) perturbing x (by EPS * ``model.size`` m), v (by
    EPS * ``vscale`` m/s) and the orientation (by EPS rad) of ``state`` (the world angular
    velocity kept), and their steps (9,)."""
    size = model.size
    rows, steps = [], []
    for k in range(3):
        s = state.copy()
        s.x[k] += EPS * size
        rows.append(model.row(s)), steps.append(EPS * size)
    for k in range(3):
        s = state.copy()
        s.v[k] += EPS * vscale
        rows.append(model.row(s)), steps.append(EPS * vscale)
    for k in range(3):
        s = state.copy()
        s.q = rot.multiply(rot.from_rotation_vector(EPS * np.eye(3)[k]), state.q)
        rows.append(model.row(s)), steps.append(EPS)
    return np.array(rows), np.array(steps)


def state_vector(s: State, ref: State) -> np.ndarray:
    """(9,) x (m), v (m/s) and rotation (rad) of ``s`` relative to ``ref``."""
    return np.concatenate([s.x - ref.x, s.v - ref.v, _rotation_delta(s.q, ref.q)])
