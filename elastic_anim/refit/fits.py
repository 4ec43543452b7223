"""The refit's fits: the launch velocity, and the segments one after the other (the paper).

``fit_launch`` moves the launch velocity so the first landing (``start 0``) reaches its
target (closed-form Jacobian without drag); ``launch_state`` is where a launch velocity
lands. ``fit_sequential`` fits each segment from the state the fitted previous one ends in.
``reached`` is the LM stop test shared with the joint fit (``joint``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..dynamics import BounceModel, State
from .lsq import levenberg_marquardt
from .options import RefitOptions
from .segments import (
    EPS,
    MISSING_RESIDUAL,
    SegmentLayout,
    SegmentRunner,
    SegmentTargets,
    refit_horizon,
    segment_problem,
)

#: A fit stops when a step would move the scaled residual norm by less than this fraction of
#: the tolerance (a plateau of unreachable targets).
NORM_TOLERANCE = 0.02

#: A fit is done when every marker is within this fraction of the tolerance. The final run
#: reuses the contacts the fit integrated (the contact memo; with single precision the fit
#: already evaluates the float32 constants), so it reports exactly the residuals the fit
#: stopped at; the factor 2 is a margin, not a drift allowance. (At 0.1 a reachable 6-bounce
#: refit took 21 iterations instead of 13.)
STOP_FRACTION = 0.5
#: A fit's linear model that brings every marker within this many tolerances counts the
#: targets as in reach (``lsq.levenberg_marquardt``'s ``reachable``): a near miss goes on
#: iterating as a reachable fit; only a clear one stops early as out of reach.
REACH_MARGIN = 3.0

#: Share of the progress the sequential stage reports (the joint stage and the final run
#: follow).
SEQUENTIAL_SHARE = 0.5

#: Launch fit: each velocity component may move by this many velocity scales.
LAUNCH_RANGE = 10.0
#: Launch fit: weight of the pull towards the original launch velocity, in units of the
#: refit's regularization (the launch moves every marker after it).
LAUNCH_PULL = 10
#: Launch fit: tolerance on ``start 0`` (a fraction of a bounce), tighter than a marker's
#: since every later marker starts from it.
LAUNCH_TOLERANCE = 1e-4
#: Launch fit: iterations of its (cheap, closed-form) LM.
LAUNCH_ITERATIONS = 30
#: Launch fit: smallest velocity scale (m/s), for a body dropped at rest without gravity.
MIN_LAUNCH_SCALE = 1e-3


def reached(n_marker_residuals: int | None, tolerance: float, fraction: float = STOP_FRACTION):
    """Stop test: every marker (3 scaled residuals each, the first ``n_marker_residuals``
    of the residual vector; None: all of it) within ``fraction`` of the tolerance."""

    def done(r):
        m = r[:n_marker_residuals].reshape(-1, 3)
        return len(m) == 0 or float(np.linalg.norm(m, axis=1).max()) < fraction * tolerance

    return done


def launch_state(model: BounceModel, start: State, v0: np.ndarray, duration: float):
    """The state where contact 0 starts when launched from ``start`` with velocity ``v0``
    (3,) m/s (``start`` itself if it already touches), or None if it never lands."""
    s = State(start.t, start.x.copy(), v0.copy(), start.q.copy(), start.omega.copy())
    if model.lowest_height(s.x, s.q)[0] < 0.0:
        return s
    t_hit = model.next_contact(s, refit_horizon(duration))
    if t_hit is None:
        return None
    return model.flight_state(s, t_hit)


def fit_launch(model: BounceModel, start: State, target: np.ndarray, length: float,
               duration: float, reg: float):
    """Launch velocity (3,) m/s whose flight lands (starts contact 0) at ``target`` (3,) m,
    with the least change; and the LM's iterations. ``length`` m scales the residual."""
    v_init = start.v.copy()
    scale = max(float(np.linalg.norm(v_init)), np.sqrt(np.linalg.norm(model.gravity) * model.size),
                MIN_LAUNCH_SCALE)

    landings = {}

    def landing(z):
        key = z.tobytes()
        if key not in landings:
            landings[key] = launch_state(model, start, v_init + z * scale, duration)
        return landings[key]

    def fun(z):
        s = landing(z)
        pos = s.x if s is not None else start.x + MISSING_RESIDUAL * length
        return np.concatenate([(pos - target) / length, LAUNCH_PULL * reg * z])

    def jac_fd(z, step=EPS):
        f0 = fun(z)
        return np.stack([(fun(z + step * e) - f0) / step for e in np.eye(3)], axis=1)

    def jac(z):
        # Closed form without drag: the landing x = x0 + v0 tau + g tau^2 / 2 with tau where
        # the lowest height G(tau, v0) = 0; dG/dv0 = n tau (the spin does not depend on v0).
        s = landing(z)
        if model.drag_rate != 0.0 or s is None or s.t <= start.t:
            return jac_fd(z)
        tau = s.t - start.t
        rate = model.height_rate(s.x, s.v, s.q, s.omega)
        if rate >= 0.0:
            return jac_fd(z)
        dtau = -tau * model.contact_normal(s.x, s.q) / rate
        J = (tau * np.eye(3) + np.outer(s.v, dtau)) * (scale / length)
        return np.vstack([J, LAUNCH_PULL * reg * np.eye(3)])

    big = np.full(3, LAUNCH_RANGE)
    fit = levenberg_marquardt(fun, jac, np.zeros(3), -big, big, reached(3, LAUNCH_TOLERANCE),
                              LAUNCH_ITERATIONS)
    return v_init + fit.z * scale, fit.iterations


