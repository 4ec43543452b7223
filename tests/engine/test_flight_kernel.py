"""The compiled contact search (``flight_kernel``) against the Python search it stands in
for (``flight.next_contact``'s loop): the same contact times to rounding for bodies that
spin, fly over two planes, roll and bounce low, and every case the compiled search leaves to
Python (air drag, a mesh collider, a wobbling body) is left."""

import numpy as np
import pytest
import trimesh
from shapes import bumpy_blob

from elastic_anim.dynamics import (
    EVENT_TOL,
    BounceModel,
    ContactParams,
    FlightPhase,
    MeshCollider,
    PlaneCollider,
    State,
    flight,
    flight_kernel,
    simulate,
)
from elastic_anim.mesh import ElasticBody, icosphere

G = (0.0, 0.0, -9.81)

pytestmark = pytest.mark.skipif(flight_kernel.search_kernel is None,
                                reason="numba is not installed or turned off")

WALLS = [PlaneCollider(), PlaneCollider([1.5, 0, 0], [-1, 0, 0.2])]
SCENES = {
    "spinning ball over two planes": (lambda: ElasticBody(*icosphere(0.4, 3), mass=1.0), WALLS, dict(
        position=[0, 0, 1.2], velocity=[3.0, 0.3, 0], angular_velocity=[0, 2, 5],
        contact=ContactParams(2e5, 0.5, friction=0.3), duration=3.0)),
    "low soft bounces": (lambda: ElasticBody(*icosphere(0.5, 4), mass=1.0), [PlaneCollider()], dict(
        position=[0, 0, 0.9], velocity=[2.0, 0, 0], contact=ContactParams(5e4, 2.0), duration=3.0)),
    "blob, paper model": (lambda: bumpy_blob(3), [PlaneCollider([0, 0, 0.1], [0.15, -0.1, 1.0])], dict(
        position=[0, 0, 2.0], velocity=[1.0, 0.5, 0], angular_velocity=[3, -1, 2],
        contact=ContactParams(1e5, 1.0), duration=3.0, contact_model="paper")),
}


def test_the_compiled_search_finds_the_python_searchs_contacts(monkeypatch):
    """Every flight of three scenes searched both ways from the same start: the same contact
    times to the search's resolution (``EVENT_TOL``), most of them to the bit (the same
    arithmetic; a sign taken the other way at rounding level moves a bracket end)."""
    gaps = []
    for make, planes, kwargs in SCENES.values():
        body = make()
        traj = simulate(body, planes, G, **kwargs)
        model = BounceModel(body, planes, np.array(G), contact_model=kwargs.get("contact_model", "rigid"))
        flights = [p for p in traj.phases if isinstance(p, FlightPhase)]
        assert len(flights) >= 4
        for phase in flights:
            assert flight_kernel.PlaneSearch.of(model, phase.start) is not None
            fast = model.next_contact(phase.start, kwargs["duration"])
            with monkeypatch.context() as m:
                m.setattr(flight_kernel.PlaneSearch, "of", staticmethod(lambda *args: None))
                slow = model.next_contact(phase.start, kwargs["duration"])
            assert (fast is None) == (slow is None)
            if slow is not None:
                gaps.append(abs(fast - slow))
    assert max(gaps) <= EVENT_TOL and sum(g == 0.0 for g in gaps) >= 0.8 * len(gaps)


def test_the_compiled_height_is_the_models_lowest_height():
    body = bumpy_blob(3)
    model = BounceModel(body, WALLS, np.array(G), contact_model="paper")    # constant spin
    s = State(0.0, np.array([0.2, 0.1, 1.0]), np.array([2.0, 0.5, 1.0]),
              np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2]), np.array([1.0, -2.0, 4.0]))
    search = flight_kernel.PlaneSearch.of(model, s)
    for t in np.linspace(0.0, 0.6, 13):
        assert search.height(t) == pytest.approx(flight.flight_height(model, s, t)[0], abs=1e-12)


def test_the_search_is_left_to_python_where_it_does_not_apply():
    ball = ElasticBody(*icosphere(0.4, 2), mass=1.0)
    s = State(0.0, np.array([0.0, 0.0, 1.0]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    assert flight_kernel.PlaneSearch.of(BounceModel(ball, [PlaneCollider()], np.array(G)), s) is not None
    assert flight_kernel.PlaneSearch.of(BounceModel(ball, [PlaneCollider()], np.array(G), air_drag=0.1), s) is None
    box = trimesh.creation.box(extents=(0.6, 0.4, 0.3))
    floor = MeshCollider(np.asarray(box.vertices) - [0, 0, 0.5], np.asarray(box.faces))
    assert flight_kernel.PlaneSearch.of(BounceModel(ball, [PlaneCollider(), floor], np.array(G)), s) is None
    brick = ElasticBody(np.asarray(box.vertices), np.asarray(box.faces), mass=1.0)   # wobbles in flight
    assert flight_kernel.PlaneSearch.of(BounceModel(brick, [PlaneCollider()], np.array(G)), s) is None
