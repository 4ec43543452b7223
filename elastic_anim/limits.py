"""The cost of a simulation, estimated before paying it, and the limits it must stay within.

Every check here runs before the engine integrates or allocates anything: it estimates the
work from the inputs and refuses what exceeds a named limit with a ``ParameterError`` whose
message says the estimate and what to change. The same checks run on the command line
(``scene.load_scene``, ``dynamics.simulate``) and in Blender (``operators/gather/checks.py``).

The estimates (SI units):

* frames: ``duration * fps + 1``;
* contact time scale ``t_c = sqrt(m / (kappa A))`` s, with ``A = pi r^2`` m^2 the largest
  cross-section the body can have (``r`` its bounding radius): the period / 2 pi of the
  stiffest penalty oscillator the contact can be;
* damping time ``t_d = m / (R + c_air)`` s: the contact's velocity decays at this rate;
* steps: the explicit integrator is stable for steps up to ``STABILITY * min(t_c, t_d)``,
  so a body resting on a collider for the whole duration needs
  ``duration / (STABILITY * min(t_c, t_d))`` steps (an upper bound for a damped body that
  bounces, then rests; an undamped body never rests and is only held to ``MIN_TIME_SCALE``);
* memory: the frame arrays and output, the recorded steps and, in Blender, keyframes and
  shape keys.

``budget`` is the caller's wall-clock and memory budget for a whole run (the CLI's
``--time-limit`` / ``--memory-limit``; Blender's add-on preferences give the same numbers to
the checks; defined in ``budgets``, re-exported here). It never changes what a run computes,
only whether it may run.
"""

from __future__ import annotations

import math

import numpy as np

from .bounces import estimate_bounces
from .budgets import (
    ADDRESS_HEADROOM,
    DEFAULT_MEMORY_LIMIT,
    DEFAULT_TIME_LIMIT,
    GB,
    add_budget_arguments,
    budget,
    budget_of,
    memory_limit,
    size_text,
)
from .errors import ParameterError

#: Most frames one bake (or one OUT.json) may have.
MAX_FRAMES = 1_000_000
#: Most integrator steps the estimate may reach (about 4 min at ~900 steps/s on one core).
MAX_STEPS = 200_000
#: Most contacts one run may have: the engine refuses more than 2e4 flight + contact phases
#: (``dynamics.MAX_PHASES``), so a run estimated beyond this is refused before it starts.
MAX_CONTACTS = 10_000
#: Accepted integrator steps of one bounce at ``REFERENCE_RTOL`` (measured 14-20 on spheres,
#: boxes and cylinders, whatever the time scale: the step follows the contact's own period).
STEPS_PER_CONTACT = 20
#: Shortest contact or damping time scale (s) that can be integrated: contact ends are
#: located to 1e-9 s (``dynamics.EVENT_TOL``), so a contact must last a hundred times longer.
MIN_TIME_SCALE = 1e-7
#: Largest magnitude of any input number (SI units): the engine squares and multiplies them
#: (norms, energies, clipped volumes), and beyond about 1e150 a square overflows float64.
MAX_MAGNITUDE = 1e100
#: Explicit Dormand-Prince steps are stable up to about this many time scales (its stability
#: region reaches -3.3 on the real axis).
STABILITY = 3.3
#: The step estimate never assumes a step longer than this (s): ``dynamics`` caps its steps.
LONGEST_STEP = 0.05
#: Relative tolerance the step estimate is calibrated at; a finer one takes more steps
#: (a fifth-order method: steps grow as tolerance^(-1/5)).
REFERENCE_RTOL = 1e-6
RTOL_ORDER = 5

#: Bytes per frame of the command line's output (the sampled arrays, the JSON objects).
BYTES_PER_FRAME_OUTPUT = 1_500
#: Bytes per recorded integrator step (state, derivative and time kept for dense output).
BYTES_PER_STEP = 700
#: Bytes per keyframe point in Blender, and the transform channels a bake keys per frame.
BYTES_PER_KEYFRAME = 120
KEYED_CHANNELS = 10
#: Bytes per vertex of one shape key (three float32 coordinates) and of its working copy.
BYTES_PER_KEY_VERTEX = 24


def _g(x: float) -> str:
    """A number in 3 significant digits (1e+07 style for the very large or small)."""
    return f"{x:.3g}"


def round_down(x: float) -> float:
    """``x`` > 0 rounded down to two significant digits (a bound that stays inside a limit)."""
    unit = 10.0 ** (math.floor(math.log10(x)) - 1)
    return math.floor(x / unit * (1 + 1e-12)) * unit


# ---------------------------------------------------------------- estimates
def cross_section(radius: float) -> float:
    """Largest cross-section (m^2) of a body of bounding radius ``radius`` m."""
    return math.pi * radius * radius


