"""The RIGID contact model against closed-form mechanics, and the PAPER model unchanged.

Bodies: a 642-vertex icosphere (r = 0.5 m, 1 kg) and trimesh boxes; SI units throughout.
"""

import numpy as np
import pytest
import trimesh
from derivatives import lockstep_and_central
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from elastic_anim import rotation as rot
from elastic_anim.dynamics import BounceModel, ContactParams, ContactPhase, PlaneCollider, State, simulate
from elastic_anim.dynamics.force import FRICTION_RELAXATION
from elastic_anim.mesh import ElasticBody, icosphere

G = np.array([0.0, 0.0, -9.81])


@pytest.fixture(scope="module")
def ball():
    v, f = icosphere(0.5, 3)
    return ElasticBody(v, f, mass=1.0)


def box(extents=(0.6, 0.4, 0.3), mass=2.0):
    m = trimesh.creation.box(extents=extents)
    return ElasticBody(np.asarray(m.vertices), np.asarray(m.faces), mass=mass)


def quat(rotvec):
    """(4,) w, x, y, z of a rotation vector (rad)."""
    return rot.from_rotation_vector(np.asarray(rotvec, dtype=float))


def energy(body, s: State, gravity=G) -> float:
    """Translational + rotational + potential energy (J) of state s (no penetration)."""
    r = rot.to_matrix(s.q / np.linalg.norm(s.q))
    spin = s.omega @ (r @ body.inertia @ r.T) @ s.omega
    return 0.5 * body.mass * s.v @ s.v + 0.5 * spin - body.mass * gravity @ s.x


def vertex_towards(body, direction):
    """(4,) orientation turning the body's vertex 0 (an icosphere's 5-fold vertex) to
    ``direction``: the penetrating cap is then symmetric about it."""
    down = body.local_vertices[0] / np.linalg.norm(body.local_vertices[0])
    q = Rotation.align_vectors([direction], [down])[0].as_quat()
    return np.array([q[3], q[0], q[1], q[2]])


def contact_phases(traj):
    return [p for p in traj.phases if isinstance(p, ContactPhase)]


def test_sliding_ball_leaves_rolling_at_five_sevenths(ball):
    """A ball set sliding at 2 m/s without spin on a floor with mu = 0.8 rolls at
    v0 / (1 + I / (m d^2)) (5/7 for a solid sphere; d the lever arm from the centre of mass
    to the centroid of the penetrating volume, where friction acts), without slip."""
    v0, t_end = 2.0, 0.4                 # sliding stops after (2/7) v0 / (mu g) = 0.07 s
    traj = simulate(ball, [PlaneCollider()], G, position=[0, 0, 0.4952], velocity=[v0, 0, 0],
                    contact=ContactParams(2.5e5, 5.0, friction=0.8), duration=t_end)
    v, w = traj.sample_velocities([t_end])
    end = contact_phases(traj)[-1].end
    r = rot.to_matrix(end.q)
    pen = traj.model.mesh.clip(r, end.x, PlaneCollider())
    arm = pen.centroid - end.x
    lever = -arm[2]
    expected = 1.0 / (1.0 + ball.inertia[1, 1] / (ball.mass * lever ** 2))
    ratio = v[0, 0] / v0
    slip = (end.v + np.cross(end.omega, arm))[:2]
    print(f"rolling ratio {ratio:.6f}, mesh closed form {expected:.6f}, 5/7 = {5 / 7:.6f}, "
          f"slip {np.linalg.norm(slip):.1e} m/s")
    assert ratio == pytest.approx(expected, abs=1e-3)
    # The ideal sphere's 5/7, up to the mesh (I = 0.398 m r^2) and the lever (d < r by the depth).
    assert ratio == pytest.approx(5 / 7, rel=5e-3)
    assert np.linalg.norm(slip) < 1e-3 * v0


