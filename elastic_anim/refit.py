"""Refit the constants of every bounce so the simulated markers pass through targets.

Segment j runs from the start of contact j to the start of contact j+1 and owns
(kappa_j, R_j) (and, opt-in, a tilt of F_hat within +-``max_deflection_deg``). Its markers
are ``end j`` and ``start j+1``. Only contact phases are integrated; flights are closed form
(``BounceModel``), so one segment costs one contact integration, and derivatives are finite
differences of single segments, never of whole simulations.

* ``sequential`` (the paper): segment by segment, starting from the state the previous
  fitted segment ends in, minimise the squared distance of its markers to their targets.
* ``joint``: all segments at once (bounded least squares with a small pull towards the
  starting values), the Jacobian assembled segment-wise from cached contact-start states.
* ``auto`` (default): sequential, then joint from there; keeps joint if it lowers the error.
* ``fit_launch_velocity``: the launch velocity also moves, so ``start 0`` can be reached.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .dynamics import BounceModel, ContactParams, State
from .errors import ParameterError
from .lsq import levenberg_marquardt
from .simulate import params_for_contact, run

MODES = ("auto", "joint", "sequential")
FAST_RTOL = 1e-5          # tolerance of the model that only feeds Jacobians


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

    ``fast`` shares the mesh but integrates at a looser tolerance: it only feeds Jacobians
    (which steer the iteration); every residual the fit accepts comes from ``model``.
    """

    def __init__(self, model: BounceModel, horizon: float):
        self.model = model
        self.fast = BounceModel(model.body, model.colliders, model.gravity, model.air_drag,
                                rtol=max(model.rtol, FAST_RTOL))
        self.horizon = horizon

    def run(self, state: State, params: ContactParams, j: int, fast: bool = False):
        """-> (end position (3,), next start state or None, next start position (3,))."""
        model = self.fast if fast else self.model
        phase = model.contact(state, params, j, self.horizon)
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
    state = first
    for j in range(n):
        if state is None:
            z_seq.append(layout.z0(j))
            continue
        z_init = layout.z0(j)

        def fun(z, j=j, state=state, z_init=z_init, fast=False):
            end, _, nxt_pos = seg.run(state, layout.params(j, z), j, fast)
            return np.concatenate([seg_residual(j, end, nxt_pos), reg * (z - z_init)])

        lo, hi = layout.bounds(j)
        nres = len(seg_residual(j, np.zeros(3), np.zeros(3)))
        z, _, it, _ = levenberg_marquardt(fun, _fast_jacobian(fun, hi), z_init, lo, hi,
                                          _reached(nres, opt.tolerance), opt.max_iterations)
        iterations += it
        z_seq.append(z)
        _, state, _ = seg.run(state, layout.params(j, z), j)

    chosen, mode = z_seq, "sequential"
    seq_done = _reached(10**9, opt.tolerance)(np.concatenate(
        _chain(seg, layout, first, n, z_seq, seg_residual))) if opt.mode == "auto" else False
    if opt.mode == "joint" or (opt.mode == "auto" and not seq_done):
        z_joint, it = _fit_joint(seg, layout, first, n, z_seq, seg_residual, reg, opt)
        iterations += it
        if opt.mode == "joint":
            chosen, mode = z_joint, "joint"
        else:
            e_seq = _total(seg, layout, first, n, z_seq, seg_residual)
            e_joint = _total(seg, layout, first, n, z_joint, seg_residual)
            if e_joint < e_seq * (1 - 1e-9):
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


def _fast_jacobian(fun, hi, step=1e-3):
    """Forward differences of ``fun(z, fast=True)`` (the loose-tolerance model)."""

    def jac(z):
        f0 = fun(z, fast=True)
        J = np.empty((len(f0), len(z)))
        for i in range(len(z)):
            h = step * max(1.0, abs(z[i]))
            if z[i] + h > hi[i]:
                h = -h
            zp = z.copy()
            zp[i] += h
            J[:, i] = (fun(zp, fast=True) - f0) / h
        return J

    return jac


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

    def fun(z):
        s = _launch_state(model, start, v_init + z * scale, duration)
        pos = s.x if s is not None else start.x + 1e3 * length
        return np.concatenate([(pos - target) / length, 10 * reg * z])

    def jac(z, step=1e-6):
        f0 = fun(z)
        return np.stack([(fun(z + step * e) - f0) / step for e in np.eye(3)], axis=1)

    big = np.full(3, 10.0)
    z, _, it, _ = levenberg_marquardt(fun, jac, np.zeros(3), -big, big, _reached(3, 1e-4), 30)
    return v_init + z * scale, it


def _chain(seg, layout, first, n, zs, seg_residual, start_at=0, states=None, fast=False):
    """Residuals of all segments from segment ``start_at`` on; fills ``states`` (contact starts)."""
    out = []
    state = first if start_at == 0 else states[start_at]
    for j in range(start_at, n):
        if states is not None:
            states[j] = state
        if state is None:
            out.append(np.full(len(seg_residual(j, np.zeros(3), np.zeros(3))), 1e3))
            continue
        end, state, nxt = seg.run(state, layout.params(j, zs[j]), j, fast)
        out.append(seg_residual(j, end, nxt))
    return out


def _total(seg, layout, first, n, zs, seg_residual) -> float:
    return float(sum((r ** 2).sum() for r in _chain(seg, layout, first, n, zs, seg_residual)))


def _fit_joint(seg, layout, first, n, z_start, seg_residual, reg, opt):
    """All segments at once; Jacobian column of segment j re-simulates only from contact j."""
    per = layout.per
    z_ref = np.concatenate([layout.z0(j) for j in range(n)])
    bounds = [layout.bounds(j) for j in range(n)]
    lo = np.concatenate([b[0] for b in bounds])
    hi = np.concatenate([b[1] for b in bounds])
    cache = {}

    def split(z):
        return [z[j * per:(j + 1) * per] for j in range(n)]

    def fun(z):
        states = [None] * n
        parts = _chain(seg, layout, first, n, split(z), seg_residual, 0, states)
        cache["z"], cache["states"], cache["parts"] = z.copy(), states, parts
        return np.concatenate(parts + [reg * (z - z_ref)])

    def jac(z):
        if "z" not in cache or not np.array_equal(cache["z"], z):
            fun(z)
        states = cache["states"]
        # Base and perturbed runs both on the fast model, so their difference is consistent.
        parts = _chain(seg, layout, first, n, split(z), seg_residual, 0, None, True)
        sizes = [len(p) for p in parts]
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        J = np.zeros((offsets[-1] + len(z), len(z)))
        for col in range(len(z)):
            j = col // per
            step = 1e-3 * max(1.0, abs(z[col]))
            if z[col] + step > hi[col]:
                step = -step
            zp = z.copy()
            zp[col] += step
            tail = _chain(seg, layout, first, n, split(zp), seg_residual, j, list(states), True)
            J[offsets[j]:offsets[-1], col] = (np.concatenate(tail) - np.concatenate(parts[j:])) / step
        J[offsets[-1]:, :] = reg * np.eye(len(z))
        return J

    z0 = np.clip(np.concatenate(z_start), lo, hi)
    nres = len(np.concatenate(_chain(seg, layout, first, n, z_start, seg_residual)))
    z, _, it, _ = levenberg_marquardt(fun, jac, z0, lo, hi, _reached(nres, opt.tolerance),
                                      opt.max_iterations, broyden=True)
    return split(z), it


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
