"""Contact squash (one-sided, inertia relief) and the compliance cache."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest
import trimesh

from elastic_anim.bem import ContactDeformer, ElastostaticBEM, clear_memory_cache, compliance_key, flush_cache_writes
from elastic_anim.errors import ParameterError

E = 1.0e6
R = 0.5
_DEFORMERS: dict = {}


def sphere():
    m = trimesh.creation.icosphere(subdivisions=3, radius=R)
    return np.asarray(m.vertices), np.asarray(m.faces)


def deformer(nu: float) -> ContactDeformer:
    if nu not in _DEFORMERS:
        v, f = sphere()
        _DEFORMERS[nu] = ContactDeformer(v, f, E, nu)
    return _DEFORMERS[nu]


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def press(cd, depth, rot=np.eye(3), centre=(0.3, -0.2, 1.0)):
    """Body at pose (rot, centre) over the floor z = 0 lifted so the penetration is ``depth``."""
    centre = np.asarray(centre, float)
    world = cd.vertices @ rot.T + centre
    floor = world[:, 2].min() + depth
    u = cd.deform(world, [0.0, 0.0, floor], [0.0, 0.0, 1.0])
    return world, u, floor


@pytest.mark.parametrize("nu", [0.3, 0.49])
def test_one_sided_contact(nu):
    cd = deformer(nu)
    for depth in (0.01, 0.05, 0.08):
        world, u, floor = press(cd, depth, rotation([1, 2, 0.5], 0.7))
        z = (world + u)[:, 2]
        assert z.min() >= floor - 1e-9 * cd.size
        cn = cd.contact_nodes
        assert len(cn) >= 3
        assert np.all(cd.pressures[cn] > 0.0)
        assert np.all(cd.pressures >= 0.0)
        assert np.allclose(z[cn], floor, atol=1e-9 * cd.size)
        assert cd.peak_pressure == pytest.approx(cd.pressures.max())


def test_a_known_rotation_gives_the_least_squares_poses_squash():
    """The caller that placed the nodes passes its rotation (no pose recovery): the same
    squash as recovering it from the nodes, to rounding."""
    cd = deformer(0.3)
    rot = rotation([1, 2, 0.5], 0.7)
    world, u, floor = press(cd, 0.05, rot)
    given = cd.deform(world, [0.0, 0.0, floor], [0.0, 0.0, 1.0], rotation=rot)
    np.testing.assert_allclose(given, u, rtol=0, atol=1e-12 * cd.size)
    assert len(cd.contact_nodes) >= 3


def test_zero_penetration_gives_zero_displacement():
    cd = deformer(0.3)
    world = cd.vertices + [0.0, 0.0, 1.0]
    u = cd.deform(world, [0.0, 0.0, world[:, 2].min() - 1e-6], [0.0, 0.0, 1.0])
    assert np.array_equal(u, np.zeros_like(u))
    assert cd.peak_pressure == 0.0 and len(cd.contact_nodes) == 0


def test_inertia_relief_no_rigid_motion():
    """Enclosed-volume centroid and volume-mean rotation are unchanged to first order."""
    cd = deformer(0.3)
    rot = rotation([0.3, -1.0, 0.2], 1.1)
    world, u, _ = press(cd, 0.05, rot)
    f = cd.faces
    s = 1e-4 / np.abs(u).max()                    # small multiple: first-order quantities
    rest = trimesh.Trimesh(world, f, process=False)
    moved = trimesh.Trimesh(world + s * u, f, process=False)
    shift = (moved.center_mass - rest.center_mass) / s
    assert np.linalg.norm(shift) < 1e-3 * np.abs(u).max()
    # ∫ n × u dS = V * mean curl u = 2 V * mean rotation
    tri = world[f]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) / 2.0
    mean_rot = np.cross(cr, u[f].mean(axis=1)).sum(axis=0) / (2 * rest.volume)
    assert np.linalg.norm(mean_rot) * R < 1e-9 * np.abs(u).max()
    # the squash itself is not small
    assert np.abs(u).max() > 0.04


def test_nearly_incompressible_keeps_volume_and_bulges():
    v, f = sphere()
    rest = trimesh.Trimesh(v, f, process=False)
    r_rest = np.linalg.norm(v[:, :2], axis=1).max()
    for nu, limit in ((0.49, 0.004),):             # measured 0.26 %
        cd = deformer(nu)
        world, u, _ = press(cd, 0.075, centre=(0.0, 0.0, 1.0))
        moved = trimesh.Trimesh(world + u, f, process=False)
        assert abs(moved.volume / rest.volume - 1.0) < limit
        xy = (world + u - world.mean(axis=0))[:, :2]
        assert np.linalg.norm(xy, axis=1).max() > r_rest * 1.01     # measured 1.5 %
    # a compressible body loses clearly more volume than the nearly incompressible one
    cd = deformer(0.3)
    world, u, _ = press(cd, 0.075, centre=(0.0, 0.0, 1.0))
    loss_03 = 1 - trimesh.Trimesh(world + u, f, process=False).volume / rest.volume
    cd = deformer(0.49)
    world, u, _ = press(cd, 0.075, centre=(0.0, 0.0, 1.0))
    loss_049 = 1 - trimesh.Trimesh(world + u, f, process=False).volume / rest.volume
    assert loss_03 > 4 * abs(loss_049)                  # measured 1.36 % vs 0.26 %


def hertz_press(cd, depth, nu):
    """Contact radius, force and Hertz predictions of a press of the ball by ``depth``.

    Hertz: a = (3 F R / (4 E*))^(1/3), E* = E / (1 - nu^2), approach a^2 / R of points far
    away in a half-space. The inertia-relief squash keeps the ball's centre fixed, which is
    only R away and moves by F (3 - 2 nu) / (4 pi mu R) in the Boussinesq solution: the
    Hertz prediction of our ``depth`` is a^2 / R minus that (see bench/bench_bem.py).
    """
    press(cd, depth, centre=(0.0, 0.0, 1.0))
    cn = cd.contact_nodes
    force = (cd.body.nodal_area * cd.pressures).sum()
    es, mu = E / (1 - nu ** 2), E / (2 * (1 + nu))
    a_hertz = (3 * force * R / (4 * es)) ** (1 / 3)
    a_area = np.sqrt(cd.body.nodal_area[cn].sum() / np.pi)     # contact patch radius
    d_centre = a_hertz ** 2 / R - force * (3 - 2 * nu) / (4 * np.pi * mu * R)
    return a_area, a_hertz, force, d_centre


def test_hertz_contact_radius_and_approach():
    """642 nodes, nu = 0.3. Measured: contact radius vs Hertz(F) -5.5 %, +7.3 %, +1.7 %,
    +0.4 % at depths 0.02 .. 0.08 (2562 nodes: +4.3 %, +0.3 %, -0.2 %, +0.5 %); approach vs
    Hertz with the centre correction +3.0 %, -0.2 %, -4.3 %, -5.6 %; without it Hertz
    overestimates the approach by 23 .. 46 % (first order in a / R, a / R = 0.2 .. 0.5)."""
    nu = 0.3
    cd = deformer(nu)
    forces = []
    for depth in (0.02, 0.04, 0.06, 0.08):
        a_area, a_hertz, force, d_centre = hertz_press(cd, depth, nu)
        assert abs(a_area / a_hertz - 1) < 0.09
        assert abs(d_centre / depth - 1) < 0.07
        assert 0.2 < (a_hertz ** 2 / R) / depth - 1 < 0.5
        forces.append(force)
    assert np.all(np.diff(forces) > 0)


def test_two_planes_and_determinism():
    cd = deformer(0.3)
    world = cd.vertices + [0.0, 0.0, 1.0]
    pts = np.array([[0.0, 0.0, world[:, 2].min() + 0.04], [world[:, 0].max() - 0.03, 0.0, 0.0]])
    nrm = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    u1 = cd.deform(world, pts, nrm)
    x = world + u1
    assert x[:, 2].min() >= pts[0, 2] - 1e-9 * cd.size
    assert x[:, 0].max() <= pts[1, 0] + 1e-9 * cd.size
    u2 = cd.deform(world, pts, nrm)
    assert np.array_equal(u1, u2)


@pytest.mark.parametrize("depths", [(0.04, 0.03, 0.0), (0.07, 0.01, 0.02), (0.002, 0.05, 0.03)])
def test_the_squash_meets_the_contact_conditions_of_every_pair(depths):
    """Against three planes (floor, wall, a tilted plane) the solve's answer is the LCP's:
    every node in front of every plane, non-negative pressures, each pressed node on one
    plane, and the displacement field the compliance gives for those pressures and no other
    load (the inertia-relieved rows, not the active-set iteration, are the reference)."""
    cd = deformer(0.3)
    world = cd.vertices + [0.0, 0.0, 1.0]                  # body frame = world orientation
    tilted = np.array([0.6, 0.0, 0.8])
    nrm = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], tilted])
    lowest = [world[:, 2].min(), -world[:, 0].max(), (world @ tilted).min()]
    pts = np.array([n * (low + d) for n, low, d in zip(nrm, lowest, depths)])
    u = cd.deform(world, pts, nrm)
    gap = (world + u) @ nrm.T - np.einsum("pd,pd->p", pts, nrm)    # (n, 3) [m]
    tol = 1e-9 * cd.size
    assert gap.min() >= -tol
    pressed = np.flatnonzero(cd.pressures > 0.0)
    assert np.all(cd.pressures >= 0.0) and len(pressed) >= 3
    plane = np.argmin(np.abs(gap[pressed]), axis=1)
    assert np.all(np.abs(gap[pressed, plane]) < tol)
    assert set(plane) == {j for j, d in enumerate(depths) if d > 0.0}
    rows = cd.compliance.blocks(pressed)                               # (m, 3, 3n)
    load = cd.pressures[pressed] / E
    expected = np.einsum("m,md,mdc->c", load, nrm[plane], rows).reshape(-1, 3)
    np.testing.assert_allclose(u, expected, rtol=0, atol=1e-9 * np.abs(u).max())


def test_deform_validation():
    cd = deformer(0.3)
    world = cd.vertices + 1.0
    with pytest.raises(ParameterError):
        cd.deform(world[:-1], [0, 0, 0], [0, 0, 1])
    with pytest.raises(ParameterError):
        cd.deform(world, [0, 0, 0], [0, 0, 0])
    warped = world.copy()
    warped[0] += 0.1
    with pytest.raises(ParameterError):
        cd.deform(warped, [0, 0, 0], [0, 0, 1])


def npz_files(folder) -> list:
    """The cache files in ``folder`` once the background writes are done."""
    flush_cache_writes()
    return sorted(p for p in os.listdir(folder) if p.endswith(".npz"))


def test_disk_cache_roundtrip(tmp_path):
    """The rows a squash solved are on disk; a deformer read from there solves none of
    them again, and the rows it adds are the full matrix's and written too."""
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    clear_memory_cache()
    a = ContactDeformer(v, f, 2e5, 0.35, cache_dir=tmp_path)
    assert a.cache_source == "computed"
    assert npz_files(tmp_path) == []                # no row solved yet: nothing to keep
    world = v + [0.0, 0.0, 0.5]
    plane = [0.0, 0.0, world[:, 2].min() + 0.03]
    ua = a.deform(world, plane, [0, 0, 1])
    solved = a.compliance.computed_blocks
    assert 0 < solved < len(v)                      # only the nodes near the contact
    assert len(npz_files(tmp_path)) == 1
    clear_memory_cache()
    b = ContactDeformer(v, f, 2e5, 0.35, cache_dir=tmp_path)
    assert b.cache_source == "disk"
    assert np.array_equal(b.compliance.known, a.compliance.known)
    assert np.array_equal(ua, b.deform(world, plane, [0, 0, 1]))
    assert b.compliance.computed_blocks == 0
    # a press elsewhere needs new rows: solved from the factors, equal to the full matrix's
    side = [world[:, 0].max() - 0.03, 0.0, 0.0]
    b.deform(world, side, [-1.0, 0.0, 0.0])
    assert b.compliance.computed_blocks > 0
    full = ElastostaticBEM(v, f, 1.0, 0.35).compliance_transposed().reshape(len(v), 3, -1)
    known = b.compliance.known
    assert np.allclose(b.compliance.rows[known], full[known], rtol=0,
                       atol=1e-12 * np.abs(full).max())
    clear_memory_cache()
    again = ContactDeformer(v, f, 2e5, 0.35, cache_dir=tmp_path)
    assert again.cache_source == "disk" and np.array_equal(again.compliance.known, known)
    assert ContactDeformer(v, f, 2e5, 0.35, cache_dir=tmp_path).cache_source == "memory"
    # another nu is another entry
    clear_memory_cache()
    other = ContactDeformer(v, f, 2e5, 0.3, cache_dir=tmp_path)
    assert other.cache_source == "computed"
    other.prefetch([0, 5])
    assert other.compliance.computed_blocks == 2 and len(npz_files(tmp_path)) == 2


