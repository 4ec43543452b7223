"""A small bounded Levenberg-Marquardt for the refit's few-parameter problems.

Why not scipy.optimize.least_squares: the refit needs to stop as soon as every marker is
within tolerance (not at a generic relative tolerance) and to take Jacobians from a cheaper
model than the residuals; both are simplest with an explicit loop. Deterministic.
"""

from __future__ import annotations

import numpy as np


def levenberg_marquardt(fun, jac, z0, lo, hi, done, max_iterations: int = 20,
                        min_relative_decrease: float = 1e-3, broyden: bool = False):
    """Minimise |fun(z)|^2 over the box lo <= z <= hi.

    Args:
        fun: z (p,) -> residuals (m,).
        jac: z (p,) -> (m, p) Jacobian (may be approximate).
        done: residuals -> bool, stop when True (e.g. every marker within tolerance).
        broyden: update the Jacobian by rank-one (Broyden) corrections after accepted steps
            instead of recomputing it; it is recomputed only when a step fails. For
            problems whose Jacobian costs many residual evaluations (the joint fit).
    Returns (z, residuals, iterations, residual evaluations).
    """
    z = np.clip(np.asarray(z0, dtype=float), lo, hi)
    r = fun(z)
    cost = float(r @ r)
    lam = 1e-3
    evals = 1
    it = 0
    J = None
    fresh = False           # J was computed at z (not a Broyden update)
    for it in range(1, max_iterations + 1):
        if done(r):
            break
        if J is None or not broyden:
            J, fresh = jac(z), True
        g = J.T @ r
        # Active set: a variable on a bound that the gradient pushes further out stays there;
        # the step is solved for the others only (a clipped full step can stall on a bound).
        free = ~(((z <= lo) & (g > 0)) | ((z >= hi) & (g < 0)))
        if not free.any():
            break
        A = J[:, free].T @ J[:, free]
        scale = np.diag(A).copy()
        scale[scale <= 0] = 1.0
        improved = False
        for _ in range(12):
            dz = np.zeros_like(z)
            dz[free] = np.linalg.solve(A + lam * np.diag(scale), -g[free])
            zn = np.clip(z + dz, lo, hi)
            if np.array_equal(zn, z):
                break
            rn = fun(zn)
            evals += 1
            cn = float(rn @ rn)
            if cn < cost:
                decrease = (cost - cn) / max(cost, 1e-300)
                if broyden:
                    step = zn - z
                    J = J + np.outer(rn - r - J @ step, step) / float(step @ step)
                    fresh = False
                z, r, cost = zn, rn, cn
                lam = max(lam / 5.0, 1e-9)
                improved = True
                break
            lam *= 5.0
        if not improved and broyden and not fresh:
            J, fresh = jac(z), True     # the updated Jacobian misled the step: recompute
            continue
        if not improved or decrease < min_relative_decrease:
            break
    return z, r, it, evals

