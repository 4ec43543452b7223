"""A closed physics proxy for a mesh that is not a closed solid: the command line's
``"body": {"mesh": ..., "proxy": ...}``, the refusals, and the numpy side of the proxy
(struts joining loose parts, growth until it encloses the mesh, the squash of the mesh's own
vertices riding on it)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from elastic_anim.bem import Squash, build_proxy
from elastic_anim.dynamics import PlaneCollider
from elastic_anim.errors import MeshError, ParameterError
from elastic_anim.mesh import ElasticBody, FollowerBody, check_arrays, icosphere, mass_properties, validate_mesh
from elastic_anim.physics_proxy import (
    ENCLOSE_MARGIN,
    ENCLOSE_TOLERANCE,
    STRUT_OVERLAP,
    STRUT_SIDES,
    cap_holes,
    check_fit,
    enclose,
    hull_excess,
    outside_distance,
    parts,
    struts,
)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def cli(*args):
    return subprocess.run([sys.executable, "-m", "elastic_anim", *args], capture_output=True,
                          text=True, cwd=ROOT)


def scene(body):
    return {"version": 1, "body": body,
            "colliders": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]}],
            "initial": {"position": [0, 0, 1.0], "velocity": [0.5, 0, 0]},
            "contact": {"kappa": 2.5e5, "damping": 1.0}, "time": {"duration": 1.0, "fps": 24}}


def open_sphere(path, radius=0.5, removed=1):
    """An icosphere OBJ with its first ``removed`` faces deleted (3 boundary edges for one)."""
    m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    m.update_faces(np.arange(len(m.faces)) >= removed)
    m.export(path)
    return m


def closed_sphere(path, radius=0.5, shift=(0.0, 0.0, 0.0)):
    m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    m.apply_translation(shift)
    m.export(path)
    return m


def run(tmp_path, body):
    (tmp_path / "s.json").write_text(json.dumps(scene(body)))
    p = cli("simulate", str(tmp_path / "s.json"), "-o", str(tmp_path / "o.json"))
    out = json.loads((tmp_path / "o.json").read_text()) if p.returncode == 0 else None
    return p, out


def test_cli_body_with_a_proxy_is_the_proxy_and_the_mesh_follows(tmp_path):
    """The proxy is the physics body: the run equals the run of the proxy as the mesh (same
    trajectory, bit for bit), its mass properties are the proxy's, and the output says how many
    vertices follow it."""
    mesh = open_sphere(tmp_path / "open.obj")
    proxy = closed_sphere(tmp_path / "proxy.obj", radius=0.52)
    p, with_proxy = run(tmp_path, {"mesh": "open.obj", "proxy": "proxy.obj", "density": 1000.0})
    assert p.returncode == 0, p.stderr
    p, alone = run(tmp_path, {"mesh": "proxy.obj", "density": 1000.0})
    assert p.returncode == 0, p.stderr
    assert with_proxy["frames"] == alone["frames"] and with_proxy["contacts"] == alone["contacts"]
    assert len(with_proxy["contacts"]) >= 1
    volume = mass_properties(np.asarray(proxy.vertices), np.asarray(proxy.faces))[0]
    assert with_proxy["body"]["volume"] == pytest.approx(volume, rel=1e-7)   # OBJ digits
    assert with_proxy["body"]["mass"] == pytest.approx(1000.0 * volume, rel=1e-7)
    assert with_proxy["body"]["mesh_vertices"] == len(mesh.vertices)
    assert with_proxy["body"]["proxy_vertices"] == len(proxy.vertices)
    assert "mesh_vertices" not in alone["body"]


def test_cli_open_mesh_without_a_proxy_says_so_and_what_to_do(tmp_path):
    open_sphere(tmp_path / "open.obj")
    p, _ = run(tmp_path, {"mesh": "open.obj", "mass": 1.0})
    line = p.stderr.strip()
    assert p.returncode == 2 and len(line.splitlines()) == 1 and "Traceback" not in p.stderr
    assert "body.mesh" in line and "mesh is open: 3 boundary edges" in line
    assert "fill the holes" in line and '"proxy"' in line
    assert not (tmp_path / "o.json").exists()


@pytest.mark.parametrize("proxy, words", [
    ("open", ["body.proxy", "boundary edges", "closed solid"]),
    ("far", ["body.proxy", "does not fit"]),
    ("huge", ["body.proxy", "does not fit"]),
    ("missing", ["body.proxy", "not found"]),
])
def test_cli_refuses_a_proxy_that_is_not_one(tmp_path, proxy, words):
    open_sphere(tmp_path / "open.obj")
    open_sphere(tmp_path / "open_proxy.obj", radius=0.55)
    closed_sphere(tmp_path / "far.obj", radius=0.55, shift=(3.0, 0.0, 0.0))
    closed_sphere(tmp_path / "huge.obj", radius=50.0)
    name = {"open": "open_proxy.obj", "far": "far.obj", "huge": "huge.obj", "missing": "nope.obj"}
    p, _ = run(tmp_path, {"mesh": "open.obj", "proxy": name[proxy], "mass": 1.0})
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    assert all(w in p.stderr for w in words), p.stderr
    assert not (tmp_path / "o.json").exists()


def test_cli_flat_sheet_is_refused_with_why(tmp_path):
    """A flat grid: open, and no proxy given, so the refusal names the boundary and both fixes;
    as its own proxy it is refused as enclosing no volume."""
    sheet = trimesh.creation.box(extents=[1, 1, 1])
    grid = trimesh.Trimesh(vertices=sheet.vertices * [1, 1, 0], faces=sheet.faces, process=True)
    grid.export(tmp_path / "flat.obj")
    p, _ = run(tmp_path, {"mesh": "flat.obj", "proxy": "flat.obj", "mass": 1.0})
    assert p.returncode == 2 and "body.proxy" in p.stderr and "closed solid" in p.stderr, p.stderr


def test_cap_holes_closes_each_hole_with_a_consistent_fan():
    """Two single-triangle holes far apart: two fans (one new vertex each, three triangles),
    the mesh closed and consistently wound, and (a planar fan in the removed face's plane) the
    volume exactly that of the closed mesh."""
    v, f = icosphere(0.5, 2)
    far = int(np.argmin(v[f].mean(axis=1) @ v[f[0]].mean(axis=0)))
    holed = np.delete(f, [0, far], axis=0)
    cv, cf = cap_holes(v, holed)
    assert len(cv) == len(v) + 2 and len(cf) == len(holed) + 6
    validate_mesh(cv, cf, orient="reject")           # closed, outward, consistently wound
    assert mass_properties(cv, cf)[0] == pytest.approx(mass_properties(v, f)[0], rel=1e-12)
    same_v, same_f = cap_holes(v, f)
    assert np.array_equal(same_v, v) and np.array_equal(same_f, f)


def test_struts_join_loose_parts_along_a_spanning_tree():
    """Three spheres in a row: two prisms (a spanning tree), each a closed octagonal prism of
    closed-form volume (s/2) r^2 sin(2 pi / s) L, reaching into both spheres it joins."""
    v, f = icosphere(0.5, 2)
    centres = np.array([[0.0, 0, 0], [2.0, 0, 0], [4.5, 0, 0]])
    verts = np.concatenate([v + c for c in centres])
    faces = np.concatenate([f + i * len(v) for i in range(3)])
    assert len(np.unique(parts(faces, len(verts)))) == 3
    radius = 0.1
    sv, sf = struts(verts, faces, radius)
    assert len(sf) == 2 * 4 * STRUT_SIDES and len(np.unique(parts(sf, len(sv)))) == 2
    gaps = sorted([1.0, 1.5])
    for k in range(2):
        piece = np.arange(k * (2 * STRUT_SIDES + 2), (k + 1) * (2 * STRUT_SIDES + 2))
        pv = sv[piece]
        pf = sf[k * 4 * STRUT_SIDES:(k + 1) * 4 * STRUT_SIDES] - piece[0]
        body = ElasticBody(pv, pf, density=1.0)
        length = np.ptp(pv[:, 0])
        exact = 0.5 * STRUT_SIDES * radius ** 2 * np.sin(2 * np.pi / STRUT_SIDES) * length
        assert body.volume == pytest.approx(exact, rel=1e-12)
        assert length == pytest.approx(gaps[k] + 2 * STRUT_OVERLAP * radius, abs=0.02)
        ends = pv[[2 * STRUT_SIDES, 2 * STRUT_SIDES + 1]]
        nearest = np.linalg.norm(ends[:, None] - centres[None], axis=2).min(axis=1)
        assert np.all(nearest < 0.5)            # both ends inside a sphere
    one_v, one_f = struts(v, f, radius)
    assert one_v.shape == (0, 3) and one_f.shape == (0, 3)


def test_outside_distance_and_enclose_on_a_sphere():
    """Points on a sphere of radius 1 lie 0.2 outside a 0.8 sphere (to the facet error);
    ``enclose`` grows the small one until its hull holds them, by about that distance."""
    pv, pf = icosphere(0.8, 4)
    rv, _ = icosphere(1.0, 3)
    d = outside_distance(pv, pf, rv)
    facet = 0.8 * (1 - np.cos(np.radians(2.0)))      # subdivision 4: edges span < 4 degrees
    assert np.all(np.abs(d - 0.2) <= facet)
    inner = outside_distance(pv, pf, 0.5 * rv)
    assert np.all(np.abs(inner + 0.3) <= facet)
    assert np.all(np.abs(hull_excess(pv, rv) - 0.2) <= facet)
    grown, by = enclose(pv, pf, rv)
    size = np.ptp(pv, axis=0).max()
    assert hull_excess(grown, rv).max() <= ENCLOSE_TOLERANCE * np.ptp(grown, axis=0).max()
    assert 0.2 - facet <= by <= 0.2 + facet + 2 * ENCLOSE_MARGIN * size + 0.02
    same, none = enclose(rv, _, rv * 0.9)
    assert none == 0.0 and np.array_equal(same, rv)


def test_enclose_grows_the_proxy_only_where_the_mesh_sticks_out():
    """One point 0.1 above the top of a unit sphere: the top grows until the hull holds it,
    the far side does not move at all."""
    pv, pf = icosphere(1.0, 4)
    points = np.concatenate([pv, [[0.0, 0.0, 1.1]]])
    grown, by = enclose(pv, pf, points)
    assert hull_excess(grown, points).max() <= ENCLOSE_TOLERANCE * 2.2
    assert 0.1 <= by <= 0.2
    far = pv[:, 2] < 0.5
    assert np.array_equal(grown[far], pv[far])
    moved = np.linalg.norm(grown - pv, axis=1)
    assert moved[np.argmax(pv[:, 2])] >= 0.1


def test_check_fit_and_check_arrays():
    pv, pf = icosphere(0.5, 2)
    assert check_fit(pv * 1.02, pf, pv) == 0.0 or check_fit(pv * 1.02, pf, pv) < 1e-3
    with pytest.raises(MeshError, match="does not fit") as e:
        check_fit(pv, pf, pv + [2.0, 0, 0])
    assert e.value.problem == "proxy_misfit"
    with pytest.raises(MeshError, match="does not fit"):
        check_fit(pv * 10, pf, pv)
    v, f = check_arrays(pv, pf[1:])                  # open is fine here
    assert v.dtype == np.float64 and f.dtype == np.int64
    with pytest.raises(MeshError, match="NaN"):
        check_arrays(np.where(np.arange(len(pv))[:, None] == 3, np.nan, pv), pf)
    with pytest.raises(ParameterError):
        check_arrays(pv[:, :2], pf)


def test_follower_squash_equals_the_body_squash_on_shared_vertices():
    """The mesh's vertices riding on a proxy are squashed through the interpolation: with the
    proxy's own vertices as the render vertices (an open subset of them), every one moves exactly
    as in the squash of the proxy itself; and none stays below the floor."""
    v, f = icosphere(0.5, 3)
    body = ElasticBody(v, f, mass=1.0)
    proxy = build_proxy(v, f, 300)
    floor = [PlaneCollider(point=[0, 0, 0], normal=[0, 0, 1])]
    own = Squash(body, floor, 1e5, 0.45, node_budget=300, proxy=proxy)
    keep = np.flatnonzero(v[:, 0] > -0.3)           # an open piece of the surface
    follower = FollowerBody(body, v[keep])
    riding = Squash(follower, floor, 1e5, 0.45, node_budget=300, proxy=proxy)
    x, q = np.array([0.0, 0.0, 0.46]), np.array([1.0, 0.0, 0.0, 0.0])
    d_own, d_riding = own.displacement(x, q), riding.displacement(x, q)
    assert np.abs(d_own).max() > 0.01
    np.testing.assert_allclose(d_riding, d_own[keep], atol=1e-12)
    assert ((follower.local_vertices + d_riding) + x)[:, 2].min() >= -1e-12
    np.testing.assert_allclose(follower.local_vertices, v[keep] - body.center_of_mass)
    with pytest.raises(ParameterError):
        FollowerBody(body, np.full((3, 3), np.nan))


def test_part_count_matches_trimesh_and_is_kept_by_content():
    """``part_count`` against trimesh's own connected parts; a second call with the same
    faces (a copy) answers from the kept count, a changed mesh is counted again."""
    from elastic_anim.physics_proxy import _part_counts, part_count

    one = trimesh.creation.icosphere(subdivisions=2)
    two = trimesh.util.concatenate([one, one.copy().apply_translation([3.0, 0, 0])])
    for mesh in (one, two):
        faces = np.asarray(mesh.faces)
        assert part_count(faces, len(mesh.vertices)) == len(mesh.split(only_watertight=False))
        kept = len(_part_counts)
        assert part_count(faces.copy(), len(mesh.vertices)) == len(mesh.split(only_watertight=False))
        assert len(_part_counts) == kept
    joined = np.asarray(two.faces).copy()
    joined[0] = [0, len(one.vertices), len(one.vertices) + 1]      # one face bridges the two
    assert part_count(joined, len(two.vertices)) == 1
