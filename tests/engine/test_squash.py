import numpy as np
import pytest

from elastic_anim import rotation as rot
from elastic_anim.contact import PlaneCollider
from elastic_anim.dynamics import ContactParams
from elastic_anim.errors import ParameterError
from elastic_anim.mesh import ElasticBody, icosphere, mass_properties
from elastic_anim.simulate import simulate
from elastic_anim.squash import Squash, check_material

FLOOR = PlaneCollider()


@pytest.fixture(scope="module")
def bounce():
    v, f = icosphere(0.5, 4)                      # 2562 render vertices, proxy of ~400 nodes
    ball = ElasticBody(v, f, mass=1.0)
    traj = simulate(ball, [FLOOR], position=[0, 0, 1.2], velocity=[1.0, 0, 0],
                    contact=ContactParams(2.5e4, 0.5), duration=1.5)
    sq = Squash(ball, [FLOOR], poisson_ratio=0.49, node_budget=400)
    times = np.arange(int(1.5 * 48) + 1) / 48
    idx, disp = sq.frames(traj, times)
    return ball, traj, sq, times, idx, disp


def world(ball, traj, t, d):
    p, q, _ = traj.sample([t])
    return (ball.local_vertices + d) @ rot.to_matrix(q[0]).T + p[0]


def test_proxy_is_within_budget_and_contact_frames_found(bounce):
    ball, traj, sq, times, idx, disp = bounce
    assert 200 <= sq.proxy_nodes <= 400
    _, _, contact = traj.sample(times)
    assert set(idx) == set(np.flatnonzero(contact)) and len(idx) >= 3
    assert disp.shape == (len(idx), len(ball.vertices), 3)


def test_no_vertex_below_the_floor(bounce):
    ball, traj, sq, times, idx, disp = bounce
    for i, d in zip(idx, disp):
        assert world(ball, traj, times[i], d)[:, 2].min() >= -1e-4 * ball.bounding_radius


def test_frames_out_of_contact_are_the_rest_shape(bounce):
    ball, traj, sq, times, idx, disp = bounce
    p, q, contact = traj.sample(times)
    for i in np.flatnonzero(~contact):
        assert sq.displacement(p[i], q[i]) is None


def test_volume_kept_and_squash_visible_near_incompressible(bounce):
    ball, traj, sq, times, idx, disp = bounce
    deepest = int(np.argmax(np.abs(disp).max(axis=(1, 2))))
    for d in disp:
        vol = mass_properties(ball.local_vertices + d, ball.faces)[0]
        assert vol == pytest.approx(ball.volume, rel=1e-2)
    d = disp[deepest]
    w = world(ball, traj, times[idx[deepest]], d)
    flat = w[:, 2] < 1e-9
    assert flat.sum() >= 10                          # a flat contact patch on the floor
    rest_r = np.linalg.norm(ball.local_vertices[:, :2], axis=1).max()
    new_r = np.linalg.norm((ball.local_vertices + d)[:, :2], axis=1).max()
    assert new_r > rest_r * 1.005                    # bulges sideways


def test_rigid_motion_is_not_in_the_squash(bounce):
    ball, traj, sq, times, idx, disp = bounce
    for d in disp:
        # inertia relief: the squash moves the centre of the vertices far less than it deforms
        assert np.linalg.norm(d.mean(axis=0)) < 0.2 * np.abs(d).max()


def test_material_errors_are_typed():
    with pytest.raises(ParameterError):
        check_material(-1.0, 0.3)
    with pytest.raises(ParameterError):
        check_material(1e5, 0.5)
