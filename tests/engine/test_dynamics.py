import numpy as np
import pytest
from scipy.integrate import solve_ivp

from elastic_anim.dynamics import BounceModel, ContactParams, PlaneCollider, simulate
from elastic_anim.errors import CancelledError, ParameterError, SimulationError
from elastic_anim.mesh import ElasticBody, icosphere

G = np.array([0.0, 0.0, -9.81])


@pytest.fixture(scope="module")
def ball():
    v, f = icosphere(0.5, 3)
    return ElasticBody(v, f, mass=1.0)


def drop(body, z=1.5, kappa=2.5e5, damping=0.0, duration=4.0, rtol=1e-6, **kw):
    return simulate(body, [PlaneCollider()], G, position=[0, 0, z], contact=ContactParams(kappa, damping),
                    duration=duration, rtol=rtol, **kw)


def apexes(traj, n=20001):
    t = np.linspace(0, traj.duration, n)
    p, _, _ = traj.sample(t)
    c = traj.contacts
    return np.array([p[(t > c[i].end_time) & (t < c[i + 1].start_time), 2].max()
                     for i in range(len(c) - 1) if c[i].end_time is not None])


def test_free_flight_is_the_closed_form_parabola(ball):
    v0 = np.array([1.2, -0.4, 3.0])
    traj = simulate(ball, [PlaneCollider()], G, position=[0, 0, 2.0], velocity=v0,
                    angular_velocity=[0.0, 2.0, 0.0], duration=3.0)
    t = np.linspace(0, traj.contacts[0].start_time, 50, endpoint=False)
    p, q, contact = traj.sample(t)
    expect = np.array([0, 0, 2.0]) + v0 * t[:, None] + 0.5 * G * t[:, None] ** 2
    np.testing.assert_allclose(p, expect, atol=1e-12)
    assert not contact.any()
    # constant spin about y in flight: rotation angle = 2 t
    angle = 2 * np.arccos(np.clip(np.abs(q[:, 0]), 0, 1))
    np.testing.assert_allclose(angle, (2.0 * t) % (2 * np.pi), atol=1e-9)


def test_air_drag_flight_matches_numerical_integration(ball):
    c_air = 0.3
    v0 = np.array([2.0, 0.0, 4.0])
    traj = simulate(ball, [PlaneCollider()], G, position=[0, 0, 1.0], velocity=v0, air_drag=c_air, duration=0.5)
    t_end = traj.contacts[0].start_time if traj.contacts else 0.5
    sol = solve_ivp(lambda t, y: np.r_[y[3:], G - c_air / ball.mass * y[3:]], (0, t_end),
                    np.r_[0, 0, 1.0, v0], rtol=1e-12, atol=1e-12, dense_output=True)
    t = np.linspace(0, t_end, 30)
    p, _, _ = traj.sample(t)
    np.testing.assert_allclose(p, sol.sol(t)[:3].T, atol=1e-9)


def test_contact_start_time_is_located_to_a_microsecond(ball):
    z0 = 1.5
    traj = drop(ball, z0, duration=1.0)
    lowest = ball.local_vertices[:, 2].min()
    expect = np.sqrt(2 * (z0 + lowest) / 9.81)
    assert traj.contacts[0].start_time == pytest.approx(expect, abs=1e-6)
    model = traj.model
    c = traj.contacts[0]
    for t_event, sign in ((c.start_time, -1), (c.end_time, +1)):
        before, _, _ = traj.sample([t_event - 1e-6])
        after, _, _ = traj.sample([t_event + 1e-6])
        q = np.array([1.0, 0, 0, 0])
        h_before = model.lowest_height(before[0], q)[0]
        h_after = model.lowest_height(after[0], q)[0]
        assert sign * h_after > 0 > sign * h_before


def test_no_damping_returns_to_drop_height(ball):
    traj = drop(ball, 1.5, duration=6.0)
    a = apexes(traj)
    assert len(a) >= 4
    np.testing.assert_allclose(a, 1.5, rtol=2e-3)
    assert np.abs(a - 1.5).max() / 1.0 < 1e-3      # in practice well inside the 0.2 % floor


def test_damping_lowers_every_bounce(ball):
    traj = drop(ball, 1.5, damping=2.0, duration=6.0)
    a = apexes(traj)
    assert len(a) >= 3 and np.all(np.diff(a) < 0) and a[0] < 1.5


