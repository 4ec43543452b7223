"""BEM proxy construction (decimation / refinement) and vertex interpolation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from elastic_anim.bem import build_proxy, closest_point_barycentric, interpolation_matrix, triangle_quality
from elastic_anim.errors import MeshError, ParameterError


def check_closed_manifold(v, f):
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.all(counts == 2)
    assert len(np.unique(f)) == len(v)
    return m


@pytest.fixture(scope="module")
def fine_sphere():
    return trimesh.creation.icosphere(subdivisions=5, radius=0.5)


@pytest.fixture(scope="module")
def sphere_proxy(fine_sphere):
    return build_proxy(fine_sphere.vertices, fine_sphere.faces, node_budget=800)


def test_fine_sphere_proxy_size_and_closed(fine_sphere, sphere_proxy):
    pv, pf = sphere_proxy
    assert len(fine_sphere.vertices) == 10242
    assert 600 <= len(pv) <= 1000
    m = check_closed_manifold(pv, pf)
    assert m.euler_number == 2
    assert abs(m.volume / fine_sphere.volume - 1) < 0.01
    assert triangle_quality(pv, pf).min() > 0.3
    r = np.linalg.norm(pv, axis=1)
    assert np.abs(r - 0.5).max() < 0.01


def test_non_convex_proxy_keeps_shape():
    torus = trimesh.creation.torus(1.0, 0.3, major_sections=96, minor_sections=48)
    pv, pf = build_proxy(torus.vertices, torus.faces, node_budget=600)
    assert 450 <= len(pv) <= 600
    m = check_closed_manifold(pv, pf)
    assert m.euler_number == 0                          # still a torus, no sphere fallback
    assert abs(m.volume / torus.volume - 1) < 0.02
    # every proxy vertex is close to the original surface (tube radius 0.3 around the ring)
    ring = np.hypot(pv[:, 0], pv[:, 1])
    tube = np.hypot(ring - 1.0, pv[:, 2])
    assert np.abs(tube - 0.3).max() < 0.02


def test_small_good_mesh_is_its_own_proxy():
    m = trimesh.creation.icosphere(subdivisions=3)
    pv, pf = build_proxy(m.vertices, m.faces, node_budget=800)
    assert np.array_equal(pv, m.vertices) and np.array_equal(pf, m.faces)


def test_coarse_or_skinny_mesh_is_refined():
    box = trimesh.creation.box(extents=(1.0, 2.0, 0.5))
    pv, pf = build_proxy(box.vertices, box.faces, node_budget=400)
    assert 100 <= len(pv) <= 400
    m = check_closed_manifold(pv, pf)
    assert abs(m.volume - 1.0) < 1e-6
    cyl = trimesh.creation.cylinder(radius=0.3, height=2.0, sections=16)
    pv, pf = build_proxy(cyl.vertices, cyl.faces, node_budget=400)
    check_closed_manifold(pv, pf)
    assert triangle_quality(pv, pf).min() > 0.2


def test_proxy_validation():
    m = trimesh.creation.icosphere(subdivisions=1)
    with pytest.raises(ParameterError):
        build_proxy(m.vertices, m.faces, node_budget=5)
    with pytest.raises(MeshError):
        build_proxy(m.vertices, m.faces[2:], node_budget=100)


def test_interpolation_rows_and_linear_fields(fine_sphere, sphere_proxy):
    pv, pf = sphere_proxy
    w = interpolation_matrix(pv, pf, fine_sphere.vertices)
    assert w.shape == (len(fine_sphere.vertices), len(pv))
    assert np.allclose(np.asarray(w.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    assert w.data.min() >= -1e-12
    # points on the proxy surface: linear fields are reproduced exactly
    rng = np.random.default_rng(0)
    face = rng.integers(0, len(pf), 2000)
    b = rng.dirichlet(np.ones(3), 2000)
    pts = np.einsum("pa,pad->pd", b, pv[pf[face]])
    wp = interpolation_matrix(pv, pf, pts)
    a = np.array([[0.3, -1.0, 2.0], [0.5, 0.1, -0.7], [1.1, 0.0, 0.4]])
    field = pv @ a.T + [0.1, 0.2, 0.3]
    assert np.abs(wp @ field - (pts @ a.T + [0.1, 0.2, 0.3])).max() < 1e-12
    # render vertices land on the proxy surface near themselves
    assert np.abs(w @ pv - fine_sphere.vertices).max() < 0.01


def test_interpolation_validation(sphere_proxy):
    pv, pf = sphere_proxy
    with pytest.raises(ParameterError):
        interpolation_matrix(pv, pf, np.zeros((3, 2)))
    with pytest.raises(ParameterError):
        interpolation_matrix(pv, pf, np.full((2, 3), np.nan))


def test_loose_vertices_are_dropped_from_the_proxy():
    m = trimesh.creation.icosphere(subdivisions=2)
    v = np.concatenate([m.vertices, [[5.0, 5.0, 5.0]]])
    pv, pf = build_proxy(v, m.faces, node_budget=400)
    assert np.array_equal(pv, m.vertices)
    check_closed_manifold(pv, pf)


def test_closest_point_is_closest():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    coords = st.floats(-2.0, 2.0, allow_nan=False)
    point = st.tuples(coords, coords, coords)

    @settings(max_examples=60, deadline=None)
    @given(st.tuples(point, point, point, point))
    def check(pts):
        a, b, c, p = (np.array(x, float)[None] for x in pts)
        if np.linalg.norm(np.cross(b - a, c - a)) < 1e-3:
            return
        bc = closest_point_barycentric(p, a, b, c)[0]
        assert np.all(bc >= -1e-9) and abs(bc.sum() - 1) < 1e-12
        q = bc[0] * a[0] + bc[1] * b[0] + bc[2] * c[0]
        g = np.linspace(0, 1, 41)
        u, v = np.meshgrid(g, g)
        keep = u + v <= 1
        samples = a[0] + u[keep, None] * (b - a)[0] + v[keep, None] * (c - a)[0]
        assert np.linalg.norm(q - p[0]) <= np.linalg.norm(samples - p[0], axis=1).min() + 1e-9

    check()


def test_uv_sphere_with_pole_slivers_reaches_the_budget():
    """A UV sphere: hundreds of needle triangles meet at each pole; collapses there improve
    the slivers and must not be blocked (they once kept 3 % of the poles' vertices)."""
    m = trimesh.creation.uv_sphere(radius=1.0, count=[60, 120])
    assert triangle_quality(m.vertices, m.faces).min() < 0.05
    pv, pf = build_proxy(m.vertices, m.faces, node_budget=400)
    assert len(pv) <= 400 * 1.05
    check_closed_manifold(pv, pf)
    assert np.abs(np.linalg.norm(pv, axis=1) - 1.0).max() < 0.02
    assert np.median(triangle_quality(pv, pf)) > 0.7
