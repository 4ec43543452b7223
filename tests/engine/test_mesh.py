import numpy as np
import pytest
import trimesh

from elastic_anim.errors import MeshError, ParameterError
from elastic_anim.mesh import (
    ElasticBody,
    edge_index,
    edge_keys,
    edge_problems,
    edges_of,
    icosphere,
    mass_properties,
    validate_mesh,
)


def box(ext=(2.0, 1.0, 3.0), centre=(0.0, 0.0, 0.0)):
    m = trimesh.creation.box(extents=ext)
    return np.asarray(m.vertices) + centre, np.asarray(m.faces)


def test_box_mass_properties_exact():
    v, f = box(centre=(1.0, -2.0, 5.0))
    b = ElasticBody(v, f, mass=6.0)
    assert b.volume == pytest.approx(6.0, rel=1e-12)
    np.testing.assert_allclose(b.center_of_mass, [1.0, -2.0, 5.0], atol=1e-12)
    # Solid cuboid: I_xx = m (b^2 + c^2) / 12
    a, bb, c = 2.0, 1.0, 3.0
    np.testing.assert_allclose(np.diag(b.inertia), [6 * (bb**2 + c**2) / 12, 6 * (a**2 + c**2) / 12,
                                                    6 * (a**2 + bb**2) / 12], rtol=1e-12)
    assert np.abs(b.inertia - np.diag(np.diag(b.inertia))).max() < 1e-12


def test_sphere_converges_to_closed_form():
    errs = []
    for sub in (2, 3, 4):
        v, f = icosphere(1.0, sub)
        b = ElasticBody(v, f, density=1000.0)
        errs.append(abs(b.volume - 4 / 3 * np.pi) / (4 / 3 * np.pi))
        assert b.inertia[0, 0] == pytest.approx(0.4 * b.mass, rel=3 * errs[-1] + 1e-3)
    assert errs[0] > errs[1] > errs[2] and errs[2] < 3e-3


def test_inverted_winding_is_fixed_silently():
    v, f = box()
    b = ElasticBody(v, f[:, ::-1], mass=1.0)
    assert b.volume == pytest.approx(6.0)


def test_mass_or_density_exactly_one():
    v, f = box()
    with pytest.raises(ParameterError):
        ElasticBody(v, f)
    with pytest.raises(ParameterError):
        ElasticBody(v, f, mass=1.0, density=2.0)
    with pytest.raises(ParameterError):
        ElasticBody(v, f, mass=-1.0)
    assert ElasticBody(v, f, density=2.0).mass == pytest.approx(12.0)


def test_open_mesh_counts_boundary_edges():
    v, f = icosphere(1.0, 2)
    with pytest.raises(MeshError) as e:
        ElasticBody(v, f[1:], mass=1.0)
    assert e.value.problem == "open" and e.value.count == 3 and e.value.edges.shape == (3, 2)
    assert "3 boundary edges" in str(e.value)


def test_fin_is_non_manifold():
    v, f = box()
    # A closed double-sided fin attached along the box edge (0,1): that edge gets 4 faces.
    apex = len(v)
    v = np.vstack([v, v[[0, 1]].mean(axis=0) + [5.0, 3.0, 1.0]])
    fin = np.array([[0, 1, apex], [1, 0, apex]])
    with pytest.raises(MeshError) as e:
        ElasticBody(v, np.vstack([f, fin]), mass=1.0)
    assert e.value.problem == "non_manifold" and e.value.count >= 1


def test_inconsistent_winding():
    v, f = icosphere(1.0, 2)
    f = f.copy()
    f[5] = f[5, ::-1]
    with pytest.raises(MeshError) as e:
        ElasticBody(v, f, mass=1.0)
    assert e.value.problem == "inconsistent_winding" and e.value.count == 3


def test_zero_volume_nan_and_degenerate():
    v, f = box()
    flat = v.copy()
    flat[:, 2] = 0.0
    with pytest.raises(MeshError) as e:
        ElasticBody(flat, f, mass=1.0)
    assert e.value.problem in {"zero_volume", "degenerate_faces"}
    bad = v.copy()
    bad[3, 1] = np.nan
    with pytest.raises(MeshError) as e:
        ElasticBody(bad, f, mass=1.0)
    assert e.value.problem == "non_finite" and e.value.count == 1
    dup = f.copy()
    dup[0] = [dup[0, 0], dup[0, 0], dup[0, 1]]
    with pytest.raises(MeshError) as e:
        ElasticBody(v, dup, mass=1.0)
    assert e.value.problem == "degenerate_faces" and 0 in e.value.faces
    with pytest.raises(MeshError) as e:
        ElasticBody(v, f + 100, mass=1.0)
    assert e.value.problem == "bad_indices"
    with pytest.raises(MeshError):
        ElasticBody(np.zeros((0, 3)), np.zeros((0, 3), int), mass=1.0)


def trimesh_reference(v, f):
    m = trimesh.Trimesh(v, f, process=False)
    props = m.mass_properties            # density 1: inertia per unit density [m^5]
    return m.volume, np.asarray(m.center_mass), np.asarray(props["inertia"])