@dataclass
class SequentialFit:
    """Per segment j: fitted z (per,), start state (or None: never reached), residuals
    (3k,), (d residual / dz, d next start / dz) or None, whether its fit ``settled``
    (``lsq.Fit``; False for a segment never reached); and the LM iterations in all."""

    z: list = field(default_factory=list)
    settled: list = field(default_factory=list)
    states: list = field(default_factory=list)
    parts: list = field(default_factory=list)
    derivatives: list = field(default_factory=list)
    iterations: int = 0


def fit_sequential(seg: SegmentRunner, layout: SegmentLayout, first: State | None,
                   targets: SegmentTargets, reg: float, opt: RefitOptions, tick) -> SequentialFit:
    """Fit segment by segment, each from the state the fitted previous one ends in.

    ``first``: where contact 0 starts (None: never); ``tick(fraction)`` after each segment.
    Bounces are alike: a segment starts from the previous one's Jacobian, updated by Broyden
    steps and recomputed (lockstep) only when it misleads a step, or before the fit stops
    on a plateau short of the targets (``trust_updates`` off): a stale Jacobian there ended
    a reachable bounce in a valley of kappa against R 2 tolerances off, and the joint fit
    that follows in ``auto`` cost five times the whole sequential fit.
    """
    n = targets.n
    fit = SequentialFit()
    prev_jac, prev_kinds = None, []
    h0 = None
    state = first
    for j in range(n):
        fit.states.append(state)
        if state is None:
            fit.z.append(layout.z0(j))
            fit.parts.append(targets.missing(j))
            fit.derivatives.append(None)
            fit.settled.append(False)
            continue
        z_init = layout.z0(j)
        lo, hi = layout.bounds(j)
        fun, jac, cache = segment_problem(seg, layout, state, j, z_init, hi, targets, reg, h0)
        kinds = targets.kinds(j)
        guess = None
        if prev_jac is not None and set(kinds) <= set(prev_kinds):
            rows = [prev_kinds.index(k) * 3 + i for k in kinds for i in range(3)]
            guess = np.vstack([prev_jac[rows], prev_jac[len(prev_kinds) * 3:]])
        fit_j = levenberg_marquardt(fun, jac, z_init, lo, hi,
                                    reached(targets.size(j), opt.tolerance), opt.max_iterations,
                                    norm_tolerance=NORM_TOLERANCE * opt.tolerance,
                                    broyden=True, jac0=guess, trust_updates=False,
                                    reachable=reached(targets.size(j), opt.tolerance, REACH_MARGIN))
        z, it = fit_j.z, fit_j.iterations
        fit.settled.append(fit_j.settled)
        if cache.last_jacobian is not None:
            prev_jac, prev_kinds = cache.last_jacobian, kinds
        fit.iterations += it
        fit.z.append(z)
        r_j, state = cache.end(z)
        h0 = cache.first_steps.get(z.tobytes())
        fit.parts.append(r_j)
        fit.derivatives.append(cache.derivatives(z))
        tick(SEQUENTIAL_SHARE * (j + 1) / n)
    return fit
