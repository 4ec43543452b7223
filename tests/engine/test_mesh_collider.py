"""Mesh colliders: volume, centroid and normal of the rest body inside any static mesh.

The reference is an independent exact boolean (manifold3d, float64 vertices), never our
own clipping; the plane-like quad is checked
against ``ClippingMesh.clip`` on a ``PlaneCollider`` (a different formula)."""

import manifold3d  # the independent reference (requirements-dev.txt): missing fails, never skips
import numpy as np
import pytest
import trimesh

from elastic_anim import rotation as rot
from elastic_anim.dynamics import ClippingMesh, PlaneCollider
from elastic_anim.dynamics.mesh_collider import MeshCollider
from elastic_anim.errors import MeshError, ParameterError
from elastic_anim.mesh import ElasticBody, icosphere

RADIUS = 0.1
#: Agreement with the boolean: relative volume, centroid as a fraction of the radius.
VOLUME_RTOL = 1e-11
CENTROID_TOL = 1e-11


def body_mesh(kind="ball", sub=3):
    if kind == "ball":
        v, f = icosphere(RADIUS, sub)
    else:
        box = trimesh.creation.box(extents=[0.16, 0.12, 0.1])
        v, f = box.vertices, box.faces
    return ElasticBody(v, f, mass=1.0)


def clipping(body):
    return ClippingMesh(body.local_vertices, body.faces)


def union(*meshes):
    return trimesh.boolean.union(list(meshes), engine="manifold")


def box(extents, centre):
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def posed(body, rotation, position):
    return trimesh.Trimesh(body.local_vertices @ rotation.T + position, body.faces, process=False)


def as_manifold(mesh):
    return manifold3d.Manifold(
        manifold3d.Mesh64(
            vert_properties=np.asarray(mesh.vertices, dtype=np.float64),
            tri_verts=np.asarray(mesh.faces, dtype=np.uint32),
        )
    )


def from_manifold(solid):
    out = solid.to_mesh64()
    return trimesh.Trimesh(
        np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=False
    )


def reference(body, rotation, position, solid):
    """Volume and centroid of body-at-pose & solid by manifold3d's float64 boolean."""
    result = from_manifold(as_manifold(posed(body, rotation, position)) ^ as_manifold(solid))
    if len(result.faces) == 0:
        return 0.0, None
    return float(result.volume), np.asarray(result.center_mass)


def compare(body, collider, solid, rotation, position, min_fraction=1e-4):
    """Our (volume, centroid, normal) and the boolean's; asserts they agree."""
    clip = collider.local(clipping(body), rotation, position, 0.0)
    vol, cen, normal = clip.clip(rotation, position)
    ref_v, ref_c = reference(body, rotation, position, solid)
    assert ref_v > min_fraction * body.volume, "the case must really penetrate"
    assert ref_v < 0.9 * body.volume
    assert vol == pytest.approx(ref_v, rel=VOLUME_RTOL)
    assert np.abs(cen - ref_c).max() < CENTROID_TOL * RADIUS
    assert np.linalg.norm(normal) == pytest.approx(1.0)
    return vol, cen, normal


def random_rotation(rng):
    return rot.to_matrix(rot.normalize(rng.normal(size=4)))


def staircase(steps=4, depth=0.3, rise=0.15, width=1.0):
    return union(
        *[
            box(
                [depth * (steps - k), width, rise * (k + 1)],
                [depth * k + depth * (steps - k) / 2, 0.0, rise * (k + 1) / 2],
            )
            for k in range(steps)
        ]
    )