def test_results_converge_as_tolerance_tightens(ball):
    ref = drop(ball, 1.5, duration=3.0, rtol=1e-10).contacts[2].end_time
    errs = [abs(drop(ball, 1.5, duration=3.0, rtol=r).contacts[2].end_time - ref) for r in (1e-4, 1e-6, 1e-8)]
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-5


@pytest.mark.parametrize("kappa,mass", [(1e3, 1e-3), (1e3, 1.0), (1e6, 1.0), (1e6, 1e3),
                                        (1e9, 1e-3), (1e9, 1.0), (1e9, 1e3)])
def test_stable_over_stiffness_and_mass_range(kappa, mass):
    v, f = icosphere(0.5, 3)
    body = ElasticBody(v, f, mass=mass)
    traj = drop(body, 1.0, kappa=kappa, duration=2.2)
    a = apexes(traj, n=200001)
    assert len(traj.contacts) >= 2 and len(a) >= 1
    np.testing.assert_allclose(a, 1.0, rtol=2e-3)


def test_too_soft_for_the_mass_says_so():
    v, f = icosphere(0.5, 3)
    body = ElasticBody(v, f, mass=1e3)
    with pytest.raises(SimulationError, match="kappa"):
        drop(body, 1.0, kappa=1e3, duration=2.0)


def test_deterministic(ball):
    a = simulate(ball, [PlaneCollider()], G, position=[0, 0, 1.2], velocity=[1, 0.3, 0],
                 angular_velocity=[0, 0, 3], contact=ContactParams(2e5, 0.5), duration=3.0)
    b = simulate(ball, [PlaneCollider()], G, position=[0, 0, 1.2], velocity=[1, 0.3, 0],
                 angular_velocity=[0, 0, 3], contact=ContactParams(2e5, 0.5), duration=3.0)
    t = np.arange(73) / 24
    for x, y in zip(a.sample(t), b.sample(t)):
        assert np.array_equal(x, y)


def test_rolling_rotation_follows_translation(ball):
    traj = simulate(ball, [PlaneCollider()], G, position=[0, 0, 1.0], velocity=[2.0, 0, 0], duration=1.5)
    c = traj.contacts[0]
    phase = next(p for p in traj.phases if hasattr(p, "t"))
    # After the contact the body spins about +y (rolling towards +x), omega = v_t / rho.
    omega = phase.end.omega
    assert omega[1] > 0 and abs(omega[0]) < 1e-9 and abs(omega[2]) < 1e-9
    assert omega[1] == pytest.approx(phase.end.v[0] / (c.end_position[2]), rel=0.05)


def test_segments_override_from_their_contact_on(ball):
    seg = [ContactParams(2.5e5, 0.0), ContactParams(1e5, 1.0)]
    traj = drop(ball, 1.5, duration=5.0, segments=seg)
    ks = [(c.kappa, c.damping) for c in traj.contacts]
    assert ks[0] == (2.5e5, 0.0) and all(k == (1e5, 1.0) for k in ks[1:])


def test_starting_in_contact_and_resting(ball):
    traj = drop(ball, 0.495, damping=50.0, duration=5.0)
    assert traj.contacts[0].start_time == 0.0
    p, _, contact = traj.sample([5.0])
    assert contact[0]
    # at rest: kappa V = m g
    model = traj.model
    vol = model.mesh.clip(np.eye(3), p[0], PlaneCollider()).volume
    assert 2.5e5 * vol == pytest.approx(9.81, rel=1e-3)


def test_bad_parameters_are_typed(ball):
    with pytest.raises(ParameterError):
        ContactParams(-1.0)
    with pytest.raises(ParameterError):
        ContactParams(1e5, -0.1)
    with pytest.raises(ParameterError):
        drop(ball, 1.5, duration=-1)
    with pytest.raises(ParameterError):
        simulate(ball, [PlaneCollider()], G, position=[0, np.nan, 1], duration=1.0)
    with pytest.raises(ParameterError):
        BounceModel(ball, [], G)


def test_progress_and_cancel(ball):
    seen = []
    drop(ball, 1.5, duration=2.0, progress=lambda f: seen.append(f) or False)
    assert seen and seen[-1] == pytest.approx(1.0) and all(np.diff(seen) >= 0)
    with pytest.raises(CancelledError):
        drop(ball, 1.5, duration=2.0, progress=lambda f: True)
    with pytest.raises(CancelledError):        # a cancel asked at the very end is not lost
        drop(ball, 1.5, duration=2.0, progress=lambda f: f >= 1.0)