def contact_time(mass: float, kappa: float, radius: float) -> float:
    """Contact time scale sqrt(m / (kappa A)) s for ``mass`` kg, ``kappa`` N/m^3."""
    return math.sqrt(mass / (kappa * cross_section(radius)))


def damping_time(mass: float, damping: float, air_drag: float = 0.0) -> float:
    """Damping time m / (R + c_air) s (infinite without damping)."""
    rate = damping + air_drag
    return math.inf if rate <= 0.0 else mass / rate


def frame_count(duration: float, fps: float) -> float:
    """Frames (float, may be astronomically large) of ``duration`` s at ``fps``."""
    return math.floor(duration * fps) + 1.0


def rtol_factor(rtol: float) -> float:
    """How many times more steps ``rtol`` takes than ``REFERENCE_RTOL`` (never fewer)."""
    return max(1.0, (REFERENCE_RTOL / rtol) ** (1.0 / RTOL_ORDER))


def step_count(duration: float, time_scale: float, rtol: float = REFERENCE_RTOL) -> float:
    """Integrator steps (upper bound) of ``duration`` s in contact at ``time_scale`` s."""
    return duration / min(LONGEST_STEP, STABILITY * time_scale) * rtol_factor(rtol)


# ---------------------------------------------------------------- checks
def check_frames(duration: float, fps: float, field: str = "time",
                 bytes_per_frame: float = BYTES_PER_FRAME_OUTPUT, limit: float | None = None) -> int:
    """Refuse more than ``MAX_FRAMES`` frames or frame data over the memory budget.

    Returns the frame count. ``field`` names the input in the error (a JSON path, or a
    Blender setting's label); ``limit`` bytes (default: ``memory_limit()``).
    """
    n = frame_count(duration, fps)
    need = n * bytes_per_frame
    if n > MAX_FRAMES:
        raise ParameterError(field, f"{_g(duration)} s at {_g(fps)} fps is {_g(n)} frames "
                                    f"({size_text(need)}); at most {_g(MAX_FRAMES)} frames per "
                                    f"bake: lower fps or the duration")
    check_memory(need, field, f"{_g(n)} frames", "lower fps or the duration", limit)
    return int(n)


def check_memory(need: float, field: str, what: str, change: str, limit: float | None = None) -> None:
    """Refuse an estimate of ``need`` bytes over ``limit`` bytes (default: ``memory_limit()``;
    0: no limit)."""
    limit = memory_limit() if limit is None else (limit or math.inf)
    if need > limit:
        raise ParameterError(field, f"{what} need about {size_text(need)}, more than the "
                                    f"{size_text(limit)} memory budget: {change} (or raise "
                                    f"the memory limit)")


def check_dynamics(mass: float, radius: float, params, air_drag: float, duration: float,
                   rtol: float = REFERENCE_RTOL, names: dict | None = None) -> float:
    """Refuse a contact too fast to integrate or a run needing more than ``MAX_STEPS`` steps.

    Args:
        mass: kg; radius: bounding radius m; params: the ``ContactParams`` of every contact
            (base and segments: the stiffest and most damped one counts); air_drag N s/m;
            duration s; rtol the integrator's relative tolerance.
        names: field names for ``mass``, ``kappa``, ``damping`` in the error (default those).
    Returns the estimated steps.
    """
    names = {"mass": "mass", "kappa": "kappa", "damping": "damping", **(names or {})}
    kappa = max(p.kappa for p in params)
    damping = max(p.damping for p in params)
    t_c = contact_time(mass, kappa, radius)
    t_d = damping_time(mass, damping, air_drag)
    scale = min(t_c, t_d)
    steps = step_count(duration, scale, rtol)
    # Without dissipation the body never comes to rest: each bounce takes a few dozen steps
    # whatever the time scale (the phase count is bounded by ``dynamics.MAX_PHASES``).
    resting = damping + air_drag > 0.0
    if scale >= MIN_TIME_SCALE and (steps <= MAX_STEPS or not resting):
        return steps if resting else 0.0
    if t_d < t_c:
        # R above this damps in fewer steps than the limits allow: the contact would stick.
        r_max = round_down(mass / max(MIN_TIME_SCALE, duration / (MAX_STEPS * STABILITY)) * (1 - 1e-9))
        raise ParameterError(names["damping"], (
            f"damping {_g(damping)} N s/m on a {_g(mass)} kg body damps in {_g(t_d)} s (m/R): "
            f"the contact sticks and would need about {_g(steps)} integrator steps "
            f"(at most {_g(MAX_STEPS)}, time scales of at least {_g(MIN_TIME_SCALE)} s); "
            f"lower damping to at most {_g(r_max)} N s/m, raise the mass or shorten the duration"))
    raise ParameterError(names["mass"], (
        f"a {_g(mass)} kg body with kappa {_g(kappa)} N/m^3 over {_g(cross_section(radius))} m^2 "
        f"has contacts on a {_g(t_c)} s time scale (sqrt(m/(kappa A))) and would need about "
        f"{_g(steps)} integrator steps (at most {_g(MAX_STEPS)}, time scales of at least "
        f"{_g(MIN_TIME_SCALE)} s): raise the mass, lower kappa or shorten the duration"))


