import numpy as np
import pytest

from elastic_anim import rotation as rot
from elastic_anim.bem import Squash, check_material
from elastic_anim.dynamics import ContactParams, PlaneCollider, simulate
from elastic_anim.errors import ParameterError
from elastic_anim.mesh import ElasticBody, icosphere, mass_properties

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
        assert world(ball, traj, times[i], d)[:, 2].min() >= -1e-9 * ball.bounding_radius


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
        assert vol == pytest.approx(ball.volume, rel=5e-3)      # measured 3.5e-3
    d = disp[deepest]
    w = world(ball, traj, times[idx[deepest]], d)
    flat = w[:, 2] < 1e-9
    assert flat.sum() >= 50                          # a flat contact patch (measured 96)
    rest_r = np.linalg.norm(ball.local_vertices[:, :2], axis=1).max()
    new_r = np.linalg.norm((ball.local_vertices + d)[:, :2], axis=1).max()
    assert new_r > rest_r * 1.015                    # bulges sideways (measured 2.4 %)


def test_rigid_motion_is_not_in_the_squash(bounce):
    ball, traj, sq, times, idx, disp = bounce
    for d in disp:
        # inertia relief: the squash moves the centre of the vertices far less than it deforms
        assert np.linalg.norm(d.mean(axis=0)) < 0.02 * np.abs(d).max()   # measured 0.005


def test_material_errors_are_typed():
    with pytest.raises(ParameterError):
        check_material(-1.0, 0.3)
    with pytest.raises(ParameterError):
        check_material(1e5, 0.5)


def test_float32_frames_match_and_out_argument(bounce):
    ball, traj, sq, times, idx, disp = bounce
    idx32, disp32 = sq.frames(traj, times, dtype=np.float32)
    assert disp32.dtype == np.float32 and np.array_equal(idx32, idx)
    assert np.array_equal(disp32, disp.astype(np.float32))
    p, q, _ = traj.sample(times[idx[:1]])
    out = np.full((len(ball.vertices), 3), np.nan)
    assert sq.displacement(p[0], q[0], out=out) is out
    assert np.array_equal(out, disp[0])
