"""Refit the constants of every bounce so the simulated markers pass through targets.

Segment j runs from the start of contact j to the start of contact j+1 and owns
(kappa_j, R_j) (and, opt-in, a tilt of F_hat within +-``max_deflection_deg``). Its markers
are ``end j`` and ``start j+1``. Only contact phases are integrated; flights are closed form
(``BounceModel``), so one segment costs one contact integration from the previous segment's
end state, never a simulation from t = 0.

Derivatives: one lockstep integration of the contact with its constants (and, for the joint
fit, its start state) perturbed (``BounceModel.contact_batch``) gives every column at once,
about 2.5 contacts' worth instead of one contact per column; the ends of contact and the
landings of the perturbed runs are placed to first order. The LM takes Broyden updates from
there, a bounce starts from the previous bounce's Jacobian, and a fit stops once every marker
is within tolerance or no step can move them by a meaningful amount (``NORM_TOLERANCE``).
While the refit runs the model keeps its contact phases (``contact_memo``), so the final
re-simulation reuses the contacts the fit already integrated.

* ``sequential`` (the paper): segment by segment, starting from the state the previous
  fitted segment ends in, minimise the squared distance of its markers to their targets.
* ``joint``: all segments at once (bounded least squares with a small pull towards the
  starting values); the chain rule carries a change of segment j through the later ones.
* ``auto`` (default): sequential, then joint from there; keeps joint if it lowers the error.
* ``fit_launch_velocity``: the launch velocity also moves, so ``start 0`` can be reached.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import rotation as rot
from .dynamics import BounceModel, ContactParams, State
from .errors import ParameterError
from .lsq import levenberg_marquardt
from .simulate import params_for_contact, run

MODES = ("auto", "joint", "sequential")
FAST_RTOL = 1e-5          # tolerance of ``_Segments.fast`` (rough answers only)
#: A fit stops when a step would move the scaled residual norm by less than this fraction of
#: the tolerance (a plateau of unreachable targets).
NORM_TOLERANCE = 0.1


@dataclass
class RefitOptions:
    """Controls of the refit. ``kappa_range``: kappa stays within [k0/f, k0*f];
    ``damping_range``: R stays within [0, f * m / T_c] (T_c the contact's original duration);
    ``regularization``: weight of the pull towards the starting values; ``tolerance``: a
    marker is reached when its error is below this fraction of the mean bounce length."""

    mode: str = "auto"
    fit_launch_velocity: bool = False
    max_deflection_deg: float = 0.0
    kappa_range: float = 20.0
    damping_range: float = 40.0
    regularization: float = 1e-6
    tolerance: float = 1e-3
    max_iterations: int = 15

    def validate(self):
        if self.mode not in MODES:
            raise ParameterError("mode", f"must be one of {', '.join(MODES)}, got {self.mode!r}")
        if not 0.0 <= self.max_deflection_deg <= 45.0:
            raise ParameterError("max_deflection_deg", f"must be within 0..45, got {self.max_deflection_deg}")
        if self.kappa_range < 1.0 or self.damping_range <= 0.0:
            raise ParameterError("kappa_range", "ranges must be >= 1 (kappa) and > 0 (damping)")


@dataclass
class RefitResult:
    """Fitted constants, the new trajectory and how close each marker came to its target."""

    segments: list
    launch_velocity: np.ndarray
    trajectory: object
    targets: dict                     # {(kind, j): (3,)}
    residuals: list                   # [{"contact", "kind", "error"}] error in m
    messages: list                    # one plain sentence per unreachable marker
    mode: str
    iterations: int
    seconds: float
    total_error: float = 0.0
    bounce_length: float = 0.0
    extra: dict = field(default_factory=dict)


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


def refit(model: BounceModel, start: State, contact: ContactParams, segments: list,
          duration: float, original, targets: dict, options: RefitOptions | None = None) -> RefitResult:
    """Fit per-bounce constants so the markers of ``original`` move to ``targets``.

    Args:
        model, start, contact, segments, duration: what produced ``original`` (a Trajectory).
        targets: {(kind, j): (3,) m} for kinds "start"/"end" (``markers.redistribute`` gives
            one for every marker).
    """
    opt = options or RefitOptions()
    opt.validate()
    saved = model.contact_memo
    model.contact_memo = {}          # the final run finds the contacts the fit integrated
    try:
        return _refit(model, start, contact, segments, duration, original, targets, opt)
    finally:
        model.contact_memo = saved


def _refit(model, start, contact, segments, duration, original, targets, opt) -> RefitResult:
    t0 = time.perf_counter()
    n = len(original.contacts)
    if n == 0:
        raise ParameterError("targets", "the trajectory has no contact: nothing to refit")
    base = [params_for_contact(j, contact, segments) for j in range(n)]
    durations = [(c.end_time or duration) - c.start_time for c in original.contacts]
    layout = _Layout(base, durations, model.mass, opt)
    seg = _Segments(model, duration + 5.0 * max(1.0, duration))
    markers = original.marker_positions()
    length = float(np.mean(np.linalg.norm(np.diff(markers[::2], axis=0), axis=1))) if n > 1 else model.size
    length = max(length, model.size)
    tgt = {k: np.asarray(v, float) for k, v in targets.items() if k[0] in ("start", "end")}

    def seg_residual(j, end, nxt_pos):
        out = []
        if ("end", j) in tgt:
            out.append((end - tgt[("end", j)]) / length)
        if ("start", j + 1) in tgt and j + 1 < n:
            out.append((nxt_pos - tgt[("start", j + 1)]) / length)
        return np.concatenate(out) if out else np.zeros(0)

    v0 = start.v.copy()
    iterations = 0
    reg = np.sqrt(opt.regularization)
    if opt.fit_launch_velocity and ("start", 0) in tgt:
        v0, it = _fit_launch(model, start, tgt[("start", 0)], length, duration, reg)
        iterations += it
    first = _launch_state(model, start, v0, duration)

    # ---- sequential: each segment from the state the fitted previous one ends in
    z_seq = []
    seq_parts, seq_states, seq_derivs = [], [], []
    prev_jac, prev_kinds = None, []
    h0 = None
    state = first
    for j in range(n):
        nres = len(seg_residual(j, np.zeros(3), np.zeros(3)))
        seq_states.append(state)
        if state is None:
            z_seq.append(layout.z0(j))
            seq_parts.append(np.full(nres, 1e3))
            seq_derivs.append(None)
            continue
        z_init = layout.z0(j)
        lo, hi = layout.bounds(j)
        fun, jac, cache = _segment_problem(seg, layout, state, j, z_init, hi, seg_residual, reg, h0)
        # Bounces are alike: start from the previous bounce's Jacobian, updated by Broyden
        # steps and recomputed (lockstep) only when it misleads a step.
        kinds = [k for k in ("end", "start") if (k, j + (k == "start")) in tgt and (k == "end" or j + 1 < n)]
        guess = None
        if prev_jac is not None and set(kinds) <= set(prev_kinds):
            rows = [prev_kinds.index(k) * 3 + i for k in kinds for i in range(3)]
            guess = np.vstack([prev_jac[rows], prev_jac[len(prev_kinds) * 3:]])
        z, _, it, _ = levenberg_marquardt(fun, jac, z_init, lo, hi,
                                          _reached(nres, opt.tolerance), opt.max_iterations,
                                          norm_tolerance=NORM_TOLERANCE * opt.tolerance,
                                          broyden=True, jac0=guess, trust_updates=True)
        if cache.last_jacobian is not None:
            prev_jac, prev_kinds = cache.last_jacobian, kinds
        iterations += it
        z_seq.append(z)
        r_j, state = cache.end(z)
        h0 = cache.first_steps.get(z.tobytes())
        seq_parts.append(r_j)
        seq_derivs.append(cache.derivatives(z))

    chosen, mode = z_seq, "sequential"
    seq_done = _reached(10**9, opt.tolerance)(np.concatenate(seq_parts)) if opt.mode == "auto" else False
    if opt.mode == "joint" or (opt.mode == "auto" and not seq_done):
        z_joint, it, e_seq, e_joint = _fit_joint(seg, layout, first, n, z_seq, seg_residual, reg, opt,
                                                 (seq_states, seq_parts, seq_derivs))
        iterations += it
        if opt.mode == "joint":
            chosen, mode = z_joint, "joint"
        elif e_joint < e_seq * (1 - 1e-9):
            chosen, mode = z_joint, "joint"

    fitted = [layout.params(j, z) for j, z in enumerate(chosen)]
    launch = State(start.t, start.x.copy(), v0.copy(), start.q.copy(), start.omega.copy())
    traj = run(model, launch, contact, fitted, duration)
    residuals, messages, total = _report(traj, tgt, length, opt)
    return RefitResult(segments=fitted, launch_velocity=v0, trajectory=traj, targets=tgt,
                       residuals=residuals, messages=messages, mode=mode, iterations=iterations,
                       seconds=time.perf_counter() - t0, total_error=total, bounce_length=length)


def _reached(n_marker_residuals: int, tolerance: float):
    """Stop test: every marker (3 scaled residuals each) within a tenth of the tolerance."""

    def done(r):
        m = r[:n_marker_residuals].reshape(-1, 3)
        return len(m) == 0 or float(np.linalg.norm(m, axis=1).max()) < 0.1 * tolerance

    return done


EPS = 1e-6               # perturbation of the scaled constants for lockstep derivatives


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


def _launch_state(model: BounceModel, start: State, v0: np.ndarray, duration: float):
    s = State(start.t, start.x.copy(), v0.copy(), start.q.copy(), start.omega.copy())
    if model.lowest_height(s.x, s.q)[0] < 0.0:
        return s
    t_hit = model.next_contact(s, duration + 5.0 * max(1.0, duration))
    if t_hit is None:
        return None
    x, v, q = model.flight(s, t_hit)
    return State(t_hit, x[0], v[0], q[0], s.omega.copy())


def _fit_launch(model, start, target, length, duration, reg):
    """Launch velocity whose flight lands (starts contact 0) at ``target``; least change."""
    v_init = start.v.copy()
    scale = max(float(np.linalg.norm(v_init)), np.sqrt(np.linalg.norm(model.gravity) * model.size), 1e-3)

    landings = {}

    def landing(z):
        key = z.tobytes()
        if key not in landings:
            landings[key] = _launch_state(model, start, v_init + z * scale, duration)
        return landings[key]

    def fun(z):
        s = landing(z)
        pos = s.x if s is not None else start.x + 1e3 * length
        return np.concatenate([(pos - target) / length, 10 * reg * z])

    def jac_fd(z, step=1e-6):
        f0 = fun(z)
        return np.stack([(fun(z + step * e) - f0) / step for e in np.eye(3)], axis=1)

    def jac(z):
        # Closed form without drag: the landing x = x0 + v0 tau + g tau^2 / 2 with tau where
        # the lowest height G(tau, v0) = 0; dG/dv0 = n tau (the spin does not depend on v0).
        s = landing(z)
        if model.drag_rate != 0.0 or s is None or s.t <= start.t:
            return jac_fd(z)
        tau = s.t - start.t
        _, which = model.lowest_height(s.x, s.q)
        rate = model.height_rate(s.x, s.v, s.q, s.omega)
        if rate >= 0.0:
            return jac_fd(z)
        dtau = -tau * model.colliders[which].normal / rate
        J = (tau * np.eye(3) + np.outer(s.v, dtau)) * (scale / length)
        return np.vstack([J, 10 * reg * np.eye(3)])

    big = np.full(3, 10.0)
    z, _, it, _ = levenberg_marquardt(fun, jac, np.zeros(3), -big, big, _reached(3, 1e-4), 30)
    return v_init + z * scale, it


def _chain(seg, layout, first, n, zs, seg_residual, start_at=0, states=None, fast=False):
    """Residuals of all segments from segment ``start_at`` on; fills ``states`` (contact starts)."""
    out = []
    state = first if start_at == 0 else states[start_at]
    h0 = None
    for j in range(start_at, n):
        if states is not None:
            states[j] = state
        if state is None:
            out.append(np.full(len(seg_residual(j, np.zeros(3), np.zeros(3))), 1e3))
            continue
        end, state, nxt = seg.run(state, layout.params(j, zs[j]), j, fast, h0 if start_at == 0 else None)
        h0 = seg.first_step
        out.append(seg_residual(j, end, nxt))
    return out


def _fit_joint(seg, layout, first, n, z_start, seg_residual, reg, opt, known=None):
    """All segments at once. The Jacobian is exact to first order and costs one lockstep
    integration per segment: each contact is run with its constants and its start state
    perturbed, and the chain rule carries a change of segment j through the later ones.

    ``known``: (start states, residual parts, per-segment (dr/dz, dS/dz)) of the sequential
    fit at ``z_start``, reused for the first evaluation and Jacobian there.
    """
    per = layout.per
    z_ref = np.concatenate([layout.z0(j) for j in range(n)])
    bounds = [layout.bounds(j) for j in range(n)]
    lo = np.concatenate([b[0] for b in bounds])
    hi = np.concatenate([b[1] for b in bounds])
    cache = {}
    model = seg.model
    vscale = max(np.sqrt(np.linalg.norm(model.gravity) * model.size), 1e-6)

    def split(z):
        return [z[j * per:(j + 1) * per] for j in range(n)]

    def fun(z):
        if "z" in cache and np.array_equal(cache["z"], z):
            return np.concatenate(cache["parts"] + [reg * (z - z_ref)])
        states = [None] * n
        parts = _chain(seg, layout, first, n, split(z), seg_residual, 0, states)
        cache["z"], cache["states"], cache["parts"] = z.copy(), states, parts
        return np.concatenate(parts + [reg * (z - z_ref)])

    def jac(z):
        if "z" not in cache or not np.array_equal(cache["z"], z):
            fun(z)
        states, parts = cache["states"], cache["parts"]
        reuse = known is not None and np.array_equal(z, z_known)
        zs = split(z)
        sizes = [len(p) for p in parts]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        J = np.zeros((offsets[-1] + len(z), len(z)))
        A, C, D, P = [None] * n, [None] * n, [None] * n, [None] * n
        for j in range(n):
            state = states[j]
            if state is None:
                continue
            steps = np.where(zs[j] + EPS > hi[j * per:(j + 1) * per], -EPS, EPS)
            own = 0 if reuse and known[2][j] is not None else per
            params = [layout.params(j, zs[j])] + [
                layout.params(j, zs[j] + steps[i] * np.eye(per)[i]) for i in range(own)]
            y = np.concatenate([state.x, state.v, state.q])
            starts = [np.tile(y, (own + 1, 1))]
            chain_on = j > 0          # how its start moves the later segments (none move 0's)
            if chain_on:
                rows, s_steps = _state_members(state, model.size, max(vscale, float(np.linalg.norm(state.v))))
                starts.append(rows)
                params += [params[0]] * len(rows)
            if len(params) == 1:
                A[j], D[j] = known[2][j]
                continue
            end_x, nxt, pos = seg.run_batch(state, params, j, np.vstack(starts))
            r0 = seg_residual(j, end_x[0], pos[0])
            res = [seg_residual(j, end_x[b], pos[b]) - r0 for b in range(1, len(params))]
            if own:
                A[j] = np.array(res[:per]).T.reshape(len(r0), per) / steps
            else:
                A[j] = known[2][j][0]
            if nxt[0] is not None and all(x is not None for x in nxt):
                dS = np.array([_state_vector(nxt[b], nxt[0]) for b in range(1, len(params))]).T
                D[j] = dS[:, :own] / steps if own else known[2][j][1]
                if chain_on:
                    P[j] = dS[:, own:] / s_steps
            elif not own:
                D[j] = known[2][j][1]
            if chain_on:
                C[j] = np.array(res[own:]).T.reshape(len(r0), 9) / s_steps
        for j in range(n):
            if A[j] is None:
                continue
            J[offsets[j]:offsets[j + 1], j * per:(j + 1) * per] = A[j]
            T = D[j]
            for k in range(j + 1, n):
                if T is None or C[k] is None:
                    break
                J[offsets[k]:offsets[k + 1], j * per:(j + 1) * per] = C[k] @ T
                T = P[k] @ T if P[k] is not None else None
        J[offsets[-1]:, :] = reg * np.eye(len(z))
        return J

    z0 = np.clip(np.concatenate(z_start), lo, hi)
    z_known = z0.copy()
    if known is not None and np.array_equal(z0, np.concatenate(z_start)):
        cache["z"], cache["states"], cache["parts"] = z0.copy(), list(known[0]), list(known[1])
    else:
        known = None
    r_start = fun(z0)
    nres = len(np.concatenate(cache["parts"]))
    e_start = float(r_start[:nres] @ r_start[:nres])
    z, r, it, _ = levenberg_marquardt(fun, jac, z0, lo, hi, _reached(nres, opt.tolerance),
                                      opt.max_iterations, broyden=True,
                                      norm_tolerance=NORM_TOLERANCE * opt.tolerance,
                                      trust_updates=True)
    return split(z), it, e_start, float(r[:nres] @ r[:nres])


def _report(traj, tgt, length, opt):
    """Per-marker residuals and a plain-words message for every marker out of tolerance."""
    got = {}
    for c in traj.contacts:
        got[("start", c.index)] = c.start_position
        if c.end_time is not None:
            got[("end", c.index)] = c.end_position
    residuals, messages, total = [], [], 0.0
    limit = opt.tolerance * length
    for key in sorted(tgt, key=lambda k: (k[1], k[0] == "end")):
        kind, j = key
        if key not in got:
            residuals.append({"contact": j, "kind": kind, "error": None})
            messages.append(f"{kind} {j}: the refit motion has no such contact within the frame "
                            f"range; move the marker closer or extend the range")
            continue
        err = float(np.linalg.norm(got[key] - tgt[key]))
        total += err * err
        residuals.append({"contact": j, "kind": kind, "error": err})
        if err > limit:
            messages.append(_why(kind, j, err, length, opt))
    return residuals, messages, float(np.sqrt(total))


def _why(kind, j, err, length, opt) -> str:
    share = 100.0 * err / length
    head = f"{kind} {j}: {err:.3g} m from its target ({share:.1f}% of a bounce)"
    if kind == "start" and j == 0 and not opt.fit_launch_velocity:
        return head + "; only the launch velocity moves the first landing: enable 'Fit launch velocity'"
    if opt.max_deflection_deg == 0.0:
        return head + "; kappa and R cannot reach it (a sideways or too far move): allow a floor tilt (max deflection) or move it less"
    return head + "; out of reach within the kappa, R and tilt limits: move it less or widen the limits"


def targets_from_moves(original, moved: dict, pinned=(), redistribute: bool = True,
                       fit_launch_velocity: bool = False) -> dict:
    """Targets for every marker after the artist moved some (see ``markers.redistribute``).

    Without launch-velocity fitting nothing can move ``start 0``, so it is pinned (it stays
    where it is) unless it was moved itself. With ``redistribute`` False only the moved
    markers get targets.
    """
    from .markers import extract_markers, path_length_at, redistribute as spread

    moved = {tuple(k): np.asarray(v, float) for k, v in moved.items()}
    if not redistribute:
        return {k: v for k, v in moved.items() if k[0] != "launch"}
    marks = extract_markers(original)
    pins = set(tuple(p) for p in pinned)
    if not fit_launch_velocity:
        pins.add(("start", 0))
    arc = path_length_at(original, np.array([m.time for m in marks]))
    pos = spread(marks, arc, moved, pins)
    return {m.key: pos[i] for i, m in enumerate(marks) if m.kind != "launch"}
