"""Parameters, states and phases of the rigid simulation, and its bounds (no physics here).

Units: SI throughout; time s, positions m, velocities m/s, quaternions w, x, y, z.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..budgets import check_time
from ..errors import ParameterError, SimulationError

#: A contact that needs more accepted + rejected steps than this is refused (too stiff).
MAX_STEPS_PER_CONTACT = 200_000
#: A simulation with more flight + contact phases than this is refused (endless chatter).
MAX_PHASES = 20_000
#: Deadline checks cost a clock read: loops look at the clock once every this many steps.
DEADLINE_STRIDE = 64
#: Largest tilt of F_hat the constants may carry (rad): beyond it the push would point away.
MAX_TILT = 0.5 * np.pi
#: Coulomb coefficient mu of the RIGID model when none is given (rubber-ish on a floor).
DEFAULT_FRICTION = 0.5
#: Default relative tolerance of the contact integration: contact start and end times within
#: 1e-5 s of a tight reference over ten damped bounces (``tests/engine/test_accuracy.py``; 1e-6
#: gave 2e-4 s, 2e-8 1.1e-5 s; tighter gains little, the faceted mesh's kinks set the floor).
DEFAULT_RTOL = 1e-8
#: The tolerance that trades accuracy for speed (Blender's Accuracy: Draft, ``"tolerance"`` in a
#: scene): 0.3-0.5 times the force evaluations, contact times within ~5e-4 s over ten bounces.
DRAFT_RTOL = 1e-6
#: The two contact models: 'rigid' (the default) and 'paper' (equation (1) as published).
CONTACT_MODELS = ("rigid", "paper")
DEFAULT_CONTACT_MODEL = "rigid"


@dataclass(frozen=True)
class ContactParams:
    """Constants of one bounce.

    ``kappa`` N/m^3 (> 0), contact damping ``damping`` N s/m (>= 0), an optional
    ``tilt`` (2,) rad: a deflection of F_hat about two axes tangent to the collider (a
    bumpy-floor tilt of the PAPER model; only the refit sets it, within a user limit), and
    the Coulomb coefficient ``friction`` mu (>= 0, RIGID model only; keyword).
    """

    kappa: float
    damping: float = 0.0
    tilt: tuple = (0.0, 0.0)
    friction: float = DEFAULT_FRICTION

    def __post_init__(self):
        if not np.isfinite(self.kappa) or self.kappa <= 0:
            raise ParameterError("kappa", f"must be a positive stiffness in N/m^3, got {self.kappa}")
        if not np.isfinite(self.damping) or self.damping < 0:
            raise ParameterError("damping", f"must be zero or a positive N s/m, got {self.damping}")
        tilt = tuple(float(a) for a in self.tilt)
        if len(tilt) != 2 or not all(np.isfinite(tilt)) or max(map(abs, tilt)) > MAX_TILT:
            raise ParameterError("tilt", f"must be two angles within +-90 degrees (rad), got {self.tilt}")
        object.__setattr__(self, "tilt", tilt)
        if not np.isfinite(self.friction) or self.friction < 0:
            raise ParameterError("friction", f"must be zero or a positive coefficient, got {self.friction}")
        object.__setattr__(self, "friction", float(self.friction))


@dataclass
class State:
    """Rigid state at time ``t`` (s): centre of mass ``x`` (3,) m, velocity ``v`` (3,) m/s,
    orientation ``q`` (4,) w,x,y,z and angular velocity ``omega`` (3,) rad/s (world frame)."""

    t: float
    x: np.ndarray
    v: np.ndarray
    q: np.ndarray
    omega: np.ndarray

    def copy(self) -> "State":
        return State(self.t, self.x.copy(), self.v.copy(), self.q.copy(), self.omega.copy())


@dataclass
class FlightPhase:
    """Closed-form flight from ``start`` until ``t1`` (s)."""

    start: State
    t1: float


@dataclass
class ContactPhase:
    """Integrated contact: step end points, arrays (k,) t, (k,3) x, v, a, (k,4) q, dq/dt.

    ``peak_volume`` m^3 is the largest V seen on an accepted step; ``ended`` is False when
    the simulated time ran out during contact; ``end`` the state at the located end (or at
    the time limit); ``first_step`` s the first accepted step (the next contact starts
    with it); ``t_needed`` s the furthest time a step proposed (a memoised phase is valid
    for any later time limit); ``evaluations`` the force law's (the integration's cost).
    """

    index: int
    collider: int
    params: ContactParams
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    peak_volume: float
    ended: bool
    end: State = field(repr=False, default=None)
    first_step: float = 0.0
    t_needed: float = 0.0
    evaluations: int = 0


class Deadline:
    """A wall-clock budget of ``limit`` seconds from now (None: unlimited) for one loop."""

    def __init__(self, limit: float | None):
        self.limit = limit
        self.at = np.inf if limit is None else time.perf_counter() + limit

    def check(self, what: str, n_step: int):
        """Raise SimulationError once the budget is spent (reads the clock every
        ``DEADLINE_STRIDE`` calls only)."""
        if n_step % DEADLINE_STRIDE == DEADLINE_STRIDE - 1:
            self.check_clock(what)

    def check_clock(self, what: str):
        """Raise SimulationError if this loop's budget or the caller's time budget
        (``budgets.check_time``) is spent (reads the clock now)."""
        check_time()
        if time.perf_counter() > self.at:
            raise SimulationError(f"{what} took longer than {self.limit:g} s; the contact is "
                                  f"too stiff for the mass or the range too long")