def check_bounces(mass: float, radius: float, params, air_drag: float, duration: float,
                  start, planes, rtol: float = REFERENCE_RTOL, names: dict | None = None) -> float:
    """Refuse a run with more than ``MAX_CONTACTS`` contacts or ``MAX_STEPS`` steps on any plane.

    Args: as ``check_dynamics``; ``start`` (gravity (3,) m/s^2, position (3,) m of the
    centre, velocity (3,) m/s); ``planes`` (point (3,) m, normal (3,)) pairs. The count is
    ``bounces.estimate_bounces`` with the stiffest kappa and the least damping of ``params``
    (the most contacts); a body that comes to rest is charged its resting steps too.
    ``names`` maps "duration" to the field the error names. Returns the estimated steps.
    """
    field = {"duration": "duration", **(names or {})}["duration"]
    gravity, position, velocity = start
    t_c = contact_time(mass, max(p.kappa for p in params), radius)
    least = min(p.damping for p in params)
    t_d = damping_time(mass, least, air_drag)
    scale = min(t_c, damping_time(mass, max(p.damping for p in params), air_drag))
    worst = 0.0
    for i, (point, normal) in enumerate(planes):
        norm = math.sqrt(_along(normal, normal)) or 1.0
        est = estimate_bounces(duration, (_along(position, normal) - _along(point, normal)) / norm - radius,
                               -_along(velocity, normal) / norm, -_along(gravity, normal) / norm,
                               t_c, t_d, air_drag / mass, MAX_CONTACTS)
        resting = step_count(duration - est.rests_from, scale, rtol) if est.rests_from < duration else 0.0
        steps = est.contacts * STEPS_PER_CONTACT * rtol_factor(rtol) + resting
        where = f"colliders[{i}]" if len(planes) > 1 else "the collider"
        if est.contacts > MAX_CONTACTS:
            if est.decays:
                why = (f"damping {_g(least)} N s/m and air drag {_g(air_drag)} N s/m on a "
                       f"{_g(mass)} kg body let the bounces decay too slowly (the first at "
                       f"{_g(est.impact_speed)} m/s, {_g(est.cycle)} s apart): {_g(duration)} s is "
                       f"more than {_g(MAX_CONTACTS)} contacts on {where}")
                change = "shorten the duration or raise damping or air drag"
            else:
                why = (f"without damping or air drag the body keeps bouncing on {where} at "
                       f"{_g(est.impact_speed)} m/s, one bounce every {_g(est.cycle)} s: "
                       f"{_g(duration)} s is about {_g(est.contacts)} contacts")
                change = "shorten the duration, or add damping or air drag"
            raise ParameterError(field, f"{why} (at most {_g(MAX_CONTACTS)} per run, "
                                        f"{_g(STEPS_PER_CONTACT)} integrator steps each): {change}")
        if steps > MAX_STEPS:
            raise ParameterError(field, (
                f"the body rests on {where} from {_g(est.rests_from)} s on, with contacts on a "
                f"{_g(scale)} s time scale: {_g(duration)} s would need about {_g(steps)} "
                f"integrator steps (at most {_g(MAX_STEPS)}): shorten the duration, raise the "
                f"mass or lower kappa"))
        worst = max(worst, steps)
    return worst


def _along(a, b) -> float:
    """The dot product of two 3-vectors (sequences or arrays)."""
    return sum(float(x) * float(y) for x, y in zip(a, b))


def check_magnitudes(named) -> None:
    """Refuse any number beyond ``MAX_MAGNITUDE`` in ``named``: (field, array-like) pairs."""
    for field, values in named:
        for v in (float(x) for x in list(_flat(values))):
            if not abs(v) <= MAX_MAGNITUDE:
                raise ParameterError(field, f"{_g(v)} is beyond {_g(MAX_MAGNITUDE)}, the largest "
                                            f"number the engine computes with (SI units): use a "
                                            f"smaller value")


def _flat(values):
    """Every number of a number, (nested) sequence or array."""
    if hasattr(values, "reshape"):
        return values.reshape(-1).tolist()
    if isinstance(values, (list, tuple)):
        return [v for item in values for v in _flat(item)]
    return [values]