def test_lockstep_members_give_the_derivatives_of_the_contact(ball):
    """contact_batch: member 0 is the ordinary contact; the others' differences from it are
    derivatives (w.r.t. kappa, R and tilt) that agree with central differences of whole runs.
    The tilt is the PAPER model's control, so this is the PAPER model (RIGID: test_rigid.py)."""
    from elastic_anim.dynamics import State
    model = BounceModel(ball, [PlaneCollider()], G, contact_model="paper")
    first = drop(ball, 1.2, damping=0.3, duration=1.0, velocity=[1.0, 0, 0], contact_model="paper").phases[1]
    s = State(first.t[0], first.x[0].copy(), first.v[0].copy(), first.q[0].copy(), np.zeros(3))

    def params(z):
        return ContactParams(2.5e5 * np.exp(z[0]), 0.3 + z[1], (z[2], z[3]))

    z = np.array([0.1, 0.05, 0.02, 0.03])
    eps = 1e-6
    members = [params(z)] + [params(z + eps * e) for e in np.eye(4)]
    y = np.concatenate([s.x, s.v, s.q])
    ends, ended = model.contact_batch(np.tile(y, (5, 1)), s.t, members, 1, 10.0)
    assert ended
    single = model.contact(s, members[0], 1, 10.0).end
    assert abs(ends[0].t - single.t) < 1e-7
    np.testing.assert_allclose(ends[0].x, single.x, atol=1e-7)

    def out(e):
        return np.concatenate([[e.t], e.x, e.v])

    lockstep = np.array([(out(ends[i + 1]) - out(ends[0])) / eps for i in range(4)]).T
    h = 1e-2          # smaller steps drown in the adaptive stepping's noise (~1e-6)
    central = np.array([(out(model.contact(s, params(z + h * e), 1, 10.0).end)
                         - out(model.contact(s, params(z - h * e), 1, 10.0).end)) / (2 * h)
                        for e in np.eye(4)]).T
    scale = np.abs(central).max(axis=0)
    assert np.all(np.abs(lockstep - central) <= 0.02 * scale + 2e-4)


@pytest.mark.parametrize("name, steps, order", [("DOPRI5", (0.1, 0.05), 5), ("DOP853", (0.4, 0.2), 8)])
def test_one_step_function_for_a_state_and_a_batch(name, steps, order):
    """rk_step on y' = A y (a damped oscillator, closed form) has each tableau's order (local
    error O(h^(order+1))), its f_new is rhs(y_new), and a batch of states advances row by row
    as each state alone (to rounding); dopri_step is rk_step with DOPRI5."""
    from scipy.linalg import expm

    from elastic_anim.dynamics import tableaus
    from elastic_anim.dynamics.integrator import dopri_step, rk_step

    tableau = getattr(tableaus, name)
    a = np.array([[0.0, 1.0], [-4.0, -0.3]])
    def rhs(y):
        return y @ a.T

    y0 = np.array([[1.0, 0.0], [0.3, -2.0], [-1.0, 0.5]])
    errors = []
    for h in steps:
        y1, f1, errs = rk_step(tableau, rhs, y0, rhs(y0), h)
        exact = y0 @ expm(a * h).T
        errors.append(np.abs(y1 - exact).max())
        assert len(errs) == len(tableau.errors) and all(e.shape == y0.shape for e in errs)
        np.testing.assert_allclose(f1, rhs(y1), rtol=0, atol=1e-15)
        for row in range(3):
            alone, _, _ = rk_step(tableau, rhs, y0[row], rhs(y0[row]), h)
            np.testing.assert_allclose(alone, y1[row], rtol=1e-15, atol=1e-15)
        if name == "DOPRI5":
            np.testing.assert_array_equal(dopri_step(rhs, y0, rhs(y0), h)[0], y1)
    assert errors[0] / errors[1] > 2 ** (order + 0.5)