def test_a_sliding_box_loses_mu_times_the_normal_impulse_of_its_speed():
    """Coulomb while it slides: a flat box thrown along the floor (hopping a little) changes
    its horizontal momentum by mu times the floor's normal impulse, which is the change of
    its vertical momentum plus m g t (closed form, to 0.5 % of the speed it loses; the box
    rocks a little, and the friction acts at the centroid of the sunk volume)."""
    m = trimesh.creation.box(extents=(0.8, 0.8, 0.1))
    body = ElasticBody(np.asarray(m.vertices), np.asarray(m.faces), mass=2.0)
    mu = 0.3
    traj = simulate(body, [PlaneCollider()], G, position=[0, 0, 0.052], velocity=[2.0, 0, 0],
                    contact=ContactParams(2e5, 20.0, friction=mu), duration=1.0)
    t = np.linspace(traj.contacts[0].start_time + 0.01, 0.5, 50)
    v, _ = traj.sample_velocities(t)
    assert v[-1, 0] > 0.3                       # still sliding forward at the end
    lost = v[:, 0] - v[0, 0]
    coulomb = -mu * ((v[:, 2] - v[0, 2]) - G[2] * (t - t[0]))
    print(f"speed lost {-lost[-1]:.4f} m/s, Coulomb's {-coulomb[-1]:.4f} m/s")
    assert np.abs(lost - coulomb).max() < 5e-3 * np.abs(lost).max()


def test_tumbling_box_keeps_its_energy_without_damping_and_friction():
    """R = mu = 0: the contact force is conservative (buoyancy-like), so the total energy at
    every contact end equals the energy at the start within 0.1 %."""
    body = box()
    traj = simulate(body, [PlaneCollider()], G, position=[0, 0, 1.2], velocity=[0.5, 0.2, 0],
                    orientation=quat([0.4, 0.7, 0.1]), angular_velocity=[2.0, -1.0, 3.0],
                    contact=ContactParams(2e5, 0.0, friction=0.0), duration=3.0)
    phases = [p for p in contact_phases(traj) if p.ended]
    assert len(phases) >= 3
    e0 = energy(body, traj.phases[0].start)
    drift = max(abs(energy(body, p.end) - e0) / e0 for p in phases)
    print(f"{len(phases)} contacts, largest energy drift {drift:.2e}")
    assert drift < 1e-3
    spins = [np.linalg.norm(p.end.omega) for p in phases]
    assert max(spins) - min(spins) > 0.1          # energy moves between spin and bounce


def test_frictionless_floor_keeps_the_horizontal_velocity_of_a_tilted_cylinder():
    """mu = 0 on a horizontal floor: the force is vertical, so v_x, v_y never change (RIGID);
    the PAPER model's sideways F_hat changes them (why RIGID exists)."""
    m = trimesh.creation.cylinder(radius=0.3, height=0.8, sections=32)
    body = ElasticBody(np.asarray(m.vertices), np.asarray(m.faces), mass=1.0)
    kw = dict(position=[0, 0, 1.0], velocity=[2.0, 0, 0], orientation=quat([0.5, 0.3, 0]),
              contact=ContactParams(2e5, 0.5, friction=0.0), duration=2.0)
    times = np.linspace(0, 2.0, 401)
    rigid = simulate(body, [PlaneCollider()], G, **kw)
    v, _ = rigid.sample_velocities(times)
    assert len(rigid.contacts) >= 2
    steps = np.concatenate([p.v for p in contact_phases(rigid)])
    assert np.abs(steps[:, :2] - [2.0, 0.0]).max() < 1e-12
    assert np.abs(v[:, :2] - [2.0, 0.0]).max() < 1e-12
    paper = simulate(body, [PlaneCollider()], G, contact_model="paper", **kw)
    vp, _ = paper.sample_velocities(times)
    print(f"PAPER v_x range {vp[:, 0].min():.3f}..{vp[:, 0].max():.3f} m/s, RIGID exactly 2")
    assert np.abs(vp[:, 0] - 2.0).max() > 0.05


