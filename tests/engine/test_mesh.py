import numpy as np
import pytest
import trimesh

from elastic_anim.errors import MeshError, ParameterError
from elastic_anim.mesh import ElasticBody, icosphere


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