def impact_speed(velocity, angular_velocity, gravity, radius: float, heights) -> float:
    """Bound (m/s) on how fast a point of the body meets a collider: launch speed, free fall
    from the highest start ``heights`` (m, of the centre above each plane), and spin."""
    g = math.hypot(*gravity)
    fall = max([0.0, *heights])
    return (math.sqrt(math.hypot(*velocity) ** 2 + 2.0 * g * fall)
            + math.hypot(*angular_velocity) * radius)


def check_speed(radius: float, speed: float, field: str = "initial.velocity") -> None:
    """Refuse a body that crosses its own size (``radius`` m) faster than ``MIN_TIME_SCALE``
    at ``speed`` m/s (``impact_speed``): no step of the contact could resolve it."""
    fastest = radius / MIN_TIME_SCALE
    if speed > fastest:
        raise ParameterError(field, f"the body meets the collider at up to {_g(speed)} m/s and "
                                    f"crosses its {_g(radius)} m size in {_g(radius / speed)} s; "
                                    f"at most {_g(fastest)} m/s can be integrated: lower the "
                                    f"launch velocity, spin, gravity or drop height")


def _collider_extent(i: int, c) -> tuple:
    """(field, array) of collider i for the magnitude check: a plane's point, a mesh's
    vertices (duck-typed: importing the collider classes from dynamics would be a circle)."""
    return (f"colliders[{i}].point", c.point) if hasattr(c, "normal") else (f"colliders[{i}].vertices", c.vertices)


def _height_above(scene, c) -> float:
    """Height (m) of the launch point above collider c: over a plane along its normal; over a
    mesh, above its lowest vertex along the gravity's up (the largest fall it can give)."""
    if hasattr(c, "normal"):
        return float((scene.position - c.point) @ c.normal)
    g = np.asarray(scene.gravity, dtype=float)
    norm = float(np.linalg.norm(g))
    if norm == 0.0:
        return 0.0
    return float(((c.vertices - scene.position) @ g).max()) / norm


def check_scene(scene) -> None:
    """The command line's checks of a parsed ``scene.Scene``: magnitudes, frames, output
    memory, steps."""
    check_magnitudes([("gravity", scene.gravity), ("initial.position", scene.position),
                      ("initial.velocity", scene.velocity),
                      ("initial.angular_velocity", scene.angular_velocity),
                      ("body.mesh", scene.body.bounding_radius)]
                     + [_collider_extent(i, c) for i, c in enumerate(scene.colliders)])
    check_frames(scene.duration, scene.fps)
    heights = [_height_above(scene, c) for c in scene.colliders]
    check_speed(scene.body.bounding_radius, impact_speed(scene.velocity, scene.angular_velocity,
                                                         scene.gravity, scene.body.bounding_radius,
                                                         heights))
    steps = check_dynamics(scene.body.mass, scene.body.bounding_radius,
                           [scene.contact, *scene.segments], scene.air_drag, scene.duration,
                           scene.rtol, {"mass": "body.mass", "kappa": "contact.kappa",
                                        "damping": "contact.damping"})
    planes = [(c.point, c.normal) for c in scene.colliders if hasattr(c, "normal")]
    steps = max(steps, check_bounces(scene.body.mass, scene.body.bounding_radius,
                                     [scene.contact, *scene.segments], scene.air_drag,
                                     scene.duration, (scene.gravity, scene.position, scene.velocity),
                                     planes, scene.rtol, {"duration": "time.duration"}))
    check_memory(steps * BYTES_PER_STEP, "time.duration", f"{_g(steps)} integrator steps",
                 "shorten the duration")


def bake_memory(frames: int, vertices: int, squash: bool, steps: float) -> float:
    """Bytes (estimate) a Blender bake writes and holds: keyframes, shape keys, steps."""
    keys = frames * vertices * BYTES_PER_KEY_VERTEX if squash else 0
    return frames * KEYED_CHANNELS * BYTES_PER_KEYFRAME + keys + steps * BYTES_PER_STEP


__all__ = [
    "ADDRESS_HEADROOM", "BYTES_PER_FRAME_OUTPUT", "BYTES_PER_KEY_VERTEX", "BYTES_PER_KEYFRAME",
    "BYTES_PER_STEP", "DEFAULT_MEMORY_LIMIT", "DEFAULT_TIME_LIMIT", "GB", "KEYED_CHANNELS",
    "LONGEST_STEP", "MAX_CONTACTS", "MAX_FRAMES", "MAX_MAGNITUDE", "MAX_STEPS", "MIN_TIME_SCALE", "STABILITY",
    "STEPS_PER_CONTACT",
    "add_budget_arguments", "bake_memory", "budget", "budget_of", "check_bounces", "check_dynamics", "check_frames",
    "check_magnitudes", "check_memory", "check_speed", "check_scene", "contact_time", "rtol_factor",
    "cross_section", "damping_time", "frame_count", "impact_speed", "memory_limit", "round_down",
    "size_text", "step_count",
]
