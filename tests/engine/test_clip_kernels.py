"""The compiled clip loops (numba) against the numpy loops they replace, on a non-convex mesh:
the same closed form summed in another order, so equal to rounding; and a whole simulation
with them against one without them."""

import os

import numpy as np
import pytest
from shapes import bumpy_blob

from elastic_anim import jit
from elastic_anim import rotation as rot
from elastic_anim.dynamics import ContactParams, PlaneCollider, clip_kernels, simulate
from elastic_anim.dynamics.clip_faces import DirectBand, FaceSet
from elastic_anim.dynamics.clip_tree import FaceTree, TreeBand, slab_reach
from elastic_anim.dynamics.penetration import NO_LEAVES


def test_the_compiled_loops_are_on_where_numba_is_installed():
    """The test environment installs numba (requirements.txt): without it every other test
    here would only compare the numpy loops with themselves."""
    if os.environ.get(jit.DISABLE_ENV, "") not in ("", "0"):
        pytest.skip(f"{jit.DISABLE_ENV} is set")
    assert clip_kernels.ENABLED


@pytest.fixture(scope="module")
def blob():
    """A 5120-face non-convex blob (bumps and a dent) and its ``FaceSet``."""
    body = bumpy_blob(4)
    return body, FaceSet(body.local_vertices, body.faces)


