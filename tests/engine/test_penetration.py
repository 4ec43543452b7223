import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull, Delaunay
from shapes import bumpy_blob

from elastic_anim import rotation as rot
from elastic_anim.dynamics import ClippingMesh, PlaneCollider
from elastic_anim.dynamics.clip_tree import slab_reach
from elastic_anim.mesh import ElasticBody, icosphere


def cap(r, d):
    return np.pi * d * d * (3 * r - d) / 3


def cap_centroid_depth(r, d):
    """Distance of the spherical cap's centroid below the sphere centre (closed form)."""
    return 3 * (2 * r - d) ** 2 / (4 * (3 * r - d))


@pytest.mark.parametrize("d", [0.05, 0.2, 0.5, 1.0, 1.7])
def test_spherical_cap_closed_form(d):
    errs = []
    for sub in (3, 4, 5):
        v, f = icosphere(1.0, sub)
        b = ElasticBody(v, f, mass=1.0)
        m = ClippingMesh(b.local_vertices, b.faces)
        p = m.clip(np.eye(3), np.array([0.0, 0.0, 1.0 - d]), PlaneCollider())
        errs.append(abs(p.volume - cap(1.0, d)) / cap(1.0, d))
        # centroid lies straight below the centre, at the cap's centroid depth
        assert abs(p.centroid[0]) < 1e-12 and abs(p.centroid[1]) < 1e-12
        depth = (1.0 - d) - p.centroid[2]
        assert depth == pytest.approx(cap_centroid_depth(1.0, d), rel=20 * errs[-1] + 1e-3)
    # error is the polyhedral discretisation error: it shrinks ~4x per subdivision
    assert errs[1] / errs[2] > 2.5 and errs[0] / errs[1] > 2.5
    assert errs[2] < 1e-2


def exact_convex_clip(points, plane_n, plane_p):
    """Volume and centroid of {convex hull of points} below the plane, via scipy's Qhull."""
    s = (points - plane_p) @ plane_n
    pts = [points[s <= 0]]
    hull = ConvexHull(points)
    for a, b in {tuple(sorted(e)) for simplex in hull.simplices for e in
                 [(simplex[0], simplex[1]), (simplex[1], simplex[2]), (simplex[0], simplex[2])]}:
        if (s[a] < 0) != (s[b] < 0):
            w = s[a] / (s[a] - s[b])
            pts.append((points[a] + w * (points[b] - points[a]))[None])
    # all pairs: for a box, hull edges include face diagonals, which is fine (still convex cut)
    cut = np.vstack(pts)
    if len(cut) < 4:
        return 0.0, None
    tri = Delaunay(cut)
    tets = cut[tri.simplices]
    vol = np.abs(np.linalg.det(tets[:, 1:] - tets[:, :1])) / 6
    return vol.sum(), (vol[:, None] * tets.mean(axis=1)).sum(0) / vol.sum()


def test_rotated_box_is_exact():
    m = trimesh.creation.box(extents=[2.0, 1.0, 3.0])
    b = ElasticBody(m.vertices, m.faces, mass=1.0)
    cm = ClippingMesh(b.local_vertices, b.faces)
    rng = np.random.default_rng(7)
    plane = PlaneCollider([0.1, -0.2, 0.05], [0.2, 0.1, 1.0])
    for _ in range(25):
        q = rot.normalize(rng.normal(size=4))
        x = plane.point + plane.normal * rng.uniform(-0.8, 1.5) + rng.normal(size=3) * [1, 1, 0]
        r = rot.to_matrix(q)
        p = cm.clip(r, x, plane)
        world = b.local_vertices @ r.T + x
        vol, cen = exact_convex_clip(world, plane.normal, plane.point)
        assert p.volume == pytest.approx(vol, rel=1e-10, abs=1e-12)
        if vol > 1e-9:
            np.testing.assert_allclose(p.centroid, cen, atol=1e-9)


