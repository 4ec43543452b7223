"""The compiled RIGID law on one plane (``rigid_kernel``) against the Python laws it stands in
for: the scalar one-member law (``rigid_one``) and the numpy batch law, at every recorded state
of real contacts (spinning, tilted floor and tilted push, friction on and off, a faceted box
and a fine ball), with the contact terms forced on and switched by V."""

import numpy as np
import pytest
import trimesh

from elastic_anim import rotation as rot
from elastic_anim.dynamics import (
    ContactParams,
    PlaneCollider,
    State,
    clear_prepared_meshes,
    clip_kernels,
    contact,
    penetration,
)
from elastic_anim.dynamics import model as model_module
from elastic_anim.dynamics.model import BounceModel
from elastic_anim.dynamics.rigid_kernel import STATUS_OK, CompiledPlaneLaw
from elastic_anim.mesh import ElasticBody, icosphere

G = np.array([0.0, 0.0, -9.81])

pytestmark = pytest.mark.skipif(not clip_kernels.ENABLED, reason="numba is not installed or turned off")


def box():
    m = trimesh.creation.box(extents=(0.6, 0.4, 0.3))
    return ElasticBody(np.asarray(m.vertices), np.asarray(m.faces), mass=2.0)


def ball():
    v, f = icosphere(0.5, 4)
    return ElasticBody(v, f, mass=1.0)


def recorded_contact(monkeypatch, body, normal, params, spin):
    """The force law and the recorded states (k,13) of one contact from a drop."""
    runs = []
    original = contact.integrate_contact

    def keep(*args, **kwargs):
        runs.append(original(*args, **kwargs))
        return runs[-1]

    model = BounceModel(body, [PlaneCollider(normal=normal)], G)
    start = State(0.0, np.array([0.0, 0.0, 0.62]), np.array([1.0, 0.3, -1.0]),
                  rot.from_rotation_vector(np.array([0.3, 0.2, 0.1])),
                  np.array(spin, dtype=float) @ model.body.inertia)
    monkeypatch.setattr(model_module, "integrate_contact", keep)
    model.contact(start, params, 0, 5.0)
    return runs[0].rhs, np.array(runs[0].ys)


CASES = [
    (box, (0.1, 0.0, 1.0), ContactParams(2e5, 0.5, (0.1, -0.05), friction=0.5), (3, 1, -2)),
    (box, (0.0, 0.0, 1.0), ContactParams(2e5, 0.5, friction=0.0), (0, 4, 0)),
    (ball, (0.0, 0.2, 1.0), ContactParams(1e4, 2.0, friction=0.3), (0, 2, 1)),
]


@pytest.mark.parametrize("tree", [False, True], ids=["band", "tree"])
@pytest.mark.parametrize("case", range(len(CASES)))
def test_the_compiled_law_equals_the_python_laws(monkeypatch, case, tree):
    """``tree``: the mesh clips through a ``FaceTree``'s ``TreeBand`` (the product's
    threshold is for much larger meshes, too slow here), else through a ``DirectBand``."""
    shape, normal, params, spin = CASES[case]
    if tree:
        monkeypatch.setattr(penetration, "TREE_FACES", 10)
        clear_prepared_meshes()
    law, states = recorded_contact(monkeypatch, shape(), normal, params, spin)
    clear_prepared_meshes()
    compiled = law.compiled
    assert isinstance(compiled, CompiledPlaneLaw)
    assert isinstance(law.clippers[0], penetration.TreeClip if tree else penetration.LocalClip)
    checked = empty_on = 0
    for y in states:
        for touching in (True, None):
            law.compiled = None             # the Python law first: it rebuilds the band here
            slow = law(y[None], touching)
            slow_volume = law.volume.copy()
            law.compiled = compiled
            fast = compiled(y[None], touching)
            if fast is None:                # declined only where nothing is inside
                assert slow_volume[0] == 0.0
                continue
            np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-12 * np.abs(slow).max())
            np.testing.assert_allclose(law.volume, slow_volume, rtol=1e-12, atol=1e-18)
            checked += 1
            empty_on += touching is True and slow_volume[0] == 0.0
    assert checked > 20
    # the contact's first state: on, nothing inside yet (the terms act at the lowest vertex;
    # a large mesh's tree band leaves that to Python)
    assert empty_on >= (0 if tree else 1)


