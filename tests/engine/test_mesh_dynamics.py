"""Mesh colliders in the dynamics: both contact models against closed-form mechanics.

The references are closed forms (the mirror law of a frictionless conservative contact,
ballistic flight, energy, static equilibrium), the plane collider (a different clip formula)
and an independent boolean (manifold3d through trimesh) for volumes. SI units throughout.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from derivatives import lockstep_and_central
from scipy.spatial.transform import Rotation

from elastic_anim import rotation as rot
from elastic_anim.dynamics import (
    ContactParams,
    ContactPhase,
    MeshCollider,
    PlaneCollider,
    State,
    simulate,
)
from elastic_anim.dynamics.mesh_geometry import segment_distance
from elastic_anim.errors import SceneError
from elastic_anim.mesh import ElasticBody, icosphere
from elastic_anim.scene import parse_scene

G = np.array([0.0, 0.0, -9.81])
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def ball():
    v, f = icosphere(0.5, 3)
    return ElasticBody(v, f, mass=1.0)


@pytest.fixture(scope="module")
def small_ball():
    v, f = icosphere(0.1, 3)
    return ElasticBody(v, f, mass=1.0)


def box_body(extents=(0.6, 0.4, 0.3), mass=2.0):
    m = trimesh.creation.box(extents=extents)
    return ElasticBody(np.asarray(m.vertices), np.asarray(m.faces), mass=mass)


def quad(point, normal, half=5.0):
    """An open square (two triangles) through ``point`` facing ``normal``: a one-sided plane."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    e1, e2 = rot.tangent_basis(n)
    p = np.asarray(point, float)
    corners = [p + half * (a * e1 + b * e2) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return MeshCollider(corners, [[0, 1, 2], [0, 2, 3]])


def staircase(steps=4, depth=0.3, rise=0.15, width=1.0):
    """Closed stairs descending along +x: tread k (k = 0 top) at z = (steps - k) rise over
    x in [k depth, (k + 1) depth]; the mesh and the trimesh solid."""
    boxes = []
    for k in range(steps):
        b = trimesh.creation.box(extents=[depth * (k + 1), width, rise * (steps - k)])
        b.apply_translation([depth * (k + 1) / 2, 0.0, rise * (steps - k) / 2])
        boxes.append(b)
    solid = trimesh.boolean.union(boxes, engine="manifold")
    return MeshCollider(solid.vertices, solid.faces), solid


def vertex_towards(body, direction):
    """(4,) orientation turning the body's vertex 0 (an icosphere 5-fold vertex) to ``direction``."""
    down = body.local_vertices[0] / np.linalg.norm(body.local_vertices[0])
    q = Rotation.align_vectors([direction], [down])[0].as_quat()
    return np.array([q[3], q[0], q[1], q[2]])


def contact_phases(traj):
    return [p for p in traj.phases if isinstance(p, ContactPhase)]


def energy(body, s: State, gravity=G) -> float:
    r = rot.to_matrix(s.q / np.linalg.norm(s.q))
    spin = s.omega @ (r @ body.inertia @ r.T) @ s.omega
    return 0.5 * body.mass * s.v @ s.v + 0.5 * spin - body.mass * gravity @ s.x


def boolean_volume(body, s: State, solid) -> float:
    """Volume (m^3) of the rest body at state s inside ``solid``, by manifold3d's boolean."""
    r = rot.to_matrix(s.q / np.linalg.norm(s.q))
    posed = trimesh.Trimesh(body.local_vertices @ r.T + s.x, body.faces, process=False)
    part = trimesh.boolean.intersection([posed, solid], engine="manifold")
    return float(part.volume) if len(part.faces) else 0.0


# ------------------------------------------------------------------ mirror law
@pytest.mark.parametrize("shape", ["ball", "cube"])
def test_mirror_reflection_off_a_ramp_mesh_without_gravity(ball, shape):
    """No gravity, R = mu = 0, a ramp mesh tilted 0.5 rad (RIGID): the flat surface pushes
    along its normal only and the force is conservative, so the outgoing centre-of-mass
    velocity is the mirror image of the incoming one."""
    n = np.array([np.sin(0.5), 0.0, np.cos(0.5)])
    if shape == "cube":
        body, q = box_body((0.5, 0.5, 0.5), 1.0), rot.from_rotation_vector(np.array([0, 0.5, 0]))
    else:
        body, q = ball, vertex_towards(ball, -n)
    v_in = np.array([1.0, 0.3, -3.0])
    traj = simulate(body, [quad([0, 0, 0], n)], (0, 0, 0), position=1.0 * n - 0.1 * v_in,
                    velocity=v_in, orientation=q, contact=ContactParams(2e5, 0.0, friction=0.0),
                    duration=0.5, rtol=1e-9)
    (phase,) = contact_phases(traj)
    mirror = v_in - 2 * (v_in @ n) * n
    error = np.linalg.norm(phase.end.v - mirror) / np.linalg.norm(v_in)
    print(f"{shape}: mirror law relative error {error:.2e}")
    assert error < 1e-6


# ------------------------------------------------------------------ mesh = plane
@pytest.mark.parametrize("model", ["rigid", "paper"])
def test_ramp_mesh_gives_the_plane_colliders_trajectory(ball, model):
    """A ball bouncing down a tilted ramp with friction: the ramp as a mesh and as a plane
    give the same path (different clip formulas). RIGID agrees to rounding; PAPER's rolling
    about a mesh uses rho = |centre - centroid| instead of the centroid projected on the
    plane, so the ball turns slightly differently and its faceting shifts the path by up to
    1e-3 of its radius. At rtol 1e-6 both runs take the same steps (at the default 1e-8 one
    step count differs and the paths only agree to the integration error, ~1e-6 m), so RIGID
    shows the two clip formulas agree to rounding."""
    n = np.array([0.0, np.sin(0.3), np.cos(0.3)])
    kw = dict(position=[0.0, 0.0, 1.2], velocity=[0.5, 0.0, 0.0], duration=1.5,
              contact=ContactParams(2.5e5, 2.0, friction=0.5), contact_model=model, rtol=1e-6)
    plane = simulate(ball, [PlaneCollider([0, 0, 0], n)], G, **kw)
    mesh = simulate(ball, [quad([0, 0, 0], n, half=20.0)], G, **kw)
    assert len(plane.contacts) == len(mesh.contacts) >= 2
    times = np.linspace(0.0, 1.5, 61)
    xp, xm = plane.sample(times)[0], mesh.sample(times)[0]
    worst = float(np.abs(xp - xm).max())
    starts = max(abs(a.start_time - b.start_time) for a, b in zip(plane.contacts, mesh.contacts))
    print(f"{model}: largest path difference {worst:.2e} m, contact starts within {starts:.2e} s")
    if model == "rigid":
        assert worst < 1e-8 and starts < 1e-9
    else:
        assert worst < 1e-3 * 0.5 and starts < 1e-4


# ------------------------------------------------------------------ staircase
def test_ball_down_a_staircase_lands_on_successive_steps(small_ball):
    """A ball rolled off the top tread bounces down the stairs, one tread lower each contact.
    The first landing time is the ballistic closed form; every contact's collider point
    (lowest point of the ball where the contact starts) lies on the next lower tread."""
    steps, depth, rise, r = 4, 0.3, 0.15, 0.1
    stairs, _ = staircase(steps, depth, rise)
    x0 = np.array([0.12, 0.0, steps * rise + r + 0.05])
    v0 = np.array([1.0, 0.0, 0.0])
    traj = simulate(small_ball, [stairs], G, position=x0, velocity=v0,
                    contact=ContactParams(5e6, 40.0, friction=0.0), duration=1.2)
    contacts = [c for c in traj.contacts if c.end_time is not None]
    assert len(contacts) >= 4
    low = small_ball.local_vertices[:, 2].min()                  # the lowest vertex, -r
    t_first = np.sqrt(2.0 * (x0[2] + low - steps * rise) / 9.81)
    assert contacts[0].start_time == pytest.approx(t_first, abs=1e-6)
    treads = []
    for c in contacts[:4]:
        point = c.start_position + [0.0, 0.0, low]
        k = int(np.floor(point[0] / depth))
        treads.append(k)
        assert point[2] == pytest.approx((steps - k) * rise, abs=1e-4 * r)
        assert k * depth + 0.1 * r < point[0] < (k + 1) * depth
    print("treads", treads, "start x", [round(float(c.start_position[0]), 4) for c in contacts])
    assert treads == [0, 1, 2, 3]


# ------------------------------------------------------------------ thin wall
def test_fast_ball_into_a_thin_wall_reflects_and_never_passes(small_ball):
    """30 m/s into a 2 cm thick closed wall, no gravity, R = mu = 0: the search never steps
    over the wall, the ball never gets past its front, and it leaves at the mirror velocity."""
    wall = trimesh.creation.box(extents=[0.02, 2.0, 2.0])
    wall.apply_translation([1.0, 0.0, 0.0])
    body = ElasticBody(small_ball.vertices, small_ball.faces, mass=0.05)
    v_in = np.array([30.0, 2.0, 0.0])
    traj = simulate(body, [MeshCollider(wall.vertices, wall.faces)], (0, 0, 0),
                    position=[0.0, 0.0, 0.0], velocity=v_in,
                    contact=ContactParams(2e9, 0.0, friction=0.0), duration=0.1, rtol=1e-8)
    (phase,) = contact_phases(traj)
    assert phase.ended
    x, _, _ = traj.sample(np.linspace(0.0, 0.1, 2001))
    front = 1.0 - 0.01
    deepest = float(max(x[:, 0].max(), phase.x[:, 0].max()) + 0.1 - front)
    print(f"deepest penetration {deepest * 1e3:.2f} mm of a 20 mm wall, exit v {phase.end.v}")
    assert 0.0 < deepest < 0.02
    assert np.linalg.norm(phase.end.v - [-30.0, 2.0, 0.0]) < 1e-5 * 30.0


# ------------------------------------------------------------------ energy
def test_tumbling_box_keeps_its_energy_on_a_ramp_mesh():
    """R = mu = 0 on a ramp mesh (tilted 0.2 rad): the push kappa V along the flat face's
    normal at the centroid is conservative (buoyancy: its potential is kappa V times the
    depth of the centroid), so the total energy at every contact end equals the start's
    within 0.1 % while energy moves between spin and bounce."""
    n = np.array([np.sin(0.2), 0.0, np.cos(0.2)])
    body = box_body()
    traj = simulate(body, [quad([0, 0, 0], n, half=20.0)], G, position=[0.0, 0.0, 1.2],
                    velocity=[0.5, 0.2, 0.0],
                    orientation=rot.from_rotation_vector(np.array([0.4, 0.7, 0.1])),
                    angular_velocity=[2.0, -1.0, 3.0],
                    contact=ContactParams(2e5, 0.0, friction=0.0), duration=2.0)
    phases = [p for p in contact_phases(traj) if p.ended]
    assert len(phases) >= 3
    e0 = energy(body, traj.phases[0].start)
    drift = max(abs(energy(body, p.end) - e0) / e0 for p in phases)
    print(f"{len(phases)} contacts, largest energy drift {drift:.2e}")
    assert drift < 1e-3
    spins = [np.linalg.norm(p.end.omega) for p in phases]
    assert max(spins) - min(spins) > 0.1


# ------------------------------------------------------------------ resting
def test_ball_comes_to_rest_in_a_bowl(small_ball):
    """Dropped into a bowl (an open hemisphere's inside) with damping, the ball ends at rest
    at the bottom with kappa V = m g (static equilibrium), V checked by the boolean."""
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    keep = sphere.triangles_center[:, 2] < -0.2
    bowl = trimesh.Trimesh(sphere.vertices, sphere.faces[keep][:, ::-1])
    bowl.remove_unreferenced_vertices()
    collider = MeshCollider(bowl.vertices, bowl.faces)
    kappa = 5e6
    traj = simulate(small_ball, [collider], G, position=[0.0, 0.0, -0.75], duration=2.0,
                    contact=ContactParams(kappa, 60.0, friction=0.5))
    last = traj.phases[-1]
    assert isinstance(last, ContactPhase) and not last.ended
    end = last.end
    assert np.linalg.norm(end.v) < 1e-3
    assert np.abs(end.x[:2]).max() < 1e-6
    thick = sphere.copy()
    thick.apply_scale(1.5)                       # outside the bowl's surface = the shell's solid
    shell = trimesh.boolean.difference([thick, sphere], engine="manifold")
    volume = boolean_volume(small_ball, end, shell)
    print(f"resting V {volume:.4e} m^3, m g / kappa {9.81 / kappa:.4e}")
    assert volume * kappa == pytest.approx(9.81 * small_ball.mass, rel=2e-3)


def test_forces_of_a_plane_and_a_wall_mesh_add_up_in_a_corner(small_ball):
    """Gravity pulls into the corner of a plane floor and a wall mesh: at rest each collider
    carries its own component of m g (kappa V_floor = m g_z, kappa V_wall = m g_x)."""
    wall = trimesh.creation.box(extents=[1.0, 2.0, 2.0])
    wall.apply_translation([-0.5, 0.0, 1.0])                      # solid x < 0
    g = np.array([-4.0, 0.0, -9.0])
    kappa = 5e6
    traj = simulate(small_ball, [PlaneCollider(), MeshCollider(wall.vertices, wall.faces)], g,
                    position=[0.15, 0.0, 0.2], duration=2.0,
                    contact=ContactParams(kappa, 20.0, friction=0.0))
    end = traj.phases[-1].end
    assert np.linalg.norm(end.v) < 1e-3
    floor = trimesh.creation.box(extents=[4.0, 4.0, 1.0])
    floor.apply_translation([0.0, 0.0, -0.5])
    v_floor, v_wall = boolean_volume(small_ball, end, floor), boolean_volume(small_ball, end, wall)
    print(f"kappa V floor {kappa * v_floor:.4f} N, wall {kappa * v_wall:.4f} N")
    assert kappa * v_floor == pytest.approx(9.0, rel=2e-3)
    assert kappa * v_wall == pytest.approx(4.0, rel=2e-3)


# ------------------------------------------------------------------ exact separation
def test_segment_distance_matches_a_dense_sampling():
    """The edge-edge kernel of the exact separation against brute force over sampled points
    (never below it; within the sampling's resolution of it), parallel pairs included."""
    rng = np.random.default_rng(3)
    p0, p1, q0, q1 = (rng.normal(size=(12, 3)) for _ in range(4))
    q1[:4] = q0[:4] + 0.7 * (p1[:4] - p0[:4])
    got = segment_distance(p0, p1, q0, q1)
    s = np.linspace(0.0, 1.0, 301)[:, None]
    for i in range(12):
        a = p0[i] + s * (p1[i] - p0[i])
        for j in range(12):
            b = q0[j] + s * (q1[j] - q0[j])
            ref = np.sqrt(((a[:, None] - b[None]) ** 2).sum(axis=2)).min()
            assert ref - 3e-2 < got[i, j] <= ref + 1e-12


def test_flight_search_meets_a_mesh_exactly_when_it_touches(small_ball):
    """Dropped onto a mesh floor, the contact starts at the closed-form time at which the
    lowest vertex reaches it (the search steps by the exact surface gap, never over it)."""
    x0 = np.array([0.0, 0.0, 0.8])
    traj = simulate(small_ball, [quad([0, 0, 0], [0, 0, 1])], G, position=x0,
                    contact=ContactParams(5e6, 40.0), duration=0.5)
    low = -small_ball.local_vertices[:, 2].min()
    assert traj.contacts[0].start_time == pytest.approx(np.sqrt(2 * (0.8 - low) / 9.81), abs=1e-6)
    phase = traj.phases[1]
    assert traj.model.contact_normal(phase.x[0], phase.q[0]) == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)