def test_corrupt_cache_file_is_rewritten(tmp_path):
    m = trimesh.creation.icosphere(subdivisions=1, radius=0.3)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    clear_memory_cache()
    ref = ContactDeformer(v, f, 2e5, 0.3, cache_dir=tmp_path)
    ref.prefetch(np.arange(len(v)))
    path = tmp_path / npz_files(tmp_path)[0]
    path.write_bytes(b"not a zip file")
    clear_memory_cache()
    again = ContactDeformer(v, f, 2e5, 0.3, cache_dir=tmp_path)
    assert again.cache_source == "computed"
    assert np.array_equal(again.compliance.full(), ref.compliance.full())
    clear_memory_cache()
    assert ContactDeformer(v, f, 2e5, 0.3, cache_dir=tmp_path).cache_source == "disk"
    # a valid file under the wrong key is ignored
    other = ContactDeformer(v * 1.01, f, 2e5, 0.3, cache_dir=tmp_path)
    other.prefetch([0])
    flush_cache_writes()
    os.replace(tmp_path / f"{compliance_key(other.vertices, f, 0.3)}.npz", path)
    clear_memory_cache()
    assert ContactDeformer(v, f, 2e5, 0.3, cache_dir=tmp_path).cache_source == "computed"


def test_prefetch_rejects_bad_nodes():
    cd = deformer(0.3)
    with pytest.raises(ParameterError):
        cd.prefetch([cd.n])
    with pytest.raises(ParameterError):
        cd.prefetch([-1])


