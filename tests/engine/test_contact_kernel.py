"""The compiled contact loop (``contact_kernel``) against the Python loop it stands in for
(the same compiled law and steps, one step per Python iteration): the same steps accepted
and rejected, so the same contacts to rounding, for a rolling fine ball, a spinning
non-convex blob on a tilted floor (also through its face tree, as a large mesh clips), a
tumbling box and lockstep members; and its stops (sunk, out of time) raise what the Python
loop raises."""

import numpy as np
import pytest
import trimesh
from shapes import bumpy_blob

from elastic_anim import rotation as rot
from elastic_anim.dynamics import (
    BounceModel,
    ContactParams,
    PlaneCollider,
    State,
    clear_prepared_meshes,
    contact,
    contact_kernel,
    penetration,
    simulate,
)
from elastic_anim.dynamics.state import ContactPhase
from elastic_anim.errors import SimulationError
from elastic_anim.mesh import ElasticBody, icosphere

G = (0.0, 0.0, -9.81)

pytestmark = pytest.mark.skipif(contact_kernel.advance_kernel is None,
                                reason="numba is not installed or turned off")


def python_loop(monkeypatch):
    """The contact loop in Python (the compiled law and steps stay)."""
    monkeypatch.setattr(contact.ContactSteps, "of", staticmethod(lambda *args: None))


def count_kernel_steps(monkeypatch, trees: list | None = None) -> list:
    """Spy on ``ContactSteps.run``: a list that collects the steps each call accepted (and in
    ``trees`` whether each call walked a face tree for its lowest heights)."""
    accepted = []
    original = contact_kernel.ContactSteps.run

    def spy(self, *args):
        done = original(self, *args)
        if done is not None:
            accepted.append(len(done[3]))
            if trees is not None:
                trees.append(self.tree[0].shape[0] > 0)
        return done

    monkeypatch.setattr(contact_kernel.ContactSteps, "run", spy)
    return accepted


def ball():
    v, f = icosphere(0.5, 4)                     # 5120 faces: the per-vertex clearances
    return ElasticBody(v, f, mass=1.0)


def box():
    m = trimesh.creation.box(extents=(0.6, 0.4, 0.3))
    return ElasticBody(np.asarray(m.vertices), np.asarray(m.faces), mass=2.0)


SCENES = {
    "rolling ball": (ball, PlaneCollider(), dict(
        position=[0, 0, 1.2], velocity=[3.0, 0, 0], angular_velocity=[0, 2, 0],
        contact=ContactParams(5e4, 2.0, friction=0.3), duration=3.0)),
    "blob on a tilted floor": (lambda: bumpy_blob(4), PlaneCollider([0, 0, 0.1], [0.15, -0.1, 1.0]), dict(
        position=[0, 0, 2.0], velocity=[1.0, 0.5, 0], angular_velocity=[3, -1, 2],
        contact=ContactParams(1e5, 1.0, friction=0.5), duration=3.0)),
    "blob through its face tree": (lambda: bumpy_blob(4), PlaneCollider([0, 0, 0.1], [0.15, -0.1, 1.0]), dict(
        position=[0, 0, 2.0], velocity=[1.0, 0.5, 0], angular_velocity=[3, -1, 2],
        contact=ContactParams(1e5, 1.0, friction=0.5), duration=3.0)),
    "tumbling box": (box, PlaneCollider(), dict(
        position=[0, 0, 0.9], velocity=[0.5, 0, 0], angular_velocity=[4, 2, -3],
        contact=ContactParams(2e5, 0.5, friction=0.4), duration=2.0)),
}