# ---------------------------------------------------------------- the plane as a mesh
@pytest.mark.parametrize("kind", ["ball", "box"])
def test_plane_like_quad_matches_the_plane_collider(kind):
    body = body_mesh(kind, 4)
    mesh = clipping(body)
    quad = MeshCollider(
        [[-50, -50, 0.0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]], [[0, 1, 2], [0, 2, 3]]
    )
    rng = np.random.default_rng(1)
    for _ in range(6):
        r = random_rotation(rng)
        x = np.array(
            [rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.2, 0.9) * mesh.bounding_radius]
        )
        p = mesh.clip(r, x, PlaneCollider())
        vol, cen, normal = quad.local(mesh, r, x, 0.0).clip(r, x)
        assert p.volume > 0
        assert vol == pytest.approx(p.volume, rel=1e-12)
        assert np.abs(cen - p.centroid).max() <= 1e-12 * np.abs(p.centroid).max()
        assert np.allclose(normal, [0, 0, 1], atol=1e-14)


# ---------------------------------------------------------------- against the boolean
def test_ball_in_a_box_corner():
    corner = union(
        box([1, 1, 0.2], [0.5, 0.5, -0.1]),
        box([0.2, 1, 1], [-0.1, 0.5, 0.5]),
        box([1, 0.2, 1], [0.5, -0.1, 0.5]),
    )
    collider = MeshCollider(corner.vertices, corner.faces)
    body = body_mesh()
    for x in ([0.09, 0.09, 0.09], [0.07, 0.095, 0.085], [0.3, 0.06, 0.09]):
        _, _, normal = compare(body, collider, corner, np.eye(3), np.array(x))
        assert (normal > -1e-12).all()
    _, _, normal = compare(body, collider, corner, np.eye(3), np.array([0.09, 0.09, 0.09]))
    assert np.allclose(normal, np.ones(3) / np.sqrt(3), atol=1e-3)


def test_ball_on_a_staircase_edge():
    stairs = staircase()
    collider = MeshCollider(stairs.vertices, stairs.faces)
    body = body_mesh()
    rng = np.random.default_rng(2)
    for x in (
        [0.3 - 0.05, 0.1, 0.15 + 0.06],
        [0.3 - 0.02, -0.2, 0.15 + 0.09],
        [0.6 + 0.03, 0.0, 0.3 + 0.07],
    ):
        compare(body, collider, stairs, random_rotation(rng), np.array(x))


def test_ball_in_a_bowl():
    outer = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    inner = trimesh.creation.icosphere(subdivisions=4, radius=0.9)
    bowl = trimesh.boolean.difference(
        [outer, inner, box([3, 3, 3], [0, 0, 1.5])], engine="manifold"
    )
    collider = MeshCollider(bowl.vertices, bowl.faces)
    body = body_mesh()
    compare(body, collider, bowl, np.eye(3), np.array([0.0, 0.0, -0.9 + 0.08]))
    _, _, normal = compare(
        body, collider, bowl, np.eye(3), np.array([0.55, 0.0, -0.9 * 0.8 + 0.05])
    )
    assert normal[2] > 0 and normal[0] < 0  # towards the bowl's centre


def test_ball_in_an_open_bowl_surface():
    """The inner half of a sphere as a one-sided surface (normals towards the centre)."""
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.9)
    lower = sphere.faces[(sphere.vertices[sphere.faces][:, :, 2] <= 1e-9).all(axis=1)]
    collider = MeshCollider(sphere.vertices, lower[:, ::-1])
    assert not collider.sheets[0].closed and np.allclose(collider.sheets[0].frames[0].d, [0, 0, 1])
    # near the bottom the solid behind the surface is a block minus the sphere
    solid = from_manifold(as_manifold(box([1.6, 1.6, 2.0], [0, 0, -1.0])) - as_manifold(sphere))
    body = body_mesh()
    rng = np.random.default_rng(8)
    for x in ([0.0, 0.0, -0.9 + 0.09], [0.3, -0.1, -np.sqrt(0.84**2 - 0.1)]):
        _, _, normal = compare(body, collider, solid, random_rotation(rng), np.array(x))
        assert normal[2] > 0.5