def test_too_deep_penetration_is_a_typed_error():
    from elastic_anim.errors import SimulationError
    cd = deformer(0.3)
    world = cd.vertices + [0.0, 0.0, 1.0]
    with pytest.raises(SimulationError):
        cd.deform(world, [0.0, 0.0, 1.2], [0.0, 0.0, 1.0])


def test_contact_frames_reuse_the_precompute(monkeypatch):
    """After construction no assembly or dense factorisation happens per frame (only the
    contact-set-sized system); a node's compliance rows are back-substituted once, so the
    next frame on the same nodes solves nothing of the body's size."""
    import scipy.linalg

    cd = deformer(0.3)
    big = 3 * cd.n

    def guard(original, name):
        def checked(*args, **kwargs):
            a = args[0][0] if name == "lu_solve" else args[0]
            if np.shape(a)[0] >= big:
                raise AssertionError(f"{name} of the body's size in a contact frame")
            return original(*args, **kwargs)
        return checked

    def forbidden(*args, **kwargs):
        raise AssertionError("assembly in a contact frame")

    monkeypatch.setattr("elastic_anim.bem.solver.assemble", forbidden)
    monkeypatch.setattr(scipy.linalg, "lu_factor", guard(scipy.linalg.lu_factor, "lu_factor"))
    monkeypatch.setattr(scipy.linalg, "solve", guard(scipy.linalg.solve, "solve"))
    world, u, floor = press(cd, 0.05, centre=(0.1, 0.2, 1.0))
    assert (world + u)[:, 2].min() >= floor - 1e-9 * cd.size
    monkeypatch.setattr(scipy.linalg, "lu_solve", guard(scipy.linalg.lu_solve, "lu_solve"))
    world, again, floor = press(cd, 0.05, centre=(0.1, 0.2, 1.0))
    assert np.array_equal(again, u)