def test_non_convex_two_boxes_and_limits():
    a = trimesh.creation.box(extents=[1, 1, 1])
    bx = trimesh.creation.box(extents=[1, 1, 2])
    bx.apply_translation([3, 0, 0.5])
    both = trimesh.util.concatenate([a, bx])
    b = ElasticBody(both.vertices, both.faces, mass=1.0)
    cm = ClippingMesh(b.local_vertices, b.faces)
    plane = PlaneCollider([0, 0, 0.2], [0, 0, 1])
    p = cm.clip(np.eye(3), b.center_of_mass, plane)
    # box a spans z -0.5..0.5 -> 0.7 below; box b spans z -0.5..1.5 -> 0.7 below
    assert p.volume == pytest.approx(1.4, rel=1e-12)
    np.testing.assert_allclose(p.centroid, [1.5, 0.0, -0.15], atol=1e-12)
    far = cm.clip(np.eye(3), b.center_of_mass + [0, 0, 10], plane)
    assert far.volume == 0.0
    sunk = cm.clip(np.eye(3), b.center_of_mass - [0, 0, 10], plane)
    assert sunk.volume == pytest.approx(b.volume, rel=1e-12)
    np.testing.assert_allclose(sunk.centroid, b.center_of_mass - [0, 0, 10], atol=1e-9)


def test_local_band_and_batch_clip_match_the_full_clip():
    v, f = icosphere(0.5, 3)
    b = ElasticBody(v, f, mass=1.0)
    cm = ClippingMesh(b.local_vertices, b.faces)
    plane = PlaneCollider([0.1, -0.2, 0.05], [0.2, 0.1, 1.0])
    rng = np.random.default_rng(11)
    q0 = rot.normalize(rng.normal(size=4))
    x0 = plane.point + plane.normal * 0.5
    band = cm.local(rot.to_matrix(q0), x0, plane, 0.02)
    poses = []
    # sink 0.1 m while turning: the band must rebuild and stay exact
    for k in range(40):
        q = rot.normalize(q0 + 0.004 * k * np.array([0.0, 1.0, 0.5, 0.0]))
        x = x0 - plane.normal * (0.0025 * k) + [0.001 * k, 0.0, 0.0]
        poses.append((rot.to_matrix(q), x))
        full = cm.clip(poses[-1][0], x, plane)
        near = band.clip(poses[-1][0], x)
        assert near.volume == pytest.approx(full.volume, rel=1e-12, abs=1e-18)
        if full.volume > 0:
            np.testing.assert_allclose(near.centroid, full.centroid, atol=1e-12)
        assert band.lowest_height(poses[-1][0], x) == pytest.approx(cm.lowest_height(poses[-1][0], x, plane), abs=1e-15)
    assert band.rebuilds > 1
    r = np.array([p[0] for p in poses[-6:]])
    xs = np.array([p[1] for p in poses[-6:]])
    vol, cen = band.clip_batch(r, xs)
    for i in range(6):
        full = cm.clip(r[i], xs[i], plane)
        assert vol[i] == pytest.approx(full.volume, rel=1e-12)
        np.testing.assert_allclose(cen[i], full.centroid, atol=1e-12)


@pytest.fixture
def tree_meshes(monkeypatch):
    """Meshes above 1000 faces clip through a ``FaceTree`` (the product's threshold is for
    much larger meshes, too slow to test here)."""
    from elastic_anim.dynamics import penetration

    monkeypatch.setattr(penetration, "TREE_FACES", 1000)


def direct_mesh(body):
    """The whole mesh's face-by-face clip (``FaceSet.sums``): the reference of the tree."""
    mesh = ClippingMesh(body.local_vertices, body.faces)
    mesh.tree = None            # built under ``tree_meshes``: clip face by face anyway
    return mesh


@pytest.fixture(scope="module")
def bumpy():
    """A 20480-face non-convex blob (icosphere, radial bumps and a dent)."""
    return bumpy_blob(5)


