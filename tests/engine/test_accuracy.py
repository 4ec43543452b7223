"""Accuracy by default: contact start and end times of a damped ball, sliding (RIGID) or
dropped (PAPER), over ten bounces against ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-12)
on the same equation, at the damping of the engine's scene files (R 1, mu 0.5) and of
Blender's fields (R 5, mu 0.1).

The reference integrates the whole run with solve_ivp: the engine's force law evaluated with
an exact clip of the whole mesh (no face band, no closed-form flight), the contact terms
switched on between the located start and end events, each phase restarted at its event so
no step crosses the switch.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from elastic_anim import rotation as rot
from elastic_anim.dynamics import BounceModel, ContactParams, PlaneCollider, initial_state, run
from elastic_anim.dynamics.force import contact_force
from elastic_anim.dynamics.state import DEFAULT_RTOL, DRAFT_RTOL
from elastic_anim.mesh import ElasticBody, icosphere

G = (0.0, 0.0, -9.81)
BOUNCES = 10
REFERENCE_SECONDS = 8.0                # s simulated: 10 bounces of every case and a few more
#: The README's figure: contact times within this of the reference over ten bounces at the
#: default tolerance (``DEFAULT_RTOL``).
TIME_TOLERANCE = 1e-5                  # s
#: The tolerance that trades accuracy for speed (Blender's Accuracy: Draft), and the README's
#: figure for it (s).
FAST_RTOL = DRAFT_RTOL
FAST_TIME_TOLERANCE = 5e-4
#: The reference's longest step (s): a flight is a parabola, whose error estimate is 0, so
#: solve_ivp's steps would grow over the whole flight and miss a touch-down when the flight
#: starts a hair below zero (the located lift-off) and ends below zero.
MAX_REFERENCE_STEP = 0.01


class WholeMeshClip:
    """The contact loop's clipper interface over the exact clip of the whole mesh."""

    def __init__(self, mesh, plane):
        self.mesh, self.plane = mesh, plane

    def clip_batch(self, rotations, positions):
        p = self.mesh.clip(rotations[0], positions[0], self.plane)
        return np.array([p.volume]), p.centroid[None]


def reference_times(model, start, params, duration):
    """[(start, end)] contact times (s) by solve_ivp of the same force law, phase by phase."""
    plane = model.colliders[0]
    force = contact_force(model, [params], 0, [WholeMeshClip(model.mesh, plane)])
    verts = model.body.local_vertices

    def lowest(_, y):
        q = y[6:10] / np.linalg.norm(y[6:10])
        return float((verts @ rot.to_matrix(q).T + y[0:3])[:, 2].min() - plane.point[2])

    y, t, times, touching = model.row(start), 0.0, [], False
    while t < duration:
        lowest.terminal, lowest.direction = True, (1.0 if touching else -1.0)
        sol = solve_ivp(lambda _, yy, on=touching: force(yy[None], on)[0], (t, duration), y,
                        method="DOP853", rtol=1e-12, atol=1e-14, events=lowest, max_step=MAX_REFERENCE_STEP)
        if not sol.t_events[0].size:
            break
        t, y = float(sol.t_events[0][0]), sol.y_events[0][0]
        if touching:
            times[-1].append(t)
        else:
            times.append([t])
        touching = not touching
    return np.array([c for c in times if len(c) == 2])


# PAPER's flight turns at the rolling rate its last contact imposed, which its state rows do
# not hold: the reference covers PAPER on a straight drop (no rolling) and RIGID sliding.
# Per case: (contact model, forward speed m/s, mass kg, contact constants). A 1 kg ball rests
# after 5 bounces at R 5: those cases take 5 kg (12 bounces in 8 s). R 1 with mu 0.1 and R 5
# with mu 0.5 are not here: solve_ivp stops at the start of their tenth contact (its step
# falls below the spacing of doubles).
CASES = {
    "rigid R1 mu0.5": ("rigid", 1.0, 1.0, ContactParams(1.0e4, 1.0, friction=0.5)),
    "rigid R5 mu0.1": ("rigid", 1.0, 5.0, ContactParams(1.0e4, 5.0, friction=0.1)),
    "paper R1": ("paper", 0.0, 1.0, ContactParams(1.0e4, 1.0)),
    "paper R5": ("paper", 0.0, 5.0, ContactParams(1.0e4, 5.0)),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def reference(request):
    """(case name, launch State, reference contact times (k, 2) s) of one case."""
    contact_model, speed, mass, params = CASES[request.param]
    start = initial_state([0, 0, 1.5], [speed, 0, 0], [1, 0, 0, 0], [0, 0, 0])
    return request.param, start, reference_times(make_model(contact_model, mass), start, params, REFERENCE_SECONDS)


def make_model(contact_model: str, mass: float = 1.0, **kw) -> BounceModel:
    v, f = icosphere(0.5, 2)
    return BounceModel(ElasticBody(v, f, mass=mass), [PlaneCollider()], G, contact_model=contact_model, **kw)


def worst_time_error(reference, **kw) -> float:
    """Largest contact start/end time difference (s) over the first ``BOUNCES`` bounces."""
    name, start, ref = reference
    contact_model, _, mass, params = CASES[name]
    traj = run(make_model(contact_model, mass, **kw), start, params, [], REFERENCE_SECONDS)
    got = np.array([[c.start_time, c.end_time] for c in traj.contacts if c.end_time is not None])
    assert len(ref) >= BOUNCES and len(got) >= BOUNCES
    return float(np.abs(got[:BOUNCES] - ref[:BOUNCES]).max())


def test_contact_times_at_the_default_tolerance_match_a_tight_reference(reference):
    error = worst_time_error(reference)
    print(f"{reference[0]}: worst contact time error over {BOUNCES} bounces {error:.2e} s at the default "
          f"rtol {DEFAULT_RTOL:g}")
    assert error < TIME_TOLERANCE


def test_contact_times_at_the_fast_tolerance(reference):
    """The looser tolerance trades accuracy for speed: the figure the README states."""
    error = worst_time_error(reference, rtol=FAST_RTOL)
    print(f"{reference[0]}: worst contact time error over {BOUNCES} bounces {error:.2e} s at rtol {FAST_RTOL:g}")
    assert error < FAST_TIME_TOLERANCE
