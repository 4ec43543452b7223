"""A small bounded Levenberg-Marquardt for the refit's few-parameter problems.

Why not scipy.optimize.least_squares: the refit needs to stop as soon as every marker is
within tolerance (not at a generic relative tolerance) and to take Jacobians from a cheaper
model than the residuals; both are simplest with an explicit loop. Deterministic.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: Damping (lambda) of the first step, relative to the diagonal of J^T J.
LAMBDA_START = 1e-3
#: lambda is divided by this after an accepted step and multiplied after a rejected one.
LAMBDA_FACTOR = 5.0
#: Smallest lambda: keeps the damped normal equations well posed on a flat direction.
LAMBDA_MIN = 1e-9
#: Trial steps (each with a larger lambda) before an iteration gives up.
MAX_TRIALS = 12
#: Out of reach: the least-damped step of the Jacobian is predicted (linear model) to gain
#: less than this fraction of |fun| without reaching the targets (``reachable``).
PLATEAU_GAIN = 0.1
#: Floor of the cost when the relative decrease is computed (a zero cost is a perfect fit).
TINY_COST = 1e-300


class Fit(NamedTuple):
    """``levenberg_marquardt``'s result: z (p,), its residuals (m,), the iterations and
    residual evaluations, and whether the fit ``settled``: it stopped on ``done``, or on a
    decision taken with a Jacobian computed at its z (no free variable, no step that gains,
    a plateau), not on an iteration limit or a Broyden-updated Jacobian's say-so."""

    z: np.ndarray
    residuals: np.ndarray
    iterations: int
    evaluations: int
    settled: bool


def levenberg_marquardt(fun, jac, z0, lo, hi, done, max_iterations: int = 20,
                        min_relative_decrease: float = 1e-3, broyden: bool = False,
                        norm_tolerance: float = 0.0, jac0=None, trust_updates: bool = False,
                        max_trials: int = MAX_TRIALS, reachable=None):
    """Minimise |fun(z)|^2 over the box lo <= z <= hi.

    Args:
        fun: z (p,) -> residuals (m,) (dimensionless: the refit scales them).
        jac: z (p,) -> (m, p) Jacobian (may be approximate).
        z0, lo, hi: start and bounds (p,).
        done: residuals -> bool, stop when True (e.g. every marker within tolerance).
        broyden: update the Jacobian by rank-one (Broyden) corrections after accepted steps
            instead of recomputing it; it is recomputed only when a step fails or gains
            less than the stop tests ask (so the fit never stops on a stale one). For
            problems whose Jacobian costs many residual evaluations (the joint fit).
        norm_tolerance: stop when a step lowers |fun| by less than this, and do not even try
            a step whose predicted decrease (linear model) is smaller: on a plateau of
            unreachable targets the last digits are not worth a simulation each.
        jac0: a first Jacobian to start from (e.g. a similar problem's); with ``broyden`` it
            is only recomputed when it misleads a step.
        trust_updates: with ``broyden`` and ``norm_tolerance``, a Broyden-updated Jacobian
            that just gave a successful step may also end the fit (predicted decrease too
            small) without being recomputed first.
        max_trials: damped steps tried per iteration before giving up on it (each costs a
            residual evaluation).
        reachable: residuals -> bool, the targets count as reachable (e.g. every marker
            within a few tolerances). When the least-damped step of the Jacobian is
            predicted (linear model) neither to reach them nor to gain ``PLATEAU_GAIN`` of
            |fun|, the fit is on a plateau out of reach: a failed trial is not retried with
            more damping (every further trial is a shorter step that the model rates lower
            still). With a freshly computed Jacobian that ends the fit; a Broyden-updated
            one is recomputed first and asked again.
    Returns a ``Fit``.

    One loop on purpose (longer than our usual function): lambda, the Broyden state
    (``fresh``/``validated``) and the three stop tests are shared by the trial steps of an
    iteration and the next iteration; split up they would have to travel as a state object.
    """
    z = np.clip(np.asarray(z0, dtype=float), lo, hi)
    r = fun(z)
    cost = float(r @ r)
    lam = LAMBDA_START
    evals = 1
    it = 0
    J = None if jac0 is None else np.array(jac0, dtype=float)
    fresh = False           # J was computed at z (not a Broyden update)
    validated = False       # the last step with this (updated) J succeeded
    settled = False
    for it in range(1, max_iterations + 1):
        if done(r):
            settled = True
            break
        if J is None or not broyden:
            J, fresh = jac(z), True
        g = J.T @ r
        # Active set: a variable on a bound that the gradient pushes further out stays there;
        # the step is solved for the others only (a clipped full step can stall on a bound).
        free = ~(((z <= lo) & (g > 0)) | ((z >= hi) & (g < 0)))
        if not free.any():
            settled = fresh
            break
        A = J[:, free].T @ J[:, free]
        scale = np.diag(A).copy()
        scale[scale <= 0] = 1.0
        improved = False
        converged = False
        cost_before = cost
        out_of_reach = False    # J's least-damped step neither reaches nor gains much
        if reachable is not None:
            best = r + J @ (_damped_step(A, scale, g, free, LAMBDA_MIN, z, lo, hi) - z)
            out_of_reach = (not reachable(best)
                            and float(best @ best) > (1.0 - PLATEAU_GAIN) ** 2 * cost)
        for _ in range(max_trials):
            zn = _damped_step(A, scale, g, free, lam, z, lo, hi)
            if np.array_equal(zn, z):
                break
            if norm_tolerance > 0.0:
                predicted = r + J @ (zn - z)
                if np.sqrt(cost) - np.sqrt(float(predicted @ predicted)) < norm_tolerance:
                    converged = fresh or (trust_updates and validated)
                    break
            rn = fun(zn)
            evals += 1
            cn = float(rn @ rn)
            if cn < cost:
                decrease = (cost - cn) / max(cost, TINY_COST)
                if broyden:
                    step = zn - z
                    J = J + np.outer(rn - r - J @ step, step) / float(step @ step)
                    fresh = False
                z, r, cost = zn, rn, cn
                lam = max(lam / LAMBDA_FACTOR, LAMBDA_MIN)
                improved = True
                break
            if out_of_reach:
                break
            lam *= LAMBDA_FACTOR
        validated = improved
        if converged:
            settled = fresh
            break
        small_gain = improved and (decrease < min_relative_decrease or (
            norm_tolerance > 0.0 and np.sqrt(cost_before) - np.sqrt(cost) < norm_tolerance))
        if (not improved or small_gain) and broyden and not fresh:
            # The updated Jacobian misled the step or only crept: recompute it at z, so the
            # fit stops (or goes on) on a Jacobian of its own, never on a stale one.
            J, fresh = jac(z), True
            continue
        if not improved or small_gain:
            settled = fresh
            break
    return Fit(z, r, it, evals, settled)


def _damped_step(A, scale, g, free, lam: float, z, lo, hi) -> np.ndarray:
    """z after the Levenberg-Marquardt step of damping ``lam`` on the ``free`` variables
    (normal matrix A, its diagonal ``scale``, gradient g), clipped to the box."""
    dz = np.zeros_like(z)
    dz[free] = np.linalg.solve(A + lam * np.diag(scale), -g[free])
    return np.clip(z + dz, lo, hi)