@pytest.mark.parametrize("contact_model", ["rigid", "paper"])
def test_a_batch_of_one_is_the_single_contact(ball, contact_model):
    """The single run and the lockstep derivatives share one loop: a batch of one member
    ends exactly where ``contact`` ends (both contact models)."""
    from elastic_anim.dynamics import State

    model = BounceModel(ball, [PlaneCollider()], G, contact_model=contact_model)
    first = drop(ball, 1.2, damping=0.3, duration=1.0, velocity=[1.0, 0, 0],
                 contact_model=contact_model).phases[1]
    s = State(first.t[0], first.x[0].copy(), first.v[0].copy(), first.q[0].copy(), np.zeros(3))
    p = ContactParams(2.5e5, 0.3)
    single = model.contact(s, p, 1, 10.0)
    ends, ended = model.contact_batch(model.row(s)[None], s.t, [p], 1, 10.0)
    assert ended and single.ended
    assert ends[0].t == single.end.t
    np.testing.assert_array_equal(ends[0].x, single.end.x)
    np.testing.assert_array_equal(ends[0].v, single.end.v)


def _phase_by_phase(traj, times):
    """Contact samples the plain way: each contact phase's own steps searched alone."""
    from elastic_anim import rotation as rot
    from elastic_anim.dynamics.integrator import hermite_cubic, hermite_quintic
    from elastic_anim.dynamics.state import ContactPhase
    starts = np.array([p.t[0] if isinstance(p, ContactPhase) else p.start.t for p in traj.phases])
    which = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(traj.phases) - 1)
    pos, ori, contact = np.full((len(times), 3), np.nan), np.full((len(times), 4), np.nan), np.zeros(len(times), bool)
    for i in np.unique(which):
        p, sel = traj.phases[i], np.flatnonzero(which == i)
        if not isinstance(p, ContactPhase):
            continue
        tt = np.clip(times[sel], p.t[0], p.t[-1])
        k = np.clip(np.searchsorted(p.t, tt, side="right") - 1, 0, len(p.t) - 2)
        h = p.t[k + 1] - p.t[k]
        s = (tt - p.t[k]) / h
        pos[sel] = hermite_quintic(p.x[k], p.v[k], p.a[k], p.x[k + 1], p.v[k + 1], p.a[k + 1], h[:, None], s)[0]
        ori[sel] = rot.normalize(hermite_cubic(p.q[k], p.qdot[k], p.q[k + 1], p.qdot[k + 1], h[:, None], s))
        contact[sel] = (times[sel] < p.t[-1]) | (not p.ended)
    return pos, ori, contact


@pytest.mark.parametrize("duration", [4.0, None])
def test_sampling_every_contact_at_once_equals_sampling_each_alone(ball, duration):
    """The contacts' samples are taken in one pass over all their steps: the same bits as
    searching each phase's own steps, at the step ends, the located ends, outside the range
    and in a contact the time range cuts short; a repeated sample returns fresh copies."""
    whole = drop(ball, duration=4.0, damping=0.5)
    c = whole.contacts
    assert len(c) >= 3
    traj = whole if duration else drop(ball, duration=0.5 * (c[2].start_time + c[2].end_time), damping=0.5)
    assert traj.contacts[-1].end_time is None or duration
    steps = np.concatenate([p.t for p in traj.phases if hasattr(p, "qdot")])
    spans = [np.linspace(x.start_time - 1e-3, (x.end_time or traj.duration) + 1e-3, 301) for x in traj.contacts]
    times = np.concatenate([np.linspace(-0.2, traj.duration + 0.2, 3001), steps, *spans,
                            [x.start_time for x in traj.contacts]])
    pos, ori, contact = traj.sample(times)
    ref_pos, ref_ori, ref_contact = _phase_by_phase(traj, times)
    in_contact_phase = ~np.isnan(ref_pos[:, 0])
    assert in_contact_phase.sum() > 800
    np.testing.assert_array_equal(pos[in_contact_phase], ref_pos[in_contact_phase])
    # the sign of a quaternion is made continuous along the whole sample
    np.testing.assert_array_equal(np.abs(ori[in_contact_phase]), np.abs(ref_ori[in_contact_phase]))
    np.testing.assert_array_equal(contact[in_contact_phase], ref_contact[in_contact_phase])
    assert not contact[~in_contact_phase].any()
    beyond = times > traj.duration
    assert beyond.any() and np.all(contact[beyond] == (duration is None))
    kept = [a.copy() for a in (pos, ori, contact)]
    for _ in range(2):          # the result is the caller's own: changing it changes no later one
        pos[:], ori[:], contact[:] = 0.0, 0.0, False
        pos, ori, contact = traj.sample(times)
        for first, again in zip(kept, (pos, ori, contact)):
            np.testing.assert_array_equal(first, again)
