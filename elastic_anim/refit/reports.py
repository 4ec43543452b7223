"""How close a refit came: per-marker errors and a plain-words sentence for each miss."""

from __future__ import annotations

import numpy as np

from .markers import marker_order
from .options import RefitOptions


def report(traj, targets: dict, length: float, opt: RefitOptions) -> tuple[list, list, float]:
    """Errors of ``traj``'s markers against ``targets`` {(kind, j): (3,) m}.

    Returns (residuals [{"contact", "kind", "error" m or None}] in path order, one message
    per marker further than ``opt.tolerance * length`` (m) from its target or missing, the
    root of the summed squared errors in m).
    """
    got = {}
    for c in traj.contacts:
        got[("start", c.index)] = c.start_position
        if c.end_time is not None:
            got[("end", c.index)] = c.end_position
    residuals, messages, total = [], [], 0.0
    limit = opt.tolerance * length
    for key in sorted(targets, key=marker_order):
        kind, j = key
        if key not in got:
            residuals.append({"contact": j, "kind": kind, "error": None})
            messages.append(f"{kind} {j}: the refit motion has no such contact within the frame "
                            f"range; move the marker closer or extend the range")
            continue
        err = float(np.linalg.norm(got[key] - targets[key]))
        total += err * err
        residuals.append({"contact": j, "kind": kind, "error": err})
        if err > limit:
            messages.append(why(kind, j, err, length, opt))
    return residuals, messages, float(np.sqrt(total))


def why(kind: str, j: int, err: float, length: float, opt: RefitOptions) -> str:
    """One sentence: marker (kind, j) is ``err`` m from its target, and what would reach it."""
    share = 100.0 * err / length
    head = f"{kind} {j}: {err:.3g} m from its target ({share:.1f}% of a bounce)"
    if kind == "start" and j == 0 and not opt.fit_launch_velocity:
        return head + "; only the launch velocity moves the first landing: enable 'Fit launch velocity'"
    if opt.max_deflection_deg == 0.0:
        return head + ("; kappa and R cannot reach it (a sideways or too far move): allow a floor tilt "
                       "(max deflection) or move it less")
    return head + "; out of reach within the kappa, R and tilt limits: move it less or widen the limits"