def rolling_poses(body, plane, count=60, seed=5):
    """Poses rolling and sinking into ``plane`` then rising: (R (3,3), x (3,)) each."""
    rng = np.random.default_rng(seed)
    q0 = rot.normalize(rng.normal(size=4))
    poses = []
    for k in range(count):
        r = rot.to_matrix(rot.normalize(q0 + 0.02 * k * np.array([0.0, 1.0, 0.3, 0.0])))
        lowest = float((body.local_vertices @ (plane.normal @ r)).min())
        # from 5 mm above to 0.1 m deep and back
        depth = -0.005 + 0.21 * min(k, count - k) / count
        poses.append((r, plane.point + plane.normal * (-lowest - depth)))
    return poses


def assert_same_clip(near, full):
    assert near.volume == pytest.approx(full.volume, rel=1e-12, abs=1e-18)
    if full.volume > 0:
        np.testing.assert_allclose(near.centroid, full.centroid, atol=1e-12)


def test_tree_matches_the_full_clip_while_rolling_and_sinking(bumpy, tree_meshes):
    cm = ClippingMesh(bumpy.local_vertices, bumpy.faces)
    full_mesh = direct_mesh(bumpy)
    assert cm.tree is not None
    plane = PlaneCollider([0.1, -0.2, 0.05], [0.2, 0.1, 1.0])
    poses = rolling_poses(bumpy, plane)
    clip = cm.local(*poses[0], plane, 0.02)
    assert type(clip).__name__ == "TreeClip"
    tree, deep, inside = cm.tree, 0, 0
    for r, x in poses:
        full = full_mesh.clip(r, x, plane)
        assert_same_clip(clip.clip(r, x), full)
        assert_same_clip(cm.clip(r, x, plane), full)
        inside += full.volume > 0
        # some poses take whole leaves from their sums (the tree's shortcut is used)
        h, nb = float((x - plane.point) @ plane.normal), plane.normal @ r
        reach = slab_reach(tree.leaf_normals @ nb, tree.leaf_thick, tree.leaf_radii)
        deep += bool((tree.leaf_centres @ nb + h < -reach).any())
        lowest = full_mesh.lowest_height(r, x, plane)
        assert clip.lowest_height(r, x) == pytest.approx(lowest, abs=1e-15)
        assert cm.lowest_height(r, x, plane) == pytest.approx(lowest, abs=1e-15)
    assert inside > 40 and deep > 10
    # batches of nearby poses (the refit's members), some outside the plane
    for start in (0, 20, 40):
        r = np.array([p[0] for p in poses[start:start + 6]])
        xs = np.array([p[1] for p in poses[start:start + 6]])
        vol, cen = clip.clip_batch(r, xs)
        for i in range(len(xs)):
            full = full_mesh.clip(r[i], xs[i], plane)
            assert vol[i] == pytest.approx(full.volume, rel=1e-12, abs=1e-18)
            if full.volume > 0:
                np.testing.assert_allclose(cen[i], full.centroid, atol=1e-12)
            else:        # nothing inside: the lowest vertex
                low = bumpy.local_vertices[np.argmin(bumpy.local_vertices @ (plane.normal @ r[i]))]
                np.testing.assert_allclose(cen[i], xs[i] + r[i] @ low, atol=1e-12)


def test_tree_band_is_reused_for_nearby_poses_and_stays_exact(bumpy, tree_meshes, monkeypatch):
    """Poses 0.5 mm and 0.2 mrad apart (a contact's consecutive clips): the TreeClip's band
    (its margin 1 % of the radius here, the counts below are for it) is kept for several of
    them, and every clip equals the face-by-face one."""
    from elastic_anim.dynamics import penetration

    monkeypatch.setattr(penetration, "TREE_BAND_MARGIN", 0.01)
    cm = ClippingMesh(bumpy.local_vertices, bumpy.faces)
    full_mesh = direct_mesh(bumpy)
    plane = PlaneCollider([0.1, -0.2, 0.05], [0.2, 0.1, 1.0])
    q0 = rot.normalize([0.3, -0.5, 0.8, 0.1])
    r0 = rot.to_matrix(q0)
    lowest = float((bumpy.local_vertices @ (plane.normal @ r0)).min())
    clip = cm.local(r0, plane.point - plane.normal * lowest, plane, 0.02)
    count = 80
    for k in range(count):
        r = rot.to_matrix(rot.normalize(q0 + 1e-4 * k * np.array([0.0, 1.0, 0.0, 0.0])))
        x = plane.point + plane.normal * (-lowest + 0.002 - 0.0005 * k)
        assert_same_clip(clip.clip(r, x), full_mesh.clip(r, x, plane))
    assert 3 < clip.rebuilds < count // 2


