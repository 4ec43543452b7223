"""``simulate``: run the bounce (RIGID or PAPER contact model) from an initial state and
return a ``Trajectory``."""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from .. import blas
from .. import rotation as rot
from ..budgets import check_time
from ..errors import CancelledError, ParameterError, SimulationError
from ..limits import check_bounces, check_dynamics
from .model import BounceModel
from .state import DEFAULT_CONTACT_MODEL, DEFAULT_RTOL, MAX_PHASES, ContactParams, FlightPhase, State
from .trajectory import Trajectory


def params_for_contact(j: int, contact: ContactParams, segments: Sequence[ContactParams]) -> ContactParams:
    """Constants of contact j: segment j's if given, else the last segment before it, else the base."""
    if segments:
        return segments[min(j, len(segments) - 1)]
    return contact


def _vector(name: str, value, size: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (size,) or not np.isfinite(arr).all():
        raise ParameterError(name, f"must be {size} finite numbers, got {value!r}")
    return arr


def initial_state(position, velocity, orientation, angular_velocity) -> State:
    """Validated state at t = 0 (orientation normalised)."""
    q = _vector("orientation", orientation, 4)
    if np.linalg.norm(q) < 1e-12:
        raise ParameterError("orientation", "quaternion must be non-zero")
    return State(0.0, _vector("position", position, 3), _vector("velocity", velocity, 3),
                 rot.normalize(q), _vector("angular_velocity", angular_velocity, 3))


def simulate(body, colliders, gravity=(0.0, 0.0, -9.81), position=None, velocity=(0.0, 0.0, 0.0),
             orientation=(1.0, 0.0, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0),
             contact: ContactParams = ContactParams(2.5e5, 0.0),
             segments: Sequence[ContactParams] = (), air_drag: float = 0.0,
             duration: float = 3.0, rtol: float = DEFAULT_RTOL,
             progress: Callable[[float], bool] | None = None,
             contact_model: str = DEFAULT_CONTACT_MODEL) -> Trajectory:
    """Simulate the bouncing body for ``duration`` seconds.

    Args:
        body: ``ElasticBody``; ``position`` (3,) is where its centre of mass starts
            (default: where it is), orientation (4,) w,x,y,z relative to the mesh as given.
        colliders: list of ``PlaneCollider`` and ``MeshCollider``.
        contact: constants used by every contact without a segment override.
        segments: entry j applies from contact j on (a later entry overrides it).
        progress: called with the simulated fraction in [0, 1]; return True to cancel
            (raises ``CancelledError``).
        contact_model: 'rigid' (default) or 'paper' (``BounceModel``).
    """
    if not np.isfinite(duration) or duration <= 0:
        raise ParameterError("duration", f"must be a positive number of seconds, got {duration}")
    if not isinstance(contact, ContactParams):
        raise ParameterError("contact", "must be a ContactParams")
    check_dynamics(body.mass, body.bounding_radius, [contact, *segments], air_drag, duration, rtol)
    model = BounceModel(body, colliders, gravity, air_drag, rtol, contact_model=contact_model)
    start = initial_state(body.center_of_mass if position is None else position,
                          velocity, orientation, angular_velocity)
    check_bounces(body.mass, body.bounding_radius, [contact, *segments], air_drag, duration,
                  (model.gravity, start.x, start.v),
                  [(c.point, c.normal) for c in model.colliders if hasattr(c, "normal")], rtol)
    return run(model, start, contact, list(segments), duration, progress)


def run(model: BounceModel, start: State, contact: ContactParams, segments: list,
        duration: float, progress=None) -> Trajectory:
    """Phase loop of ``simulate`` on a prepared model (used by the refit too), with BLAS held
    to ``blas.SMALL_WORK_THREADS``: its products are small and many (see ``blas``)."""
    with blas.Threads(blas.SMALL_WORK_THREADS):
        return _phases(model, start, contact, segments, duration, progress)


def _phases(model, start, contact, segments, duration, progress) -> Trajectory:
    phases = []
    state = start
    j = 0
    h0 = None
    in_contact = model.lowest_height(state.x, state.q)[0] < 0.0
    while state.t < duration:
        check_time()
        if len(phases) > MAX_PHASES:
            raise SimulationError(f"more than {MAX_PHASES} phases; the body is chattering on the "
                                  f"collider (raise damping or shorten the range)")
        if not in_contact:
            t_hit = model.next_contact(state, duration)
            t1 = duration if t_hit is None else t_hit
            phases.append(FlightPhase(state.copy(), t1))
            if t_hit is None:
                break
            state = model.flight_state(state, t_hit)
            in_contact = True
        else:
            phase = model.contact(state, params_for_contact(j, contact, segments), j, duration, h0)
            h0 = phase.first_step
            phases.append(phase)
            j += 1
            state = phase.end
            if not phase.ended:
                break
            in_contact = False
        if progress is not None and progress(min(state.t / duration, 1.0)):
            raise CancelledError("simulation cancelled")
    if progress is not None and progress(1.0):
        raise CancelledError("simulation cancelled")       # asked during the last phase
    return Trajectory(model, phases, duration)