# ------------------------------------------------------------------ scene + CLI
def test_scene_reads_mesh_colliders_and_names_bad_fields(tmp_path):
    """{"type": "mesh", "mesh": PATH} (relative to the scene) and {"vertices", "faces"};
    bad input raises SceneError naming the field."""
    trimesh.creation.box(extents=[1, 1, 1]).export(tmp_path / "cube.stl")
    base = {"version": 1, "body": {"mesh": {"primitive": "icosphere", "radius": 0.1}, "mass": 1.0},
            "initial": {"position": [0, 0, 1.0]}}
    ok = dict(base, colliders=[{"type": "mesh", "mesh": "cube.stl"},
                               {"type": "mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
                                "faces": [[0, 1, 2]]}, {"type": "plane"}])
    scene = parse_scene(json.loads(json.dumps(ok)), str(tmp_path))
    assert [type(c).__name__ for c in scene.colliders] == ["MeshCollider", "MeshCollider", "PlaneCollider"]
    assert len(scene.colliders[0].faces) == 12
    bad = [({"type": "mesh", "mesh": "missing.obj"}, "colliders[0].mesh"),
           ({"type": "mesh", "mesh": 3}, "colliders[0].mesh"),
           ({"type": "mesh", "vertices": [[0, 0, 0], [1, 0, 0]], "faces": [[0, 1, 2]]}, "colliders[0].vertices"),
           ({"type": "mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "faces": [[0, 1, 7]]}, "colliders[0]"),
           ({"type": "mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}, "colliders[0].faces"),
           ({"type": "mesh", "mesh": "cube.stl", "scale": 2}, "colliders[0].scale"),
           ({"type": "cone"}, "colliders[0].type")]
    for collider, field in bad:
        with pytest.raises(SceneError) as err:
            parse_scene(dict(base, colliders=[collider]), str(tmp_path))
        assert err.value.field == field, (collider, str(err.value))


def test_cli_simulates_on_a_mesh_collider_file(tmp_path):
    """python -m elastic_anim simulate with an OBJ floor written by trimesh: the ball lands
    where ballistic flight says (the floor's top at z = 0)."""
    floor = trimesh.creation.box(extents=[4.0, 4.0, 0.2])
    floor.apply_translation([0.0, 0.0, -0.1])
    floor.export(tmp_path / "floor.obj")
    scene = {"version": 1, "body": {"mesh": {"primitive": "icosphere", "radius": 0.1,
                                             "subdivisions": 2}, "mass": 1.0},
             "colliders": [{"type": "mesh", "mesh": "floor.obj"}],
             "initial": {"position": [0.0, 0.0, 0.6], "velocity": [0.5, 0.0, 0.0]},
             "contact": {"kappa": 5e6, "damping": 2.0}, "time": {"duration": 0.6}}
    (tmp_path / "scene.json").write_text(json.dumps(scene))
    out = tmp_path / "out.json"
    run = subprocess.run([sys.executable, "-m", "elastic_anim", "simulate", str(tmp_path / "scene.json"),
                          "-o", str(out), "-q"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    result = json.loads(out.read_text())
    first = result["contacts"][0]
    low = -icosphere(0.1, 2)[0][:, 2].min()
    t = np.sqrt(2.0 * (0.6 - low) / 9.81)
    assert first["start_time"] == pytest.approx(t, abs=1e-6)
    assert first["start_position"][0] == pytest.approx(0.5 * t, abs=1e-6)


def test_lockstep_members_on_a_mesh_give_the_derivatives_of_the_contact():
    """contact_batch against a ramp mesh (the refit's derivatives): the members' differences
    (kappa, R, mu perturbed) agree with central differences of whole contacts, as on a
    plane; each member's end is placed by the mesh clip's separation rate."""
    from elastic_anim.dynamics import BounceModel

    body = box_body()
    n = np.array([np.sin(0.2), 0.0, np.cos(0.2)])
    model = BounceModel(body, [quad([0, 0, 0], n, half=20.0)], G, rtol=1e-9)
    q0 = rot.from_rotation_vector(np.array([0.3, 0.5, 0.2]))
    low = float((body.local_vertices @ rot.to_matrix(q0).T @ n).min())
    s = State(0.0, -low * n, np.array([1.5, 0, -2.5]), q0, np.array([0.0, 1.0, 0.0]))
    lockstep, central = lockstep_and_central(model, s)
    scale = np.abs(central).max(axis=0)
    print("largest lockstep error / scale", float((np.abs(lockstep - central) / (scale + 1e-300)).max()))
    assert np.all(np.abs(lockstep - central) <= 0.02 * scale + 2e-4)


def test_refit_reaches_markers_on_a_ramp_mesh():
    """The refit on a mesh collider: markers of a run with other per-bounce constants down a
    ramp mesh are reached, and the first bounce's stiffness is found again."""
    from elastic_anim.dynamics import BounceModel, initial_state, run
    from elastic_anim.refit import RefitOptions, refit

    n = np.array([np.sin(0.15), 0.0, np.cos(0.15)])
    v, f = icosphere(0.2, 2)
    model = BounceModel(ElasticBody(v, f, mass=1.0), [quad([0, 0, 0], n, half=20.0)], G)
    start = initial_state([0, 0, 0.8], [0.5, 0, 0], [1, 0, 0, 0], [0, 0, 0])
    base, duration = ContactParams(2.5e5, 0.5), 2.4
    original = run(model, start, base, [], duration)
    assert len(original.contacts) >= 3
    truth = [ContactParams(2.5e5 * k, r) for k, r in ((1.5, 0.3), (0.8, 0.9), (1.2, 0.4))]
    other = run(model, start, base, truth, duration)
    targets = {}
    for c in other.contacts[:len(original.contacts)]:
        targets[("start", c.index)] = c.start_position
        if c.end_time is not None:
            targets[("end", c.index)] = c.end_position
    # tolerance 2e-4 of a bounce: tight enough to pin kappa, not only the markers
    res = refit(model, start, base, [], duration, original, targets,
                RefitOptions(mode="sequential", tolerance=2e-4))
    worst = max(r["error"] for r in res.residuals) / res.bounce_length
    print(f"refit on a ramp mesh: worst marker {worst:.1e} bounce lengths, kappa_0 {res.segments[0].kappa:.4g}")
    assert worst < 2e-4, res.messages
    assert res.segments[0].kappa == pytest.approx(truth[0].kappa, rel=0.02)