@pytest.mark.parametrize("shape", ["cube", "ball"])
def test_mirror_reflection_off_a_tilted_plane_without_gravity(ball, shape):
    """No gravity, R = mu = 0: the outgoing velocity is the mirror image of the incoming one."""
    n = np.array([np.sin(0.5), 0.0, np.cos(0.5)])
    if shape == "cube":
        body, q = box((0.5, 0.5, 0.5), 1.0), quat([0, 0.5, 0])     # a face parallel to the plane
    else:
        body, q = ball, vertex_towards(ball, -n)                   # symmetric faceting
    v_in = np.array([1.0, 0.3, -3.0])
    traj = simulate(body, [PlaneCollider([0, 0, 0], n)], (0, 0, 0), position=1.0 * n - 0.1 * v_in,
                    velocity=v_in, orientation=q, contact=ContactParams(2e5, 0.0, friction=0.0),
                    duration=0.5, rtol=1e-9)
    (phase,) = contact_phases(traj)
    mirror = v_in - 2 * (v_in @ n) * n
    error = np.linalg.norm(phase.end.v - mirror) / np.linalg.norm(v_in)
    print(f"{shape}: mirror law relative error {error:.2e}")
    assert error < 1e-6


def euler_reference(inertia, q0, omega0, t):
    """Orientation (4,) at t (s) of the torque-free body, by solve_ivp on the body-frame
    Euler equations and the quaternion (independent of the engine's integrator)."""
    inv = np.linalg.inv(inertia)
    r0 = rot.to_matrix(q0)
    wb0 = r0.T @ omega0

    def f(_, y):
        wb, q = y[:3], y[3:]
        dw = inv @ np.cross(inertia @ wb, wb)
        return np.concatenate([dw, 0.5 * rot.multiply(q, np.concatenate([[0.0], wb]))])

    sol = solve_ivp(f, (0, t), np.concatenate([wb0, q0]), method="DOP853", rtol=1e-13, atol=1e-14)
    q = sol.y[3:, -1]
    return q / np.linalg.norm(q)


def test_angular_momentum_is_kept_in_flight_and_an_asymmetric_body_wobbles():
    """In flight L = R I R^T omega is constant (1e-9), omega itself changes (near the middle
    axis a box tumbles), and the orientation matches an independent Euler-equation solve."""
    body = box((0.6, 0.4, 0.2), 1.0)
    q0, w0 = quat([0.2, 0.1, 0.3]), np.array([0.3, 6.0, 0.2])
    floor = PlaneCollider([0, 0, -100.0], [0, 0, 1])
    traj = simulate(body, [floor], G, position=[0, 0, 1], orientation=q0, angular_velocity=w0,
                    duration=2.0)
    times = np.linspace(0, 2.0, 101)
    _, q = traj.sample(times)[:2]
    _, w = traj.sample_velocities(times)
    momenta = np.array([rot.to_matrix(qq) @ body.inertia @ rot.to_matrix(qq).T @ ww for qq, ww in zip(q, w)])
    spread = np.abs(momenta - momenta[0]).max() / np.linalg.norm(momenta[0])
    wobble = np.abs(w - w0).max() / np.linalg.norm(w0)
    ref = euler_reference(body.inertia, q0, w0, 2.0)
    q_error = min(np.abs(q[-1] - ref).max(), np.abs(q[-1] + ref).max())
    print(f"L spread {spread:.2e}, omega changes by {wobble:.2f} of |omega0|, q error {q_error:.2e}")
    assert spread < 1e-9
    assert wobble > 0.1
    assert q_error < 1e-8


#: PAPER samples of one scene: two colliders, the ball and a 0.6 x 0.4 x 0.3 m box, position at
#: t = 1 s and 2 s, orientation at 2 s and the contact end times. Taken when the contact steps
#: began to keep the contact terms on at every stage and the default tolerance became 1e-8:
#: these lie within 2e-6 (ball) and 1e-7 (box) of an rtol 1e-11 run of the same scene; the
#: earlier numbers (main before the RIGID model) lay 3e-4 and 4e-4 from it.
PAPER_REFERENCE = {
    "ball": ([0.9898457344331928, 0.29810000727266667, 0.9570838247909685],
             [1.9596627925189178, 0.5930405762998422, 0.6271596063457985],
             [-0.0763085920032964, 0.2676186396065125, 0.9591910280508428, -0.05009824576171773],
             [0.4092709566778696, 1.1893888521008475, 1.9625043250001935]),
    "box": ([1.0216146724405382, 0.12952487824155426, 1.3825952108767454],
            [1.1813115903152527, -0.28486519181130054, 1.2999285876682876],
            [0.4526807119169258, 0.4320052217569876, 0.670484417364072, 0.39862552289716974],
            [0.48924826898309914, 1.4570642136507137]),
}


