"""The BEM on faceted bodies: tractions that jump across sharp edges and corners.

The patch test: u = eps x is an exact elastic field on any body; its tractions are sigma n,
constant on every flat face and discontinuous across edges. Measured (face-interior nodes,
max |t - sigma n| / |sigma n|), nodal layout (continuous tractions) -> traction copies:

===========================  ================  ================
body                         nu = 0.3          nu = 0.45
===========================  ================  ================
cube, 602 nodes, Dirichlet   23 % -> 0.067 %   15 % -> 0.019 %
  every copy (edges, corners)        0.41 %            0.14 %
cube, 602 nodes, Neumann (u)         0.014 %           0.019 %
L prism, 226 nodes, Dirichlet        0.076 %           0.044 %
  every copy                         0.42 %            0.30 %
===========================  ================  ================

Cube squash (unit cube pressed 0.02 onto a floor, nu = 0.49), 296 vs 602 nodes: sideways
bulge at the side-face centres 0.12 % apart (1.9 % with continuous tractions), the largest
side bulge 4.1 % (6.4 %), the top's approach 0.5 % (5.6 %).
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from shapes import voxel_surface

from elastic_anim.bem import ContactDeformer, ElastostaticBEM, assemble, clear_memory_cache

E = 2.0e6
EPS = 1e-3 * np.array([[1.0, 0.3, 0.1], [0.3, -0.5, 0.2], [0.1, 0.2, 0.7]])
CUBE = [(0, 0, 0)]
L_PRISM = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]        # an L extruded by one cell: non-convex


def stress(nu):
    lam, mu = E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))
    return lam * np.trace(EPS) * np.eye(3) + 2 * mu * EPS


def face_normal_of_copies(bem):
    """Exact normal of each traction copy: its faces are coplanar on these bodies."""
    f = bem.faces
    cr = np.cross(bem.vertices[f[:, 1]] - bem.vertices[f[:, 0]],
                  bem.vertices[f[:, 2]] - bem.vertices[f[:, 0]])
    nrm = cr / np.linalg.norm(cr, axis=1, keepdims=True)
    out = np.zeros((bem.m, 3))
    out[bem.layout.corner_copy.ravel()] = np.repeat(nrm, 3, axis=0)
    return out


def rel_error(a, b):
    return np.linalg.norm(a - b, axis=1) / np.linalg.norm(b, axis=1)


_BEMS: dict = {}


def body_bem(cells, k, nu):
    key = (tuple(cells), k, nu)
    if key not in _BEMS:
        v, f = voxel_surface(cells, k)
        _BEMS[key] = ElastostaticBEM(v, f, E, nu)
    return _BEMS[key]


@pytest.mark.parametrize("nu", [0.3, 0.45])
@pytest.mark.parametrize("cells, k, bound", [(CUBE, 10, 0.02), (L_PRISM, 4, 0.02)])
def test_patch_test_dirichlet(cells, k, nu, bound):
    bem = body_bem(cells, k, nu)
    sig = stress(nu)
    nrm = face_normal_of_copies(bem)
    u = bem.vertices @ EPS.T
    copies = bem.copy_tractions_from_displacements(u)
    exact = nrm @ sig.T
    whole = np.bincount(bem.layout.vertex)[:bem.n] == 1         # face-interior vertices
    t = bem.tractions_from_displacements(u)                     # public, per vertex
    assert rel_error(t[whole], exact[:bem.n][whole]).max() < bound   # measured < 0.08 %
    assert rel_error(copies, exact).max() < 0.01                # edges, corners: < 0.42 %
    # the nodal layout (continuous tractions) fails the same test
    if cells == CUBE:
        h, g = assemble(bem.vertices, bem.faces, nu)
        tn = E * np.linalg.solve(g, h @ u.ravel()).reshape(-1, 3)
        assert rel_error(tn[whole], exact[:bem.n][whole]).max() > 0.1   # measured 15-23 %


@pytest.mark.parametrize("nu", [0.3, 0.45])
def test_patch_test_neumann_and_compliance(nu):
    bem = body_bem(CUBE, 10, nu)
    t = face_normal_of_copies(bem) @ stress(nu).T               # (m, 3): per copy
    u = bem.displacements_from_tractions(t)
    exact = bem.body.remove_rigid((bem.vertices @ EPS.T).ravel()).reshape(-1, 3)
    assert np.abs(u - exact).max() < 0.02 * np.abs(exact).max()    # measured < 0.02 %
    # per-vertex loads: the compliance is the per-vertex map of the Neumann solve
    tv = np.where(bem.vertices[:, 2:3] < -0.3, [0.0, 0.0, 1e4], 0.0)
    uv = bem.displacements_from_tractions(tv)
    c = bem.compliance()
    assert c.shape == (3 * bem.n, 3 * bem.n)
    assert np.allclose(c @ tv.ravel() / E, uv.ravel(), rtol=0, atol=1e-9 * np.abs(uv).max())


def test_layout_of_a_cube_and_a_sphere():
    bem = body_bem(CUBE, 10, 0.3)
    counts = np.bincount(np.bincount(bem.layout.vertex))
    assert bem.n == 602 and bem.m == 602 + 108 + 2 * 8
    assert list(counts[1:]) == [486, 108, 8]                     # faces, edges, corners
    assert bem.layout.area.sum() == pytest.approx(6.0)
    t = bem.tractions_from_displacements(np.tile([1e-3, -2e-3, 5e-4], (bem.n, 1)))
    assert np.abs(t).max() < 1e-9 * E * 1e-3                    # translation: no traction
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    sphere = ElastostaticBEM(v, f, E, 0.3)
    assert sphere.m == sphere.n == len(v)                       # smooth: nothing split
    h, g = assemble(sphere.vertices, sphere.faces, 0.3)
    assert np.array_equal(h, sphere.H) and np.array_equal(g, sphere.G1)


def test_bad_tractions_are_typed_errors():
    from elastic_anim.errors import ParameterError
    bem = body_bem(CUBE, 10, 0.3)
    for shape in ((bem.n + 1, 3), (bem.m, 2)):
        with pytest.raises(ParameterError):
            bem.displacements_from_tractions(np.zeros(shape))
    bad = np.zeros((bem.m, 3))
    bad[7, 1] = np.inf
    with pytest.raises(ParameterError):
        bem.displacements_from_tractions(bad)


def squash_measures(k, nu, depth=0.02):
    v, f = voxel_surface(CUBE, k)
    cd = ContactDeformer(v, f, 1.0e6, nu)
    world = v + [0.0, 0.0, 1.0]
    floor = world[:, 2].min() + depth
    u = cd.deform(world, [0.0, 0.0, floor], [0.0, 0.0, 1.0])
    inner = np.all(np.abs(v[:, 1:]) < 0.5 - 1e-9, axis=1)
    side = (np.abs(np.abs(v[:, 0]) - 0.5) < 1e-9) & inner
    out = u[:, 0] * np.sign(v[:, 0])
    centre = side & np.all(np.abs(v[:, 1:]) < 0.5 / k + 1e-9, axis=1)
    top = np.argmin(np.linalg.norm(v - [0.0, 0.0, 0.5], axis=1))
    clear_memory_cache()
    return np.array([out[centre].mean(), out[side].max(), u[top, 2]])


def test_cube_squash_converges():
    coarse, fine = squash_measures(7, 0.49), squash_measures(10, 0.49)   # 296, 602 nodes
    assert np.all(coarse[:2] > 0) and fine[2] < 0               # bulges out, the top comes down
    assert np.abs(coarse / fine - 1).max() < 0.05               # measured 0.1, 4.1, 0.5 %


@pytest.mark.parametrize("name, copies", [("icosahedron", 60), ("box", 24)])
def test_patch_test_when_every_vertex_is_split(name, copies):
    """Coarsest polyhedra: every vertex is a corner (5 or 3 copies), no nodal collocation."""
    m = getattr(trimesh.creation, name)()
    for nu in (0.3, 0.45):
        bem = ElastostaticBEM(m.vertices, m.faces, E, nu)
        assert bem.m == copies                                   # 5 or 3 per vertex
        exact = face_normal_of_copies(bem) @ stress(nu).T
        u = bem.vertices @ EPS.T
        err = rel_error(bem.copy_tractions_from_displacements(u), exact)
        assert err.max() < 0.01                                  # measured 0.03 - 0.43 %
        ue = bem.body.remove_rigid(u.ravel()).reshape(-1, 3)
        un = bem.displacements_from_tractions(exact)
        assert np.abs(un - ue).max() < 0.01 * np.abs(ue).max()   # measured 0.03 - 0.21 %