@pytest.mark.parametrize("scene", SCENES)
def test_the_compiled_loop_gives_the_python_loops_contacts(monkeypatch, scene):
    make, plane, kwargs = SCENES[scene]
    trees = []
    if "tree" in scene:         # the product's threshold is for far larger meshes
        monkeypatch.setattr(penetration, "TREE_FACES", 1000)
        clear_prepared_meshes()
    body = make()
    steps = count_kernel_steps(monkeypatch, trees)
    try:
        fast = simulate(body, [plane], G, **kwargs)
        with monkeypatch.context() as m:
            python_loop(m)
            slow = simulate(body, [plane], G, **kwargs)
    finally:
        clear_prepared_meshes()
    assert all(trees) == ("tree" in scene) and trees
    assert len(fast.contacts) == len(slow.contacts) >= 3
    for a, b in zip(fast.contacts, slow.contacts):
        assert a.start_time == pytest.approx(b.start_time, abs=1e-9)
        assert a.end_time == pytest.approx(b.end_time, abs=1e-9)
        np.testing.assert_allclose(a.end_position, b.end_position, atol=1e-9)
    # the recorded steps too: the dense output inside the contacts, to the ends' tolerance (a
    # difference at rounding level can move a bracketed event by up to EVENT_TOL, 1e-9 s,
    # which a later contact of the spinning blob carries to ~1e-8 m)
    times = np.concatenate([np.linspace(c.start_time, c.end_time, 9)[1:-1] for c in slow.contacts])
    for a, b in zip(fast.sample(times), slow.sample(times)):     # positions, orientations, in contact
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9)
    # most steps were the kernel's (the rest: band rebuilds, the ends, the fallbacks)
    total = sum(len(p.t) - 1 for p in fast.phases if isinstance(p, ContactPhase))
    assert sum(steps) > 0.6 * total


def test_lockstep_members_take_the_python_loops_steps(monkeypatch):
    """A refit's lockstep batch (member 0 steering): the same ends for every member."""
    body = ball()
    model = BounceModel(body, [PlaneCollider()], np.array(G))
    start = State(0.0, np.array([0.0, 0.0, 0.5 + 1e-9]), np.array([2.0, 0.0, -3.0]),
                  rot.from_rotation_vector(np.array([0.3, 0.2, 0.1])), np.array([0.0, 0.05, 0.0]))
    y0 = np.repeat(model.row(start)[None], 3, axis=0)
    y0[1, 3] += 1e-4
    params = [ContactParams(5e4, 2.0, friction=0.3), ContactParams(5e4, 2.0, friction=0.3),
              ContactParams(5.05e4, 2.0, friction=0.3)]
    steps = count_kernel_steps(monkeypatch)
    fast, ended = model.contact_batch(y0, 0.0, params, 0, 1.0)
    with monkeypatch.context() as m:
        python_loop(m)
        slow, ended_slow = model.contact_batch(y0, 0.0, params, 0, 1.0)
    assert ended and ended_slow and sum(steps) > 10
    for a, b in zip(fast, slow):
        assert a.t == pytest.approx(b.t, abs=1e-9)
        np.testing.assert_allclose(a.x, b.x, atol=1e-9)
        np.testing.assert_allclose(a.v, b.v, atol=1e-7)


def sinking_model():
    """A heavy ball dropped fast onto a soft floor: it sinks through (kappa far too low)."""
    body = ElasticBody(*icosphere(0.5, 4), mass=50.0)
    model = BounceModel(body, [PlaneCollider()], np.array(G))
    start = State(0.0, np.array([0.0, 0.0, 0.5 + 1e-9]), np.array([0.0, 0.0, -20.0]),
                  np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))
    return model, start, ContactParams(50.0, 0.0)


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_sinking_through_raises_from_either_loop(monkeypatch, loop):
    if loop == "python":
        python_loop(monkeypatch)
    model, start, params = sinking_model()
    with pytest.raises(SimulationError, match="sank through collider 0"):
        model.contact(start, params, 0, 5.0)


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_a_spent_time_budget_raises_from_either_loop(monkeypatch, loop):
    if loop == "python":
        python_loop(monkeypatch)
    model = BounceModel(ball(), [PlaneCollider()], np.array(G))
    start = State(0.0, np.array([0.0, 0.0, 0.5 + 1e-9]), np.array([1.0, 0.0, -3.0]),
                  np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))
    model.time_limit = 1e-9
    model.rtol = 1e-10          # many more steps than the clock's stride (``DEADLINE_STRIDE``)
    with pytest.raises(SimulationError, match="took longer than"):
        model.contact(start, ContactParams(1e5, 0.0), 0, 5.0)