def test_a_batch_of_members_equals_the_numpy_batch_law(monkeypatch):
    """Lockstep members (other kappa, R, mu and tilts) in one compiled call: each member as
    the numpy batch law gives it, the contact terms switched by member 0."""
    body = box()
    members = [ContactParams(2e5, 0.5, (0.05, 0.0), friction=0.5),
               ContactParams(2.2e5, 0.5, (0.05, 0.0), friction=0.5),
               ContactParams(2e5, 0.6, (0.0, 0.02), friction=0.4)]
    law, states = recorded_contact(monkeypatch, body, (0.1, 0.0, 1.0), members[0], (3, 1, -2))
    model = BounceModel(body, [PlaneCollider(normal=(0.1, 0.0, 1.0))], G)
    batch = contact.contact_force(model, members, 0, law.clippers)
    assert batch.compiled is not None
    checked = 0
    for y in states[::3]:
        members_y = np.vstack([y, y + 1e-4 * np.arange(13) / 13.0, y])
        compiled, batch.compiled = batch.compiled, None
        slow = batch(members_y, None)               # the numpy law first: it rebuilds the band here
        slow_volume = batch.volume.copy()
        batch.compiled = compiled
        fast = compiled(members_y, None)
        if fast is None:
            assert (slow_volume == 0.0).any()
            continue
        np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-12 * np.abs(slow).max())
        checked += 1
    assert checked > 5


def test_poses_the_kernel_leaves_to_python_get_the_python_law(monkeypatch):
    """Far beyond the band (a rebuild) and a contact forced on with nothing inside: the
    compiled call declines and the law answers through the Python path, as without it."""
    law, states = recorded_contact(monkeypatch, box(), (0.0, 0.0, 1.0), ContactParams(2e5, 0.5), (0, 0, 0))
    above = states[0].copy()
    above[2] += 0.05                                     # lifted off: V = 0, terms forced on
    assert law.compiled(above[None], True) is None
    turned = states[len(states) // 2].copy()
    turned[6:10] = rot.normalize(turned[6:10] + np.array([0.0, 0.4, 0.0, 0.0]))
    assert law.compiled(turned[None], None) is None       # turned far beyond the band
    for y in (above, turned):
        got = law(y[None], True)
        law.compiled = None
        np.testing.assert_array_equal(got, law(y[None], True))
    assert STATUS_OK == 0


def test_a_bake_and_a_refit_compile_nothing_after_the_warm_up():
    """A simulation and its refit (lockstep batches, Python fallbacks) call every compiled
    loop with the argument types ``warm_up`` compiled it for: they add no signature, so no
    compile can land in the middle of a drag."""
    from elastic_anim.dynamics import BounceModel, contact_kernel, initial_state, rigid_kernel, run
    from elastic_anim.refit import RefitOptions, refit, targets_from_moves

    contact_kernel.warm_up()
    dispatchers = [clip_kernels.band_sums, clip_kernels.band_sums_batch, clip_kernels.face_sums,
                   clip_kernels.clearances,
                   rigid_kernel.rigid_plane_batch, rigid_kernel.fsal_step, contact_kernel.advance_kernel]
    warmed = [list(d.signatures) for d in dispatchers]     # (other tests may add their own)
    assert all(warmed)
    v, f = icosphere(0.5, 2)
    model = BounceModel(ElasticBody(v, f, mass=1.0), [PlaneCollider()], G)
    start = initial_state([0, 0, 1.2], [1.0, 0, 0], [1, 0, 0, 0], [0, 0, 0])
    base = ContactParams(2.5e5, 0.5)
    original = run(model, start, base, [], 2.2)
    last = original.contacts[-1]
    targets = targets_from_moves(original, {("end", last.index): last.end_position + [0.01, 0.0, 0.0]})
    refit(model, start, base, [], 2.2, original, targets, RefitOptions(mode="joint"))
    assert [list(d.signatures) for d in dispatchers] == warmed


@pytest.mark.parametrize("members", [1, 3])
def test_a_compiled_step_equals_the_runge_kutta_step(monkeypatch, members):
    """``CompiledPlaneLaw.step`` against ``integrator.rk_step`` on the same law (DOPRI5, the
    contact terms on) from recorded states of a tumbling box: the same stages summed in
    another order, so the same step to rounding; lockstep members too."""
    from elastic_anim.dynamics.integrator import rk_step
    from elastic_anim.dynamics.tableaus import DOPRI5

    body = box()
    law, states = recorded_contact(monkeypatch, body, (0.1, 0.0, 1.0),
                                   ContactParams(2e5, 0.5, (0.1, -0.05), friction=0.5), (3, 1, -2))
    if members > 1:
        model = BounceModel(body, [PlaneCollider(normal=(0.1, 0.0, 1.0))], G)
        law = contact.contact_force(model, [ContactParams(2e5 * (1 + 0.01 * b), 0.5, friction=0.5)
                                            for b in range(members)], 0, law.clippers)
    compiled = law.compiled
    on = contact.ContactEquation(law)
    checked = 0
    for y in states[1:-1:2]:
        ys = np.repeat(y[None], members, axis=0)
        law.compiled = None
        fs = on(ys)
        reference = rk_step(DOPRI5, on, ys, fs, 2e-3)        # the Python law (it rebuilds)
        law.compiled = compiled
        fast = compiled.step(DOPRI5, ys, fs, 2e-3)
        if fast is None:
            continue
        for got, want in zip(fast[:2], reference[:2]):
            np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11 * np.abs(want).max())
        # the error estimate is a difference of stages: equal to the rounding of h |F|
        np.testing.assert_allclose(fast[2][0], reference[2][0], rtol=0.0, atol=1e-13 * 2e-3 * np.abs(fs).max())
        assert np.abs(reference[2][0]).max() > 1e3 * 1e-13 * 2e-3 * np.abs(fs).max()
        checked += 1
    assert checked > 5