def test_unwritable_cache_dir_is_not_fatal(tmp_path):
    m = trimesh.creation.icosphere(subdivisions=1, radius=0.3)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    clear_memory_cache()
    cd = ContactDeformer(m.vertices, m.faces, 2e5, 0.3, cache_dir=blocker / "sub")
    assert cd.cache_source == "computed"


def test_memory_budget_frees_the_older_factors_first(monkeypatch):
    """Over the memory budget the older compliances lose their factors (LU and G), not their
    rows; a row they need later is solved from factors built again, to the same values."""
    from elastic_anim.bem import cache

    m = trimesh.creation.icosphere(subdivisions=1, radius=0.3)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    clear_memory_cache()
    a = ContactDeformer(v, f, 2e5, 0.3)
    a.prefetch([0, 1])
    factors = a.compliance.factors().nbytes
    monkeypatch.setattr(cache, "MEMORY_BYTES", int(1.5 * factors))
    b = ContactDeformer(v, f, 2e5, 0.35)
    assert a.compliance.nbytes == 2 * a.compliance.rows[0].nbytes     # rows only
    assert b.compliance.nbytes == factors                             # the newest keeps them
    again = ContactDeformer(v, f, 2e5, 0.3)
    assert again.cache_source == "memory" and again.compliance is a.compliance
    again.prefetch([2, 3])
    full = ElastostaticBEM(v, f, 1.0, 0.3).compliance_transposed().reshape(len(v), 3, -1)
    assert np.allclose(a.compliance.rows[:4], full[:4], rtol=0, atol=1e-12 * np.abs(full).max())
    clear_memory_cache()