def test_tree_batch_counts_each_face_once_at_every_pose(bumpy, tree_meshes):
    """One orientation at depths 0 to 0.3 m: blocks wholly inside at the deep poses are met
    by the plane at the shallow ones, so each pose must count them at one level only."""
    cm = ClippingMesh(bumpy.local_vertices, bumpy.faces)
    full_mesh = direct_mesh(bumpy)
    plane = PlaneCollider()
    r = rot.to_matrix(rot.normalize([0.9, 0.2, -0.3, 0.1]))
    lowest = float((bumpy.local_vertices @ (plane.normal @ r)).min())
    depths = np.linspace(-0.01, 0.3, 7)
    xs = np.array([plane.normal * (-lowest - d) for d in depths])
    vol, cen = cm.local(r, xs[0], plane, 0.02).clip_batch(np.repeat(r[None], len(xs), axis=0), xs)
    for i, x in enumerate(xs):
        full = full_mesh.clip(r, x, plane)
        assert vol[i] == pytest.approx(full.volume, rel=1e-12, abs=1e-18)
        if full.volume > 0:
            np.testing.assert_allclose(cen[i], full.centroid, atol=1e-12)
    assert (vol > 0).sum() == len(xs) - 1


def test_tree_pads_its_last_block_with_faces_that_add_nothing(tree_meshes):
    """Two disjoint shells (1600 faces: the last top block of 128 is half padding), cut
    through both at random poses: the tree's clips equal the face-by-face ones."""
    v1, f1 = icosphere(0.5, 3)
    v2, f2 = icosphere(0.3, 2)
    v = np.concatenate([v1, v2 + [0.9, 0.0, 0.1]])
    body = ElasticBody(v, np.concatenate([f1, f2 + len(v1)]), mass=1.0)
    cm = ClippingMesh(body.local_vertices, body.faces)
    assert cm.tree is not None and cm.tree.faces > len(body.faces)
    full_mesh = direct_mesh(body)
    plane = PlaneCollider()
    rng = np.random.default_rng(3)
    both = 0
    for _ in range(40):
        r = rot.to_matrix(rot.normalize(rng.normal(size=4)))
        x = np.array([0.0, 0.0, rng.uniform(-0.2, 0.5)])
        full = full_mesh.clip(r, x, plane)
        assert_same_clip(cm.clip(r, x, plane), full)
        shells = (x[2] + v1 @ r.T[:, 2] - 0.0).min() < 0, (x[2] + (v2 + [0.9, 0.0, 0.1]
                                                               - body.center_of_mass) @ r.T[:, 2]).min() < 0
        both += all(shells)
    assert both > 3


def test_direct_and_tree_clips_agree(bumpy, tree_meshes):
    """The two clippers on one mesh: the same volumes and centroids to rounding."""
    plane = PlaneCollider()
    poses = rolling_poses(bumpy, plane, count=30, seed=9)
    tree_mesh = ClippingMesh(bumpy.local_vertices, bumpy.faces)
    a, b = tree_mesh.local(*poses[0], plane, 0.02), direct_mesh(bumpy).local(*poses[0], plane, 0.02)
    assert type(a).__name__ == "TreeClip" and type(b.band).__name__ == "DirectBand"
    inside = 0
    for r, x in poses:
        pa, pb = a.clip(r, x), b.clip(r, x)
        assert_same_clip(pa, pb)
        inside += pa.volume > 0
    assert inside > 10