def test_a_step_that_leaves_a_tree_band_is_taken_compiled_on_a_band_built_for_it(monkeypatch):
    """A large mesh's ``TreeBand`` covers a small margin: a step whose stages leave it is
    taken again on a band rebuilt at the step's start with the step's reach, and it equals
    ``integrator.rk_step`` of the Python law (which rebuilds its bands stage by stage)."""
    from elastic_anim.dynamics import integrator
    from elastic_anim.dynamics.contact import TABLEAU

    monkeypatch.setattr(penetration, "TREE_FACES", 10)
    monkeypatch.setattr(penetration, "TREE_BAND_MARGIN", 0.01)      # the step below leaves it
    clear_prepared_meshes()
    law, states = recorded_contact(monkeypatch, ball(), (0.0, 0.2, 1.0), ContactParams(1e4, 2.0, friction=0.3),
                                   (0, 2, 1))
    clear_prepared_meshes()
    compiled = law.compiled
    clipper = law.clippers[0]
    assert isinstance(clipper, penetration.TreeClip)
    y = states[len(states) // 2][None].copy()
    law.compiled = None
    f = law(y, True)
    h = 2e-2                                     # moves the ball far beyond the band's margin
    y_slow, f_slow, (err_slow,) = integrator.rk_step(TABLEAU, lambda s: law(s, True), y, f, h)
    assert np.abs(y_slow[0, :3] - y[0, :3]).max() > 2.0 * clipper.margin
    law.compiled = compiled
    q = y[0, 6:10] / np.linalg.norm(y[0, 6:10])
    clipper.rebuild(rot.to_matrix(q.tolist()), y[0, :3])          # the band at the start only
    before = clipper.rebuilds
    step = compiled.step(TABLEAU, y, f, h)
    assert step is not None and clipper.rebuilds == before + 1
    y_fast, f_fast, (err_fast,) = step
    np.testing.assert_allclose(y_fast, y_slow, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f_fast, f_slow, rtol=1e-9, atol=1e-9 * np.abs(f_slow).max())
    np.testing.assert_allclose(err_fast, err_slow, atol=1e-9 * np.abs(y_slow).max())