def test_a_deferred_factorisation_assembled_ahead_gives_the_same_rows():
    """``defer_factors`` leaves a new compliance unfactorised, ``assemble`` takes only the
    assembly ahead, and the rows solved afterwards are the eager deformer's, bit for bit."""
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    world = v + [0.0, 0.0, 0.5]
    plane = [0.0, 0.0, world[:, 2].min() + 0.03]
    clear_memory_cache()
    eager = ContactDeformer(v, f, 2e5, 0.35)
    assert eager.compliance.has_factors
    expected = eager.deform(world, plane, [0, 0, 1])
    rows = eager.compliance.rows[eager.compliance.known]
    for ahead in (True, False):
        clear_memory_cache()
        late = ContactDeformer(v, f, 2e5, 0.35, defer_factors=True)
        assert late.cache_source == "computed" and not late.compliance.has_factors
        if ahead:
            late.assemble()
            assert late._assembled is not None and not late.compliance.has_factors
        assert np.array_equal(late.deform(world, plane, [0, 0, 1]), expected)
        assert late.compliance.has_factors and late._assembled is None   # H and G let go
        assert np.array_equal(late.compliance.rows[late.compliance.known], rows)
    # nothing to take ahead once the factors exist, or for a compliance not computed here
    late.assemble()
    assert late._assembled is None
    assert ContactDeformer(v, f, 2e5, 0.35, defer_factors=True).cache_source == "memory"


def test_the_squash_does_not_wait_for_the_cache_file(tmp_path, monkeypatch):
    """New rows are written by the background writer: the deform returns while the write is
    held, and the file holds every row known once the writer is released and flushed; the
    requests made while one is held are merged into one write of the newest rows."""
    from elastic_anim.bem import cache

    m = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    clear_memory_cache()
    release, started, writes = threading.Event(), threading.Event(), []
    original = cache._write

    def held_write(path, key, **arrays):
        started.set()
        assert release.wait(30.0)
        writes.append(len(arrays["nodes"]))
        original(path, key, **arrays)

    monkeypatch.setattr(cache, "_write", held_write)
    a = ContactDeformer(v, f, 2e5, 0.35, cache_dir=tmp_path)
    world = v + [0.0, 0.0, 0.5]
    a.deform(world, [0.0, 0.0, world[:, 2].min() + 0.03], [0, 0, 1])     # returns: not blocked
    assert started.wait(30.0) and not release.is_set()
    a.prefetch([0, 1, 2])                       # two more requests while the first is held
    a.prefetch([3, 4, 5])
    release.set()
    flush_cache_writes()
    assert writes == [writes[0], int(a.compliance.known.sum())]    # the held one, then one merged
    monkeypatch.setattr(cache, "_write", original)
    clear_memory_cache()
    b = ContactDeformer(v, f, 2e5, 0.35, cache_dir=tmp_path)
    assert b.cache_source == "disk" and np.array_equal(b.compliance.known, a.compliance.known)
    assert np.array_equal(b.compliance.rows[b.compliance.known], a.compliance.rows[a.compliance.known])
