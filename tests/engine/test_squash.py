import numpy as np
import pytest

from elastic_anim import rotation as rot
from elastic_anim.bem import Squash, check_material
from elastic_anim.bem.collider_planes import TriangleSurface
from elastic_anim.dynamics import ContactParams, PlaneCollider, simulate
from elastic_anim.dynamics.mesh_collider import MeshCollider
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


#: The squash of a nearly incompressible body keeps the volume (the proxy's exactly; the render
#: mesh follows by interpolation).
VOLUME_TOLERANCE = 5e-4                 # measured 2.7e-4 (3.5e-3 before the correction)


def test_volume_kept_and_squash_visible_near_incompressible(bounce):
    ball, traj, sq, times, idx, disp = bounce
    deepest = int(np.argmax(np.abs(disp).max(axis=(1, 2))))
    errors = [mass_properties(ball.local_vertices + d, ball.faces)[0] / ball.volume - 1.0 for d in disp]
    print(f"render-mesh volume error at nu = 0.49: at most {np.abs(errors).max():.2e}")
    assert np.abs(errors).max() < VOLUME_TOLERANCE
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


def test_compiled_spread_equals_the_numpy_path(bounce, monkeypatch):
    """The compiled heights, interpolation, clamp and transform (``spread_kernel``) against
    the numpy calls they replace, in a corner of two planes (a vertex clamped onto both) and
    mapped by a transform into float32 as a bake does."""
    from elastic_anim.bem import spread_kernel
    if not spread_kernel.ENABLED:
        pytest.skip("numba is off: only the numpy path exists")
    ball, traj, sq, times, idx, disp = bounce
    wall = PlaneCollider(point=(0.0, 0.0, 0.0), normal=(-0.6, 0.0, 0.8))
    corner = Squash(ball, [FLOOR, wall], poisson_ratio=0.3, node_budget=400,
                    proxy=(sq.proxy_local + ball.center_of_mass, sq.proxy_faces))
    transform = np.array([[0.9, 0.1, 0.0], [-0.1, 0.9, 0.2], [0.0, -0.2, 1.1]])
    q = rot.normalize(np.array([0.9, 0.2, -0.3, 0.1]))
    for lift in (0.45, 0.42):
        x = np.array([0.05, 0.0, lift])
        compiled = corner.displacement(x, q)
        mapped = corner.displacement(x, q, out=np.empty(compiled.shape, np.float32),
                                     transform=transform)
        with monkeypatch.context() as m:
            m.setattr(spread_kernel, "ENABLED", False)
            numpy_path = corner.displacement(x, q)
            numpy_mapped = corner.displacement(x, q, out=np.empty(compiled.shape, np.float32),
                                               transform=transform)
        scale = np.abs(numpy_path).max()
        assert scale > 1e-3                                  # a real squash, both planes
        assert np.abs(compiled - numpy_path).max() <= 1e-12 * scale
        assert np.abs(mapped - numpy_mapped).max() <= 1e-6 * scale


# ---- mesh colliders: each node against the tangent plane of the surface nearest to it ----

def _stairs():
    """Two steps (closed boxes, 0.4 m rises, treads at x < 1 and x > 1) as one mesh."""
    trimesh = pytest.importorskip("trimesh")
    low = trimesh.creation.box([2.0, 2.0, 0.4])
    low.apply_translation([0.0, 0.0, 0.2])
    high = trimesh.creation.box([1.0, 2.0, 0.4])
    high.apply_translation([1.5, 0.0, 0.6])
    both = trimesh.util.concatenate([low, high])
    return MeshCollider(both.vertices, both.faces)


QUAD = np.array([[0, 1, 2], [0, 2, 3]])


def _quad(corners):
    return MeshCollider(np.asarray(corners, dtype=np.float64), QUAD)


@pytest.fixture(scope="module")
def small_ball():
    v, f = icosphere(0.5, 3)                      # 642 render vertices
    return ElasticBody(v, f, mass=1.0)


def _inside_depth(collider, points):
    """Deepest point inside the collider, by the dynamics' own inside test and distance
    (height-field sheets and point-triangle distances: independent of the squash's)."""
    inside = [p for p in points if collider.contains(p)]
    return max((collider.distance(p) for p in inside), default=0.0), len(inside)


def test_a_flat_mesh_floor_squashes_like_the_plane(bounce):
    ball, traj, sq, times, idx, disp = bounce
    floor = _quad([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]])
    mesh_sq = Squash(ball, [floor], poisson_ratio=0.49, node_budget=400)
    idx_mesh, disp_mesh = mesh_sq.frames(traj, times)
    assert np.array_equal(idx_mesh, idx)
    assert np.abs(disp_mesh - disp).max() <= 1e-12 * ball.bounding_radius   # measured 2e-15