def test_both_orientations_of_a_closed_sheet_agree():
    """A closed solid may be seen along +d or -d (the clip picks the shorter column)."""
    from elastic_anim.dynamics.mesh_clip import LocalSheet

    stairs = staircase()
    collider = MeshCollider(stairs.vertices, stairs.faces)
    sheet = collider.sheets[0]
    mesh = clipping(body_mesh())
    rng = np.random.default_rng(9)
    r, x = random_rotation(rng), np.array([0.6 + 0.02, 0.1, 0.3 + 0.08])
    world = (mesh.local_vertices @ r.T + x)[None]
    every = np.arange(len(sheet.faces))
    up = LocalSheet(sheet.frames[0], every, np.zeros(3)).integrate(world, mesh.faces)[0]
    down = LocalSheet(sheet.frames[1], every, np.zeros(3)).integrate(world, mesh.faces)[0]
    assert up[0] > 0 and np.allclose(up, down, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("x", [0.03, 0.06, 0.105])
def test_ball_against_a_thin_wall(x):
    wall = box([0.02, 2.0, 1.0], [0.0, 0.0, 0.5])
    collider = MeshCollider(wall.vertices, wall.faces)
    body = body_mesh()
    _, _, normal = compare(body, collider, wall, np.eye(3), np.array([-x, 0.0, 0.4]))
    if x > 0.02:
        assert np.allclose(normal, [-1, 0, 0], atol=1e-9)
    # the wall's top edge cutting the ball's side
    compare(
        body,
        collider,
        wall,
        random_rotation(np.random.default_rng(3)),
        np.array([-0.05, 0.0, 1.05]),
    )


def test_ramp_is_one_sided():
    angle = 0.4
    up, along = (
        np.array([-np.sin(angle), 0, np.cos(angle)]),
        np.array([np.cos(angle), 0, np.sin(angle)]),
    )
    side = np.array([0.0, 1.0, 0.0])
    quad = np.array([-along - side, along - side, along + side, -along + side])
    collider = MeshCollider(quad, [[0, 1, 2], [0, 2, 3]])
    assert not collider.sheets[0].closed
    # the same ramp as a solid for the boolean: the quad extruded far behind itself
    prism = trimesh.convex.convex_hull(np.vstack([quad, quad - 2.0 * up]))
    body = body_mesh("box")
    rng = np.random.default_rng(4)
    for depth in (0.02, 0.05):
        r = random_rotation(rng)
        x = 0.3 * along + (body.bounding_radius - depth) * up
        _, _, normal = compare(body, collider, prism, r, x)
        assert np.allclose(normal, up, atol=1e-12)


def test_multi_part_table_and_open_floor():
    table = union(box([1.0, 1.0, 0.04], [0, 0, 0.74]), box([0.05, 0.05, 0.72], [0.4, 0.4, 0.36]))
    floor = np.array([[-3, -3, 0.0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]])
    vertices = np.vstack([table.vertices, floor])
    faces = np.vstack([table.faces, len(table.vertices) + np.array([[0, 1, 2], [0, 2, 3]])])
    collider = MeshCollider(vertices, faces)
    assert sorted(s.closed for s in collider.sheets) == [False, True]
    solid = union(table, box([6, 6, 2], [0, 0, -1]))
    body = body_mesh()
    rng = np.random.default_rng(5)
    compare(
        body, collider, solid, random_rotation(rng), np.array([0.3, 0.0, 0.76 + 0.07])
    )  # on the top
    compare(body, collider, solid, random_rotation(rng), np.array([0.0, 0.2, 0.65]))  # under it
    compare(
        body, collider, solid, random_rotation(rng), np.array([0.4 - 0.1, 0.4, 0.09])
    )  # leg + floor


def test_random_poses_of_a_box_on_the_stairs():
    stairs = staircase()
    collider = MeshCollider(stairs.vertices, stairs.faces)
    body = body_mesh("box")
    mesh = clipping(body)
    rng = np.random.default_rng(6)
    done = 0
    while done < 12:
        r = random_rotation(rng)
        k = rng.integers(0, 3)
        x = np.array(
            [
                0.3 * (k + 1) + rng.uniform(-0.1, 0.1),
                rng.uniform(-0.3, 0.3),
                0.15 * (k + 1) + rng.uniform(-0.02, 0.08),
            ]
        )
        ref_v, ref_c = reference(body, r, x, stairs)
        vol, cen, _ = collider.local(mesh, r, x, 0.0).clip(r, x)
        if ref_v < 1e-4 * body.volume:
            assert vol < 1e-4 * body.volume * 1.01
            continue
        assert vol == pytest.approx(ref_v, rel=VOLUME_RTOL)
        assert np.abs(cen - ref_c).max() < CENTROID_TOL * RADIUS
        done += 1


def test_the_comparison_can_fail():
    """A pose off by 1e-8 of the radius already breaks the tolerances: the test has teeth."""
    wall = box([0.02, 2.0, 1.0], [0.0, 0.0, 0.5])
    collider = MeshCollider(wall.vertices, wall.faces)
    body = body_mesh()
    x = np.array([-0.05, 0.0, 0.4])
    vol, cen, _ = collider.local(clipping(body), np.eye(3), x, 0.0).clip(np.eye(3), x)
    ref_v, ref_c = reference(body, np.eye(3), x + [1e-9, 0, 0], wall)
    assert abs(vol - ref_v) > VOLUME_RTOL * ref_v


def test_batch_equals_single_poses_and_normal_is_minus_volume_gradient():
    stairs = staircase()
    collider = MeshCollider(stairs.vertices, stairs.faces)
    mesh = clipping(body_mesh())
    rng = np.random.default_rng(7)
    rs = np.array([random_rotation(rng) for _ in range(5)])
    xs = np.array([0.3, 0.0, 0.21]) + rng.uniform(-0.02, 0.02, size=(5, 3))
    clip = collider.local(mesh, rs[0], xs[0], 0.0)
    vols, cens, normals = clip.clip_batch(rs, xs)
    for b in range(5):
        v, c, n = collider.local(mesh, rs[b], xs[b], 0.0).clip(rs[b], xs[b])
        assert vols[b] == pytest.approx(v, rel=1e-12)
        assert np.allclose(cens[b], c, atol=1e-14) and np.allclose(normals[b], n, atol=1e-12)
        # N = -dV/dX (area vector of the collider surface inside the body), by central differences
        eps = 1e-6
        grad = np.array(
            [
                (clip.clip(rs[b], xs[b] + e)[0] - clip.clip(rs[b], xs[b] - e)[0]) / (2 * eps)
                for e in np.eye(3) * eps
            ]
        )
        assert np.allclose(-grad / np.linalg.norm(grad), n, atol=1e-5)


# ---------------------------------------------------------------- separation and clearance
def test_lowest_height_signs_and_a_sharp_edge_into_a_face():
    """A long ridge edge pressed into the middle of a big body face: no vertex of either mesh
    is inside the other, yet they penetrate; the separation must say so."""
    cube = trimesh.creation.box(extents=[0.4, 0.4, 0.4])
    body = ElasticBody(cube.vertices, cube.faces, mass=1.0)
    mesh = clipping(body)
    ridge = trimesh.convex.convex_hull(
        np.array(
            [
                [-0.05, -0.5, 0.0],
                [0.05, -0.5, 0.0],
                [0.0, -0.5, 0.1],
                [-0.05, 0.5, 0.0],
                [0.05, 0.5, 0.0],
                [0.0, 0.5, 0.1],
            ]
        )
    )
    collider = MeshCollider(ridge.vertices, ridge.faces)
    r = np.eye(3)
    above = np.array([0.0, 0.0, 0.3 + 1e-3])
    into = np.array([0.0, 0.0, 0.3 - 1e-3])
    gap = collider.local(mesh, r, above, 0.0).lowest_height(r, above)
    assert 0.0 <= gap <= 1e-3
    assert not ridge.contains(body.local_vertices + into).any()
    assert not posed(body, r, into).contains(ridge.vertices).any()
    depth = collider.local(mesh, r, into, 0.0).lowest_height(r, into)
    assert -1e-3 <= depth < 0.0
    far = np.array([0.0, 0.0, 0.6])
    assert collider.local(mesh, r, far, 0.0).lowest_height(r, far) == pytest.approx(
        0.6 - 0.1 - body.bounding_radius, rel=1e-12
    )


def test_height_rate_is_the_rate_of_the_separation():
    stairs = staircase()
    collider = MeshCollider(stairs.vertices, stairs.faces)
    mesh = clipping(body_mesh())
    rng = np.random.default_rng(10)
    r, x = random_rotation(rng), np.array([0.62, 0.0, 0.3 + 0.09])
    v, w = np.array([0.4, 0.1, 1.5]), np.array([2.0, -1.0, 0.5])
    clip = collider.local(mesh, r, x, 0.0)
    rate = clip.height_rate(r, x, v, w)
    dt = 1e-5
    turn = rot.to_matrix(rot.from_rotation_vector(dt * w))
    later = clip.lowest_height(turn @ r, x + dt * v)
    assert clip.lowest_height(r, x) < 0 and rate > 0
    assert (later - clip.lowest_height(r, x)) / dt == pytest.approx(rate, rel=1e-3)


def test_clearance_is_a_lower_bound_and_stops_a_fast_ball_before_a_thin_wall():
    wall = box([0.02, 2.0, 1.0], [0.0, 0.0, 0.5])
    collider = MeshCollider(wall.vertices, wall.faces)
    radius = RADIUS
    x, v = np.array([-2.0, 0.1, 0.5]), np.array([30.0, 0.0, 0.0])
    t, steps = 0.0, 0
    while True:
        g = collider.clearance(x + v * t, radius)
        if g <= 1e-9:
            break
        t += g / np.linalg.norm(v)
        steps += 1
        assert steps < 200
    hit = (x + v * t)[0]
    assert -0.01 - radius - 1e-6 <= hit < -0.01 - radius + 1e-6
    assert collider.clearance(np.array([0.0, 0.0, 0.5]), radius) < 0  # inside
    assert collider.clearance(np.array([0.0, 0.0, 1.5]), radius) == pytest.approx(0.5 - radius)


# ---------------------------------------------------------------- input checks
@pytest.mark.parametrize(
    "vertices, faces, error, problem",
    [
        ([[0, 0, 0], [1, 0, 0]], [[0, 1, 0]], ParameterError, None),
        ([[0, 0, 0], [1, 0, 0], [0, 1, np.nan]], [[0, 1, 2]], MeshError, "non_finite"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]], MeshError, "bad_indices"),
        ([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], MeshError, "degenerate_faces"),
        (
            [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]],
            [[0, 1, 2], [1, 3, 2], [0, 1, 2]],
            MeshError,
            None,
        ),
        (
            [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]],
            [[0, 1, 2], [1, 2, 3]],
            MeshError,
            "inconsistent_winding",
        ),
        (
            [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 1e-3]],
            [[0, 1, 2], [1, 0, 3]],
            MeshError,
            "open",
        ),
    ],
)
def test_bad_meshes_are_refused(vertices, faces, error, problem):
    with pytest.raises(error) as err:
        MeshCollider(vertices, faces)
    if problem:
        assert err.value.problem == problem
    assert str(err.value)


def test_an_inside_out_solid_is_refused():
    m = trimesh.creation.box()
    with pytest.raises(MeshError, match="flip its normals"):
        MeshCollider(m.vertices, m.faces[:, ::-1])
