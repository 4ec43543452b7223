"""The compiled contact search (``flight_kernel``) against the Python search it stands in
for (``flight.next_contact``'s loop): the same contact times to rounding for bodies that
spin, fly over two planes, roll and bounce low, for bodies that wobble in flight (their
orientation from the flight's free rotation), and every case the compiled search leaves to
Python (air drag, a mesh collider) is left."""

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
#: Bodies whose principal moments differ: they wobble in flight (``FreeRotation``).
WOBBLING = {
    "brick tumbling over two planes": (lambda: brick(), WALLS, dict(
        position=[0, 0, 1.2], velocity=[3.0, 0.3, 0], angular_velocity=[1, 4, 7],
        contact=ContactParams(2e5, 0.5, friction=0.3), duration=3.0)),
    "blob, rigid model, low bounces": (lambda: bumpy_blob(3), [PlaneCollider([0, 0, 0.1], [0.15, -0.1, 1.0])], dict(
        position=[0, 0, 2.0], velocity=[1.0, 0.5, 0], angular_velocity=[3, -1, 2],
        contact=ContactParams(1e5, 1.0, friction=0.2), duration=3.0)),
}


def brick():
    box = trimesh.creation.box(extents=(0.6, 0.4, 0.3))
    return ElasticBody(np.asarray(box.vertices), np.asarray(box.faces), mass=1.0)


def search_both_ways(scenes, monkeypatch, kind):
    """Contact-time gaps (s) between the compiled and the Python search of every flight of
    ``scenes``, each from the same start; every search is compiled as ``kind``."""
    gaps = []
    for make, planes, kwargs in scenes.values():
        body = make()
        traj = simulate(body, planes, G, **kwargs)
        model = BounceModel(body, planes, np.array(G), contact_model=kwargs.get("contact_model", "rigid"))
        flights = [p for p in traj.phases if isinstance(p, FlightPhase)]
        assert len(flights) >= 4
        for phase in flights:
            assert type(flight_kernel.PlaneSearch.of(model, phase.start)) is kind
            fast = model.next_contact(phase.start, kwargs["duration"])
            with monkeypatch.context() as m:
                m.setattr(flight_kernel.PlaneSearch, "of", staticmethod(lambda *args: None))
                slow = model.next_contact(phase.start, kwargs["duration"])
            assert (fast is None) == (slow is None)
            if slow is not None:
                gaps.append(abs(fast - slow))
    return gaps


def test_the_compiled_search_finds_the_python_searchs_contacts(monkeypatch):
    """Every flight of three scenes searched both ways from the same start: the same contact
    times to the search's resolution (``EVENT_TOL``), most of them to the bit (the same
    arithmetic; a sign taken the other way at rounding level moves a bracket end)."""
    gaps = search_both_ways(SCENES, monkeypatch, flight_kernel.PlaneSearch)
    assert max(gaps) <= EVENT_TOL and sum(g == 0.0 for g in gaps) >= 0.8 * len(gaps)


def test_the_compiled_search_of_a_wobbling_body_finds_the_python_searchs_contacts(monkeypatch):
    """The same for bodies that wobble: the orientation is the free rotation's (one more
    rotation step from the stored one before the time, as ``FreeRotation.at``), its steps
    stored as the search needs them."""
    gaps = search_both_ways(WOBBLING, monkeypatch, flight_kernel.WobbleSearch)
    assert max(gaps) <= EVENT_TOL and sum(g == 0.0 for g in gaps) >= 0.8 * len(gaps)


def test_the_wobbling_height_is_the_models_lowest_height():
    """The compiled height of a tumbling brick at times before, on and between the stored
    rotation steps is the model's (``flight.flight_height``, through ``FreeRotation.at``)."""
    model = BounceModel(brick(), WALLS, np.array(G))
    s = State(0.0, np.array([0.2, 0.1, 1.0]), np.array([2.0, 0.5, 1.0]),
              np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2]), np.array([1.0, -2.0, 4.0]))
    search = flight_kernel.PlaneSearch.of(model, s)
    assert type(search) is flight_kernel.WobbleSearch
    for t in np.linspace(0.0, 0.6, 13):
        assert search.height(t) == pytest.approx(flight.flight_height(model, s, t)[0], abs=1e-12)
    stored = model.free_rotation(s).ts
    for t in stored[1:6]:                                                # exactly on a stored step
        assert search.height(t) == pytest.approx(flight.flight_height(model, s, t)[0], abs=1e-12)


def test_a_wobbling_search_stores_the_rotation_steps_the_python_search_would():
    """Storing rotation steps further ahead does not change them: each is the one after the last."""
    s = State(0.0, np.array([0.0, 0.0, 1.0]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.array([1.0, 3.0, 5.0]))
    far = BounceModel(brick(), [PlaneCollider()], np.array(G)).free_rotation(s)
    near = BounceModel(brick(), [PlaneCollider()], np.array(G)).free_rotation(s)
    far.extend_to(0.5)
    near.extend_to(0.2)
    k = len(near.ts)
    assert far.ts[:k] == near.ts and np.array_equal(np.array(far.qs[:k]), np.array(near.qs))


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
    assert type(flight_kernel.PlaneSearch.of(BounceModel(brick(), [PlaneCollider()], np.array(G)), s)) \
        is flight_kernel.WobbleSearch                                           # wobbles in flight
    resting = State(0.0, s.x, s.v, s.q, np.zeros(3))                       # no spin: no rotation steps
    assert flight_kernel.PlaneSearch.of(BounceModel(brick(), [PlaneCollider()], np.array(G)), resting) is None