def test_a_ramp_mesh_squashes_like_its_tilted_plane(small_ball):
    slope = np.array([-np.sin(0.3), 0.0, np.cos(0.3)])              # the ramp's up normal
    along = np.array([np.cos(0.3), 0.0, np.sin(0.3)])
    corners = [c * 4 * along + s * np.array([0, 4.0, 0]) for c, s in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    pose = (0.5 - 0.03) * slope                                      # 3 cm into the ramp
    q = np.array([1.0, 0.0, 0.0, 0.0])
    ramp = Squash(small_ball, [_quad(corners)], poisson_ratio=0.45, node_budget=300)
    plane = Squash(small_ball, [PlaneCollider(point=[0, 0, 0], normal=slope)],
                   poisson_ratio=0.45, node_budget=300)
    x = pose
    d_ramp, d_plane = ramp.displacement(x, q), plane.displacement(x, q)
    assert np.abs(d_plane).max() > 0.02
    assert np.abs(d_ramp - d_plane).max() <= 1e-12                  # measured 6e-16


@pytest.mark.parametrize("x", [[0.0, 0.0, 0.87], [0.65, 0.0, 0.88], [0.55, 0.0, 0.9]])
def test_no_node_and_no_vertex_ends_inside_the_stairs(small_ball, x):
    stairs = _stairs()
    sq = Squash(small_ball, [stairs], poisson_ratio=0.45, node_budget=300)
    x = np.asarray(x)
    d = sq.displacement(x, np.array([1.0, 0.0, 0.0, 0.0]))
    assert d is not None and np.abs(d).max() > 0.01                   # it squashes
    rest_depth, rest_count = _inside_depth(stairs, small_ball.local_vertices + x)
    assert rest_count > 0 and rest_depth > 0.01
    size = sq.size
    node_depth, _ = _inside_depth(stairs, sq.squashed_nodes)
    assert node_depth <= 1e-6 * size
    vertex_depth, _ = _inside_depth(stairs, small_ball.local_vertices + d + x)
    assert vertex_depth <= 1e-4 * size                                # measured < 1e-16


def test_a_wall_mesh_and_the_floor_plane_together(small_ball):
    wall = _quad([[0.45, -2, -1], [0.45, 2, -1], [0.45, 2, 2], [0.45, -2, 2]][::-1])   # faces -x
    assert wall.contains(np.array([0.6, 0.0, 0.5])) and not wall.contains(np.array([0.3, 0, 0.5]))
    sq = Squash(small_ball, [FLOOR, wall], poisson_ratio=0.45, node_budget=300)
    x = np.array([0.0, 0.0, 0.48])
    d = sq.displacement(x, np.array([1.0, 0.0, 0.0, 0.0]))
    w = small_ball.local_vertices + d + x
    assert w[:, 2].min() >= -1e-9 * sq.size
    assert _inside_depth(wall, w)[0] <= 1e-4 * sq.size
    assert (sq.squashed_nodes[:, 2] >= -1e-9 * sq.size).all()
    assert w[:, 0].max() <= 0.45 + 1e-4 * sq.size


def test_a_mesh_out_of_reach_leaves_the_plane_squash_bit_identical(bounce):
    ball, traj, sq, times, idx, disp = bounce
    far = _quad([[50, -1, 0], [52, -1, 0], [52, 1, 0], [50, 1, 0]])
    both = Squash(ball, [FLOOR, far], poisson_ratio=0.49, node_budget=400)
    idx2, disp2 = both.frames(traj, times)
    assert np.array_equal(idx2, idx) and np.array_equal(disp2, disp)


def test_nearest_surface_against_the_dynamics_mesh_collider():
    stairs = _stairs()
    surface = TriangleSurface(stairs.vertices, stairs.faces)
    x = np.random.default_rng(3).uniform([-1.5, -1.5, -0.3], [2.5, 1.5, 1.3], (400, 3))
    found, closest, normal, signed = surface.nearest(x)
    assert found.all()
    assert np.allclose(np.abs(signed), [stairs.distance(p) for p in x], atol=1e-12)
    assert np.array_equal(signed < 0, [stairs.contains(p) for p in x])
    assert np.allclose(np.linalg.norm(normal, axis=1), 1.0)
    # the tangent plane passes through the closest point, the point at |signed| along -normal
    assert np.allclose(np.einsum("ij,ij->i", x - closest, normal), signed, atol=1e-12)
    near, _, _, far_signed = surface.nearest(x, reach=0.05)
    assert np.array_equal(near, np.abs(signed) <= 0.05) and np.isinf(far_signed[~near]).all()


def test_bad_mesh_colliders_and_node_planes_are_typed_errors(small_ball):
    with pytest.raises(ParameterError):
        TriangleSurface(np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(ParameterError):
        TriangleSurface(np.zeros((3, 3)), np.array([[0, 1, 2]]))        # no area
    with pytest.raises(ParameterError):
        TriangleSurface(np.full((3, 3), np.nan), np.array([[0, 1, 2]]))
    sq = Squash(small_ball, [FLOOR], poisson_ratio=0.45, node_budget=300)
    w = sq.proxy_local + [0, 0, 0.49]
    with pytest.raises(ParameterError):
        sq.deformer.deform(w, np.zeros((0, 3)), np.zeros((0, 3)),
                           node_planes=([len(w)], [[0, 0, 0]], [[0, 0, 1]]))
    with pytest.raises(ParameterError):
        sq.deformer.deform(w, np.zeros((0, 3)), np.zeros((0, 3)),
                           node_planes=([0], [[0, 0, 0]], [[0, 0, 0]]))
