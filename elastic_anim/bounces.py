"""How many contacts a run has, estimated in closed form before it is integrated.

A body dropped or thrown at a plane collider bounces: a flight under gravity, a contact, a
flight, ... Without dissipation every bounce is as high as the first, so the count grows with
the duration and never stops; with contact damping or air drag the bounces decay until the
body rests on the plane. ``estimate_bounces`` follows that sequence bounce by bounce on one
plane (the normal motion only), with bounds chosen so the count is an upper bound on what the
integrator will see:

* the first impact speed ``u1 = sqrt(w^2 + 2 g h)`` m/s and time ``(u1 - w) / g`` s, from the
  clearance ``h`` m (centre height less the bounding radius), the approach speed ``w`` m/s
  (positive toward the plane) and gravity's component ``g`` m/s^2 toward the plane;
* a contact lasts at least ``pi t_c`` s: the half period of the stiffest penalty spring
  ``kappa A`` (``A = pi r^2``; a real cap penetrates less area, so it is softer and slower);
* a contact returns the speed times the restitution ``e = exp(-pi z / sqrt(1 - z^2))`` of
  that spring with the damping ratio ``z = t_c / (2 t_d)``, ``t_d = m / (R + c_air)`` s
  (``e = 0`` at ``z >= 1``: the contact sticks);
* a flight of ``T = 2 u / g`` s loses speed to the air drag rate ``lam = c_air / m`` 1/s as
  ``exp(-lam T / 3)`` (the energy lost over a parabola: the mean of v^2 is u^2 / 3; within
  2 % of the exact linear-drag flight for ``lam T`` up to 0.3);
* the real contact is softer than the stiffest spring, so it lasts longer and damps more:
  any restitution from 0 to ``e`` can happen. A lower one means shorter flights, hence
  more contacts within the duration but fewer before the body rests: the count is the
  largest over the restitutions ``e^1, e^2, e^4, ...``;
* a bounce slower than ``g t_c`` m/s (the speed of the body's own sag into the spring) does
  not leave the plane: the body rests from then on.

Used by ``limits.check_bounces``; pure arithmetic, no engine imports.
"""

from __future__ import annotations

import dataclasses
import math

#: Restitutions tried: e^1, e^2, e^4, ... e^(2^(DECAY_SCAN - 1)) (see ``estimate_bounces``).
DECAY_SCAN = 24


@dataclasses.dataclass(frozen=True)
class BounceEstimate:
    """Contacts (upper bound, stops counting past the caller's ``limit``), the first impact
    speed m/s, the time of a bounce cycle at that speed s, whether the bounces decay, and the
    time s from which the body rests on the plane (``math.inf``: it never does)."""

    contacts: int
    impact_speed: float
    cycle: float
    decays: bool
    rests_from: float


def restitution(t_c: float, t_d: float) -> float:
    """Speed ratio after / before one contact of the spring with time scale ``t_c`` s and
    damping time ``t_d`` s (``math.inf``: undamped, 1.0)."""
    zeta = t_c / (2.0 * t_d)
    if zeta >= 1.0:
        return 0.0
    return math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta))


def first_impact(clearance: float, approach: float, gravity: float) -> tuple[float, float]:
    """(time s, speed m/s) of the first impact on the plane, or (inf, 0) if it never comes.

    ``clearance`` m (<= 0: touching now), ``approach`` m/s toward the plane, ``gravity``
    m/s^2 toward the plane (<= 0: pulls away or along it)."""
    h = max(clearance, 0.0)
    if gravity <= 0.0:
        if h == 0.0:
            return 0.0, max(approach, 0.0)
        return (h / approach, approach) if approach > 0.0 else (math.inf, 0.0)
    speed = math.sqrt(approach * approach + 2.0 * gravity * h)
    return (speed - approach) / gravity, speed


def estimate_bounces(duration: float, clearance: float, approach: float, gravity: float,
                     t_c: float, t_d: float, drag_rate: float, limit: int) -> BounceEstimate:
    """Bounces on one plane within ``duration`` s (see the module doc for the model).

    Args: ``clearance`` m, ``approach`` m/s, ``gravity`` m/s^2 (as in ``first_impact``);
    ``t_c`` s the contact time scale, ``t_d`` s the contact's damping time (``math.inf``
    without damping), ``drag_rate`` 1/s the air drag per mass. Bounces that decay are
    counted one by one, and the count stops at ``limit + 1`` (the loop is bounded by it);
    bounces that do not decay are counted in closed form, whatever their number.
    """
    t, u = first_impact(clearance, approach, gravity)
    if t >= duration:
        return BounceEstimate(0, u, math.inf, False, math.inf)
    if gravity <= 0.0:                      # one contact, then the body leaves for good
        return BounceEstimate(1, u, math.inf, False, math.inf)
    e = restitution(t_c, t_d)
    decays = e < 1.0 or drag_rate > 0.0
    rest_speed = gravity * t_c
    cycle = math.pi * t_c + 2.0 * u / gravity
    if u <= rest_speed:
        return BounceEstimate(1, u, cycle, decays, t)
    if not decays:
        n = 1 + math.floor((duration - t) / cycle)
        return BounceEstimate(n, u, cycle, False, math.inf)
    # Any restitution up to e can happen (see the module doc): the most contacts over
    # e^1, e^2, e^4, ..., and the earliest rest.
    n, rests_from = 0, math.inf
    for j in range(DECAY_SCAN):
        count, rest = _decaying(duration, t, u, gravity, t_c, e, drag_rate, 2.0 ** j, limit)
        n, rests_from = max(n, count), min(rests_from, rest)
        if count == 1 or n > limit:             # rests after its first contact / refused
            break
    return BounceEstimate(n, u, cycle, True, rests_from)


def _decaying(duration: float, t: float, u: float, gravity: float, t_c: float, e: float,
              drag_rate: float, strength: float, limit: int) -> tuple[int, float]:
    """(contacts, rest time s) of bounces from the first impact at ``t`` s, ``u`` m/s, with
    the restitution ``e ** strength`` (see ``estimate_bounces``)."""
    e = e ** strength
    rest_speed = gravity * t_c
    n = 0
    while t < duration and n <= limit:
        n += 1
        t += math.pi * t_c
        u *= e
        if u <= rest_speed:
            return n, t
        flight = 2.0 * u / gravity
        t += flight
        u *= math.exp(-drag_rate * flight / 3.0)
    return n, math.inf

__all__ = ["DECAY_SCAN", "BounceEstimate", "estimate_bounces", "first_impact", "restitution"]
