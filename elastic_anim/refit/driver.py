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

This module is the public API and the sequential fit; the internals are ``refit_segments``
(one segment: evaluation, lockstep derivatives, its LM problem) and ``refit_fit`` (launch
velocity, joint fit).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..dynamics import BounceModel, ContactParams, State
from ..errors import CancelledError, ParameterError
from .lsq import levenberg_marquardt
from .fits import NORM_TOLERANCE, _fit_joint, _fit_launch, _launch_state, _reached
from .segments import EPS, FAST_RTOL, _Layout, _Segments, _segment_problem  # noqa: F401 (re-exports)
from ..dynamics import params_for_contact, run

MODES = ("auto", "joint", "sequential")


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


def refit(model: BounceModel, start: State, contact: ContactParams, segments: list,
          duration: float, original, targets: dict, options: RefitOptions | None = None,
          progress=None) -> RefitResult:
    """Fit per-bounce constants so the markers of ``original`` move to ``targets``.

    Args:
        model, start, contact, segments, duration: what produced ``original`` (a Trajectory).
        targets: {(kind, j): (3,) m} for kinds "start"/"end" (``markers.redistribute`` gives
            one for every marker).
        progress: called with the done fraction in [0, 1] after each fitted segment and at
            the end; returning True cancels with CancelledError (nothing is returned).
    """
    opt = options or RefitOptions()
    opt.validate()

    def tick(fraction: float) -> None:
        if progress is not None and progress(fraction):
            raise CancelledError("refit cancelled")

    saved = model.contact_memo
    model.contact_memo = {}          # the final run finds the contacts the fit integrated
    try:
        return _refit(model, start, contact, segments, duration, original, targets, opt, tick)
    finally:
        model.contact_memo = saved


def _refit(model, start, contact, segments, duration, original, targets, opt, tick) -> RefitResult:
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
        tick(0.5 * (j + 1) / n)         # the joint stage (if any) and the final run follow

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

    tick(0.9)
    fitted = [layout.params(j, z) for j, z in enumerate(chosen)]
    launch = State(start.t, start.x.copy(), v0.copy(), start.q.copy(), start.omega.copy())
    traj = run(model, launch, contact, fitted, duration)
    residuals, messages, total = _report(traj, tgt, length, opt)
    tick(1.0)
    return RefitResult(segments=fitted, launch_velocity=v0, trajectory=traj, targets=tgt,
                       residuals=residuals, messages=messages, mode=mode, iterations=iterations,
                       seconds=time.perf_counter() - t0, total_error=total, bounce_length=length)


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