@pytest.mark.parametrize("name", ["ball", "box"])
def test_paper_results_unchanged(ball, name):
    """contact_model='paper' keeps its numbers (``PAPER_REFERENCE``; 1e-12 so a different
    BLAS cannot fail it)."""
    body, vel, om = (ball, [1.0, 0.3, 0], [0, 0, 3]) if name == "ball" else (box(), [2.0, 0, 0], [1.0, 2.0, 0.5])
    traj = simulate(body, [PlaneCollider(), PlaneCollider([2.5, 0, 0], [-1, 0, 0.2])], position=[0, 0, 1.2],
                    velocity=vel, angular_velocity=om, contact=ContactParams(2e5, 0.5), duration=2.0,
                    contact_model="paper")
    p, q, _ = traj.sample([1.0, 2.0])
    p1, p2, q2, ends = PAPER_REFERENCE[name]
    np.testing.assert_allclose(p[0], p1, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(p[1], p2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(q[1], q2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose([c.end_time for c in traj.contacts], ends, rtol=1e-12)


def test_rigid_equals_paper_for_a_ball_without_friction(ball):
    """A ball dropped vertex-down (its faceting symmetric about the normal) with mu = 0: the
    two models give the same centre-of-mass path (1e-9 m), several damped bounces."""
    q = vertex_towards(ball, [0, 0, -1])
    times = np.linspace(0, 2.5, 501)
    paths = {}
    for model in ("paper", "rigid"):
        traj = simulate(ball, [PlaneCollider()], G, position=[0, 0, 1.2], orientation=q,
                        contact=ContactParams(2.5e5, 0.3, friction=0.0), duration=2.5,
                        contact_model=model)
        paths[model] = traj.sample(times)[0]
        assert len(traj.contacts) >= 3
    diff = np.abs(paths["paper"] - paths["rigid"]).max()
    print(f"RIGID - PAPER centre of mass: {diff:.2e} m")
    assert diff < 1e-9


def rigid_rhs(body, params, normal=np.array([0.0, 0.0, 1.0])):
    """An independent RIGID right-hand side for solve_ivp: y = [x, v, q, L] (13,), one plane
    z = 0, the same force law as documented in force.py (written out again here)."""
    from elastic_anim.dynamics import ClippingMesh

    mesh = ClippingMesh(body.local_vertices, body.faces)
    plane = PlaneCollider()
    inv = np.linalg.inv(body.inertia)
    size = mesh.bounding_radius
    relax = np.sqrt(params.kappa * size ** 2 / body.mass) / FRICTION_RELAXATION

    def f(_, y):
        x, v, q, L = y[:3], y[3:6], y[6:10] / np.linalg.norm(y[6:10]), y[10:]  # noqa: N806 (L: angular momentum)
        r = rot.to_matrix(q)
        inv_w = r @ inv @ r.T
        w = inv_w @ L
        pen = mesh.clip(r, x, plane)
        force, torque = np.zeros(3), np.zeros(3)
        if pen.volume > 0:
            arm = pen.centroid - x
            vp = v + np.cross(w, arm)
            vn = vp @ normal
            nf = params.kappa * pen.volume - params.damping * vn
            slip = vp - vn * normal
            speed = np.linalg.norm(slip)
            force = nf * normal
            if speed > 0:
                t = slip / speed
                lever = np.cross(arm, t)
                m_eff = 1.0 / (1.0 / body.mass + lever @ inv_w @ lever)
                cap = params.friction * max(nf, 0.0)
                grip = cap * np.tanh(relax * m_eff * speed / cap) if cap > 0 else 0.0
                force = force - grip * t
            torque = np.cross(arm, force)
        qdot = 0.5 * rot.multiply(np.concatenate([[0.0], w]), q)
        return np.concatenate([v, G + force / body.mass, qdot, torque])

    return f


def test_one_rigid_contact_matches_solve_ivp():
    """A spinning, tilted box landing with R and mu: the contact's end state matches an
    independent solve_ivp integration of the documented law (DOP853, rtol 1e-11)."""
    body = box()
    params = ContactParams(2e5, 2.0, friction=0.5)
    model = BounceModel(body, [PlaneCollider()], G, rtol=1e-10)
    q0 = quat([0.3, 0.5, 0.2])
    lowest = model.lowest_height(np.zeros(3), q0)[0]
    s = State(0.0, np.array([0, 0, -lowest]), np.array([1.5, 0.4, -2.5]), q0, np.array([1.0, -2.0, 4.0]))
    phase = model.contact(s, params, 0, 5.0)
    assert phase.ended
    sol = solve_ivp(rigid_rhs(body, params), (0.0, phase.end.t), model.row(s), method="DOP853",
                    rtol=1e-11, atol=1e-12)
    y = sol.y[:, -1]
    ref = State(phase.end.t, y[:3], y[3:6], y[6:10] / np.linalg.norm(y[6:10]),
                rot.to_matrix(y[6:10] / np.linalg.norm(y[6:10])) @ np.linalg.inv(body.inertia)
                @ rot.to_matrix(y[6:10] / np.linalg.norm(y[6:10])).T @ y[10:])
    errors = [np.abs(phase.end.x - ref.x).max(), np.abs(phase.end.v - ref.v).max(),
              np.abs(phase.end.omega - ref.omega).max()]
    print(f"contact {phase.end.t:.4f} s, |dx| {errors[0]:.1e} m, |dv| {errors[1]:.1e} m/s, "
          f"|domega| {errors[2]:.1e} rad/s")
    assert errors[0] < 1e-7 and errors[1] < 1e-6 and errors[2] < 1e-5


def test_rigid_lockstep_members_give_the_derivatives_of_the_contact():
    """contact_batch under RIGID: the members' differences (kappa, R, mu perturbed) agree with
    central differences of whole contacts (rtol 1e-9: the spin's central differences carry
    the adaptive stepping's noise at looser tolerances)."""
    body = box()
    model = BounceModel(body, [PlaneCollider()], G, rtol=1e-9)
    q0 = quat([0.3, 0.5, 0.2])
    s = State(0.0, np.array([0, 0, -model.lowest_height(np.zeros(3), q0)[0]]), np.array([1.5, 0, -2.5]),
              q0, np.array([0.0, 1.0, 0.0]))
    lockstep, central = lockstep_and_central(model, s)
    scale = np.abs(central).max(axis=0)
    assert np.all(np.abs(lockstep - central) <= 0.02 * scale + 2e-4)


@pytest.mark.parametrize("spin, friction, tilt", [((0, 0, 0), 0.5, (0.0, 0.0)),
                                                  ((3, 1, -2), 0.5, (0.1, -0.05)),
                                                  ((0, 4, 0), 0.0, (0.0, 0.0))])
def test_one_member_scalar_law_equals_the_batch_law(spin, friction, tilt):
    """A simulation's one member takes the force law in Python floats (``rigid_one``); at
    every recorded state of a real contact (spinning, tilted, frictionless) it gives the
    numpy batch law's dY/dt to rounding, with the contact terms forced on and by V."""
    from elastic_anim.dynamics import contact
    from elastic_anim.dynamics.model import BounceModel as Model

    runs = []
    original = contact.integrate_contact

    def keep(*args, **kwargs):
        runs.append(original(*args, **kwargs))
        return runs[-1]

    model = Model(box(), [PlaneCollider(normal=(0.1, 0.0, 1.0))], G)
    start = State(0.0, np.array([0.0, 0.0, 0.6]), np.array([1.0, 0.3, -1.0]), quat([0.3, 0.2, 0.1]),
                  np.array(spin, dtype=float) @ model.body.inertia)
    import elastic_anim.dynamics.model as model_module
    model_module.integrate_contact = keep
    try:
        model.contact(start, ContactParams(2e5, 0.5, tilt, friction=friction), 0, 5.0)
    finally:
        model_module.integrate_contact = original
    law = runs[0].rhs
    assert law.planes_only
    law.compiled = None         # the two Python laws (``test_rigid_kernel``: the compiled one)
    checked = 0
    for y in runs[0].ys:
        for touching in (True, None):
            one = law(y[None], touching)
            law.planes_only = False
            batch = law(np.vstack([y, y]), touching)[:1]
            law.planes_only = True
            np.testing.assert_allclose(one, batch, rtol=1e-13, atol=1e-13 * np.abs(batch).max())
            checked += 1
    assert checked > 20