def test_direct_band_of_a_large_mesh_rebuilds_by_its_vertex_clearances(bumpy):
    """A 20480-face mesh's band (``FINE_CLEARANCE_FACES``) rolling 0.6 rad and sinking:
    exact at every pose, lowest heights included, and it rebuilt on the way."""
    from elastic_anim.dynamics import penetration

    assert len(bumpy.faces) > penetration.FINE_CLEARANCE_FACES
    mesh = direct_mesh(bumpy)
    plane = PlaneCollider([0.1, -0.2, 0.05], [0.2, 0.1, 1.0])
    poses = rolling_poses(bumpy, plane)
    band = mesh.local(*poses[0], plane, 0.02)
    assert band.fine
    for r, x in poses:
        assert_same_clip(band.clip(r, x), mesh.clip(r, x, plane))
        assert band.lowest_height(r, x) == pytest.approx(mesh.lowest_height(r, x, plane), abs=1e-15)
    assert band.rebuilds > 1


def test_a_fine_bands_clearance_bounds_every_vertex_left_out(bumpy):
    """``LocalClip._clearance`` of a 20480-face band against the true heights of the
    vertices it left out, at poses around its reference pose: sunk, lifted well beyond
    the margin (rising only lifts vertices, so it counts one way) and turned."""
    mesh = direct_mesh(bumpy)
    plane = PlaneCollider([0.1, -0.2, 0.05], [0.2, 0.1, 1.0])
    r0, x0 = rolling_poses(bumpy, plane)[20]
    band = mesh.local(r0, x0, plane, 0.02)
    assert band.fine and band.rebuilds == 1
    inside = {tuple(v) for v in band.vertices}
    out = np.array([v for v in bumpy.local_vertices if tuple(v) not in inside])
    rng = np.random.default_rng(4)
    lifted = 0
    for k in range(300):
        turn = rot.from_rotation_vector(rng.normal(size=3) * 0.004 * (k % 10))
        r = r0 @ rot.to_matrix(turn)
        x = x0 + plane.normal * rng.uniform(-0.05, 0.3)
        h, nb = float((x - plane.point) @ plane.normal), plane.normal @ r
        bound = band._clearance(h, nb)
        assert bound <= float((out @ nb).min()) + h + 1e-12
        # lifted beyond the margin, the band still holds (|dh| would have rebuilt it)
        lifted += h - band.h_ref > band.margin and bound > 0.0
    assert lifted > 20


def test_prepared_meshes_are_shared_by_content_and_private():
    """A second ClippingMesh of the same arrays' content reuses the prepared data (a rebake
    with new constants); changing the caller's arrays afterwards changes no clip."""
    v, f = icosphere(0.5, 3)
    verts = ElasticBody(v, f, mass=1.0).local_vertices.copy()
    a = ClippingMesh(verts, f)
    b = ClippingMesh(verts.copy(), f.copy())
    assert b.prepared is a.prepared
    x, plane = np.array([0.0, 0.0, 0.4]), PlaneCollider()
    before = a.clip(np.eye(3), x, plane)
    verts *= 2.0                                    # the caller's own copy, not the mesh's
    after = ClippingMesh(verts / 2.0 * (1 + 1e-9), f)
    assert after.prepared is not a.prepared
    again = a.clip(np.eye(3), x, plane)
    assert again.volume == before.volume and (again.centroid == before.centroid).all()
    assert not a.local_vertices.flags.writeable


def test_blas_threads_cap_changes_no_number():
    """``blas.Threads`` only caps thread counts (a no-op without threadpoolctl) and
    restores them: a small clip (products below OpenBLAS's threading size) gives the same
    numbers bit for bit inside and outside it."""
    from elastic_anim import blas

    before = blas.info()
    v, f = icosphere(0.5, 3)
    b = ElasticBody(v, f, mass=1.0)
    cm = ClippingMesh(b.local_vertices, b.faces)
    x = np.array([0.0, 0.0, 0.45])
    outside = cm.clip(np.eye(3), x, PlaneCollider())
    with blas.Threads(1):
        inside = cm.clip(np.eye(3), x, PlaneCollider())
        assert all(lib["threads"] == 1 for lib in blas.info())
    assert inside.volume == outside.volume and (inside.centroid == outside.centroid).all()
    assert blas.info() == before