def poses(body, count=40, seed=3):
    """(h m, nb (3,)) from just touching to 0.3 m deep, at random orientations; the last
    poses put a vertex exactly on the plane (a zero corner height)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        nb = rot.normalize(rng.normal(size=3))
        lowest = float((body.local_vertices @ nb).min())
        out.append((-lowest - 0.3 * k / count, nb))
    nb = rot.normalize(np.array([0.2, -0.4, -0.9]))
    s = body.local_vertices @ nb
    for q in (0.02, 0.1, 0.4):
        out.append((-float(np.quantile(s, q)), nb))       # a vertex's height exactly 0
    return out


def numpy_loops(monkeypatch):
    monkeypatch.setattr(clip_kernels, "ENABLED", False)


def test_band_sums_equal_the_numpy_loops(blob, monkeypatch):
    body, faces = blob
    for h, nb in poses(body):
        s_all = body.local_vertices @ nb + h
        band = DirectBand(faces, np.flatnonzero(s_all[body.faces].min(axis=1) < 0.35))
        compiled = band.pose_sums(h, nb)
        with monkeypatch.context() as m:
            numpy_loops(m)
            reference = band.pose_sums(h, nb)
        if reference is None:
            assert compiled[3] == 0.0
            continue
        np.testing.assert_allclose(compiled, reference, rtol=1e-12, atol=1e-15)
        assert reference[3] > 0.0


def test_batch_band_sums_equal_the_numpy_loops(blob, monkeypatch):
    body, faces = blob
    group = poses(body)[5:25:4]
    h = np.array([p[0] for p in group])
    nb = np.array([p[1] for p in group])
    band = DirectBand(faces, np.arange(len(body.faces)))
    s = nb @ band.vertices.T + h[:, None]
    compiled = band.sums_batch(s, h, nb)
    with monkeypatch.context() as m:
        numpy_loops(m)
        reference = band.sums_batch(s, h, nb)
    np.testing.assert_allclose(compiled, reference, rtol=1e-12, atol=1e-15)
    assert (reference[:, 3] > 0.0).all()


def test_tree_band_sums_equal_the_numpy_loops(blob, monkeypatch):
    body, faces = blob
    tree = FaceTree(faces)
    for h, nb in poses(body):
        band = TreeBand(tree, h, nb, 0.01)
        compiled = band.sums(h + 0.002, nb)
        with monkeypatch.context() as m:
            numpy_loops(m)
            reference = band.sums(h + 0.002, nb)
        np.testing.assert_allclose(compiled, reference, rtol=1e-12, atol=1e-15)


@pytest.mark.skipif(not clip_kernels.ENABLED, reason="numba is not installed or turned off")
def test_a_bands_leaves_off_the_plane_are_skipped_or_added_whole_to_rounding(blob):
    """``face_sums`` with a ``TreeBand``'s leaf rows skips the leaves wholly above the plane,
    adds the whole-face sums of those wholly below and reads the faces of the others from
    the whole tree's arrays: equal to rounding to classifying every face of the band's own
    copy, on poses where every kind of leaf occurs (a wide band, poses off its own)."""
    body, faces = blob
    tree = FaceTree(faces)
    kinds = np.zeros(3, dtype=int)            # leaves above, below, cut by the plane
    for h, nb in poses(body):
        band = TreeBand(tree, h, nb, 0.2)
        for dh in (-0.05, 0.0, 0.05):
            rows = band.leaf_rows
            s = rows[:, 0:3] @ nb + h + dh
            c = rows[:, 3:6] @ nb
            r = slab_reach(c, rows[:, 6], rows[:, 7])
            kinds += [(s - r >= 0).sum(), (s + r < 0).sum(), ((s - r < 0) & (s + r >= 0)).sum()]
            by_leaf = clip_kernels.face_sums(rows, tree.face_corners, tree.face_rows, h + dh, nb, np.zeros(4))
            by_face = clip_kernels.face_sums(NO_LEAVES, band.corners, band.data, h + dh, nb, np.zeros(4))
            np.testing.assert_allclose(by_leaf, by_face, rtol=1e-12, atol=1e-15)
    assert (kinds > 100).all(), kinds


def test_a_simulation_with_the_compiled_loops_matches_one_without(blob, monkeypatch):
    """Rounding-level differences in the clips flip some of the step control's accept/reject
    decisions, so the two runs differ by their integration error: far inside the engine's
    1e-5 s contact-time accuracy (``test_accuracy``) over the contacts of a sliding, spinning
    blob."""
    body, _ = blob
    kw = dict(position=body.center_of_mass + [0.0, 0.0, 1.6], velocity=[1.2, 0.0, 0.0],
              angular_velocity=[0.0, 1.0, 0.5], contact=ContactParams(1e4, 1.0, friction=0.3),
              duration=2.0)
    compiled = simulate(body, [PlaneCollider()], **kw)
    with monkeypatch.context() as m:
        numpy_loops(m)
        reference = simulate(body, [PlaneCollider()], **kw)
    assert len(compiled.contacts) == len(reference.contacts) >= 3
    for a, b in zip(compiled.contacts, reference.contacts):
        assert a.start_time == pytest.approx(b.start_time, abs=1e-7)
        if b.end_time is not None:
            assert a.end_time == pytest.approx(b.end_time, abs=1e-7)
        np.testing.assert_allclose(a.end_position, b.end_position, atol=1e-6)


def test_the_band_clearances_equal_the_numpy_loops(monkeypatch):
    """``LocalClip._clearances`` (a 20480-face band's per-vertex bounds) compiled and in
    numpy, at bands built at several poses: the same minimum of the same terms, to the
    rounding of the vertex heights (the compiled band pass sums them in another order)."""
    from elastic_anim.dynamics.penetration import ClippingMesh

    body = bumpy_blob(5)
    mesh = ClippingMesh(body.local_vertices, body.faces)
    mesh.tree = None
    plane = PlaneCollider([0.0, 0.0, 0.02], [0.1, -0.2, 1.0])
    rng = np.random.default_rng(8)
    for _ in range(6):
        r = rot.to_matrix(rot.normalize(rng.normal(size=4)))
        low = float((body.local_vertices @ (plane.normal @ r)).min())
        x = plane.point + plane.normal * (-low - rng.uniform(0.0, 0.08))
        band = mesh.local(r, x, plane, 0.02)
        assert band.fine and np.isfinite(band.clear).all()
        fast = band.clear.copy()
        with monkeypatch.context() as m:
            numpy_loops(m)
            band.rebuild(r, x)
        np.testing.assert_allclose(fast, band.clear, rtol=0, atol=1e-14)


def test_the_tree_lowest_corner_equals_the_numpy_walk_and_the_brute_force(blob, monkeypatch):
    body, faces = blob
    tree = FaceTree(faces)
    rng = np.random.default_rng(11)
    cases = [(h, nb) for h, nb in poses(body)]
    cases += [(float(rng.uniform(-1.0, 2.0)), rot.normalize(rng.normal(size=3))) for _ in range(60)]
    for h, nb in cases:
        low, corner = tree.lowest(h, nb)
        with monkeypatch.context() as m:
            numpy_loops(m)
            ref_low, ref_corner = tree.lowest(h, nb)
        brute = h + float((body.local_vertices @ nb).min())
        assert low == pytest.approx(ref_low, abs=1e-15) and low == pytest.approx(brute, abs=1e-15)
        assert corner @ nb + h == pytest.approx(low, abs=1e-15)       # the corner it names
        assert np.min(np.linalg.norm(body.local_vertices - corner, axis=1)) == 0.0


def test_a_tree_band_walked_compiled_keeps_the_numpy_walks_leaves_and_sums(blob, monkeypatch):
    body, faces = blob
    tree = FaceTree(faces)
    for h, nb in poses(body):
        for margin in (0.0, 0.01, 0.05):
            band = TreeBand(tree, h, nb, margin)
            with monkeypatch.context() as m:
                numpy_loops(m)
                reference = TreeBand(tree, h, nb, margin)
                expected = reference.sums(h + 0.5 * margin, nb)
            assert np.array_equal(band.leaf_ids, reference.leaf_ids)
            np.testing.assert_allclose(band.base, reference.base, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(band.sums(h + 0.5 * margin, nb), expected, rtol=1e-12, atol=1e-15)
            assert np.array_equal(band.columns, reference.columns)


def test_a_band_found_in_one_compiled_pass_is_the_numpy_band(monkeypatch):
    """``FaceBlocks.band`` compiled and in numpy at random poses of a 20480-face blob, from
    grazing to deep and with the margin taken from the depth: the same faces in the same
    order, the same margin and vertex heights to rounding."""
    from elastic_anim.dynamics.penetration import ClippingMesh

    body = bumpy_blob(5)
    mesh = ClippingMesh(body.local_vertices, body.faces)
    rng = np.random.default_rng(11)
    sizes = []
    for k in range(24):
        nb = rot.normalize(rng.normal(size=3))
        h = -float((body.local_vertices @ nb).min()) - 0.2 * k / 24
        fast = mesh.blocks.band(mesh.local_vertices, mesh.faces, nb, h, 0.03, 1.0)
        with monkeypatch.context() as m:
            numpy_loops(m)
            slow = mesh.blocks.band(mesh.local_vertices, mesh.faces, nb, h, 0.03, 1.0)
        np.testing.assert_array_equal(fast[1], slow[1])
        np.testing.assert_allclose(fast[0], slow[0], rtol=0, atol=1e-14)
        assert fast[2] == pytest.approx(slow[2], rel=1e-14)
        sizes.append(len(fast[1]))
    # the band is a part of the mesh that grows with the depth (the margin too)
    assert 0 < min(sizes) < max(sizes) < len(mesh.faces) / 2