def random_hull(seed=0, count=60):
    pts = np.random.default_rng(seed).normal(size=(count, 3)) * [1.0, 0.5, 2.0] + [3, -1, 2]
    hull = trimesh.convex.convex_hull(pts)
    return np.asarray(hull.vertices), np.asarray(hull.faces)


@pytest.mark.parametrize("shape", ["box", "icosphere", "hull"])
def test_mass_properties_match_trimesh(shape):
    if shape == "box":
        v, f = box(centre=(1.0, -2.0, 5.0))
    elif shape == "icosphere":
        v, f = icosphere(0.7, 3)
        v = v + [10.0, 0.0, -4.0]
    else:
        v, f = random_hull()
    vol, centre, inertia = trimesh_reference(v, f)
    volume, com, second = mass_properties(v, f)
    assert volume == pytest.approx(vol, rel=1e-12)
    np.testing.assert_allclose(com, centre, rtol=0, atol=1e-12 * np.abs(v).max())
    scale = np.abs(inertia).max()
    np.testing.assert_allclose(np.trace(second) * np.eye(3) - second, inertia, rtol=0,
                               atol=1e-10 * scale)
    body = ElasticBody(v, f, density=1.0)
    np.testing.assert_allclose(body.inertia, inertia, rtol=0, atol=1e-10 * scale)


def test_orient_reject_and_loose_vertices():
    v, f = box()
    np.testing.assert_array_equal(validate_mesh(v, f[:, ::-1])[1], f[:, ::-1][:, [0, 2, 1]])
    with pytest.raises(MeshError) as e:
        validate_mesh(v, f[:, ::-1], orient="reject")
    assert e.value.problem == "inconsistent_winding"
    loose = np.vstack([v, [[9.0, 9.0, 9.0]]])
    assert len(validate_mesh(loose, f)[0]) == len(loose)
    with pytest.raises(MeshError) as e:
        validate_mesh(loose, f, allow_loose=False)
    assert e.value.problem == "non_manifold" and e.value.count == 1
    with pytest.raises(ParameterError):
        validate_mesh(v[:, :2], f)
    with pytest.raises(ValueError):
        validate_mesh(v, f, orient="flip")


def test_edge_tables():
    v, f = icosphere(1.0, 2)
    edges = edges_of(f)
    assert len(edges) == 3 * len(f) // 2 and np.all(edges[:, 0] < edges[:, 1])
    expect = np.unique(np.sort(np.asarray(trimesh.Trimesh(v, f, process=False).edges), axis=1),
                       axis=0)
    np.testing.assert_array_equal(edges, expect)
    same, ids = edge_index(f, len(v))
    np.testing.assert_array_equal(same, edges)
    for k, (a, b) in enumerate(((0, 1), (1, 2), (2, 0))):
        np.testing.assert_array_equal(np.sort(edges[ids[:, k]], axis=1),
                                      np.sort(f[:, [a, b]], axis=1))
    assert all(len(p) == 0 for p in edge_problems(f, len(v)).values())
    found = edge_problems(f[1:], len(v))
    assert len(found["boundary"]) == 3 and len(found["flipped"]) == 0
    np.testing.assert_array_equal(edge_keys(np.array([[3, 1], [1, 3]]), 10), [13, 13])


@pytest.mark.parametrize("radius", [0.5, 1.0, 1.7])
@pytest.mark.parametrize("subdivisions", [0, 1, 2, 3, 4, 5])
def test_icosphere_equals_trimesh_bit_for_bit(radius, subdivisions):
    """The engine's own icosphere is trimesh's: same vertices (exactly), same faces, same order."""
    reference = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    v, f = icosphere(radius, subdivisions)
    assert np.array_equal(v, reference.vertices)
    assert np.array_equal(f, reference.faces)
    assert v.dtype == np.float64 and f.dtype == np.int64


def test_bodies_of_the_same_mesh_are_checked_once_and_stay_apart():
    """A second body of the same arrays' content reuses the checked solid (a rebake or a
    refit), with arrays of its own; a mesh of the same shape but other content is checked
    again (an open one still fails)."""
    from elastic_anim import mesh as mesh_module

    v, f = icosphere(0.5, 2)
    a = ElasticBody(v, f, mass=2.0)
    b = ElasticBody(v.copy(), f.copy(), density=100.0)
    assert a.volume == b.volume
    np.testing.assert_allclose(a.inertia / a.mass, b.inertia / b.mass, rtol=1e-14)
    np.testing.assert_array_equal(a.center_of_mass, b.center_of_mass)
    assert b.mass == pytest.approx(100.0 * a.volume)
    b.vertices += 1.0                       # a caller mutating the arrays of a reused body
    c = ElasticBody(v, f, mass=2.0)
    np.testing.assert_array_equal(c.vertices, a.vertices)
    assert len(mesh_module._SOLIDS) >= 1
    holed = f.copy()
    holed[0] = holed[1]                                   # same shapes, a repeated face
    with pytest.raises(MeshError):
        ElasticBody(v, holed, mass=1.0)
    moved = v * 2.0
    assert ElasticBody(moved, f, mass=1.0).volume == pytest.approx(8.0 * a.volume)
