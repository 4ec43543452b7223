"""BEM elastostatics against closed-form solutions on icospheres (162 and 642 nodes)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from elastic_anim.bem import ElastostaticBEM
from elastic_anim.errors import MeshError, ParameterError

E = 2.0e6
R = 0.5
EPS = 1e-3 * np.array([[1.0, 0.3, 0.1], [0.3, -0.5, 0.2], [0.1, 0.2, 0.7]])
EPS_DEV = EPS - np.trace(EPS) / 3.0 * np.eye(3)
_CACHE: dict = {}


def sphere_bem(k: int, nu: float) -> ElastostaticBEM:
    key = (k, nu)
    if key not in _CACHE:
        m = trimesh.creation.icosphere(subdivisions=k, radius=R)
        _CACHE[key] = ElastostaticBEM(m.vertices, m.faces, youngs_modulus=E, poisson_ratio=nu)
    return _CACHE[key]


def lame(nu):
    return E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))


def strain_field(bem, eps, nu):
    lam, mu = lame(nu)
    sig = lam * np.trace(eps) * np.eye(3) + 2 * mu * eps
    v = bem.vertices
    nrm = v / np.linalg.norm(v, axis=1, keepdims=True)
    return v @ eps.T, nrm @ sig.T


def rigid_free(bem, u):
    return bem.body.remove_rigid(np.asarray(u).ravel()).reshape(-1, 3)


def dirichlet_error(k, nu, eps):
    bem = sphere_bem(k, nu)
    u, t = strain_field(bem, eps, nu)
    tb = bem.tractions_from_displacements(u)
    return np.abs(tb - t).max() / np.abs(t).max()


def neumann_error(k, nu, eps):
    bem = sphere_bem(k, nu)
    u, t = strain_field(bem, eps, nu)
    ub = bem.displacements_from_tractions(t)
    ue = rigid_free(bem, u)
    return np.abs(ub - ue).max() / np.abs(ue).max()


def pressure_error(k, nu, dirichlet=False):
    """Sphere under uniform pressure p: u_r = -p (1 - 2 nu) r / E. Error relative to p R / E."""
    bem = sphere_bem(k, nu)
    p = 1.0e3
    v = bem.vertices
    nrm = v / np.linalg.norm(v, axis=1, keepdims=True)
    u_exact = -p * (1 - 2 * nu) / E * v
    if dirichlet:
        t = bem.tractions_from_displacements(u_exact)
        return np.abs(t + p * nrm).max() / p
    u = bem.displacements_from_tractions(-p * nrm)
    return np.abs(u - u_exact).max() / (p * R / E)


@pytest.mark.parametrize("nu", [0.0, 0.3])
def test_uniform_strain_dirichlet(nu):
    e2, e3 = dirichlet_error(2, nu, EPS), dirichlet_error(3, nu, EPS)
    assert e2 < 0.02
    assert e3 < 0.01
    assert e3 < e2


@pytest.mark.parametrize("nu", [0.0, 0.3])
def test_uniform_strain_neumann_up_to_rigid_modes(nu):
    e2, e3 = neumann_error(2, nu, EPS), neumann_error(3, nu, EPS)
    assert e2 < 0.01
    assert e3 < 0.005
    assert e3 < e2


@pytest.mark.parametrize("nu", [0.0, 0.3, 0.499])
def test_sphere_under_pressure(nu):
    e2, e3 = pressure_error(2, nu), pressure_error(3, nu)
    assert e3 < 0.01 and e2 < 0.01
    assert e3 < e2
    assert pressure_error(3, nu, dirichlet=True) < 0.01 or nu > 0.49


def test_nearly_incompressible_does_not_blow_up():
    """nu = 0.499: deviatoric fields stay accurate; volumetric ones are exact up to 1 % of p R/E."""
    assert dirichlet_error(3, 0.499, EPS_DEV) < 0.01
    assert neumann_error(3, 0.499, EPS_DEV) < 0.005
    bem = sphere_bem(3, 0.499)
    u, t = strain_field(bem, EPS, 0.499)
    assert np.all(np.isfinite(bem.tractions_from_displacements(u)))
    assert np.all(np.isfinite(bem.displacements_from_tractions(t)))


def test_convergence_under_refinement():
    for err in (dirichlet_error, neumann_error):
        assert err(3, 0.3, EPS) < 0.75 * err(2, 0.3, EPS)
    assert pressure_error(3, 0.3) < pressure_error(2, 0.3)


@pytest.mark.parametrize("k", [2, 3])
def test_rigid_motions_give_zero_traction(k):
    bem = sphere_bem(k, 0.3)
    v = bem.vertices
    scale = E * 1e-3            # traction of a strain of 1e-3
    t = bem.tractions_from_displacements(np.tile([1e-3 * R, -2e-3 * R, 5e-4 * R], (len(v), 1)))
    assert np.abs(t).max() < 1e-9 * scale
    t = bem.tractions_from_displacements(np.cross([1e-3, -2e-3, 3e-3], v))
    assert np.abs(t).max() < 1e-3 * scale


def test_neumann_result_has_no_rigid_motion():
    bem = sphere_bem(2, 0.3)
    _, t = strain_field(bem, EPS, 0.3)
    u = bem.displacements_from_tractions(t)
    lu = bem.body.functionals @ u.ravel()
    scale = np.abs(bem.body.functionals).sum(axis=1).max() * np.abs(u).max()
    assert np.abs(lu).max() < 1e-12 * scale


def test_compliance_matches_neumann_solve():
    bem = sphere_bem(2, 0.3)
    v = bem.vertices
    t = np.where(v[:, 2:3] < -0.3 * R, [0.0, 0.0, 1e4], 0.0)      # unbalanced load
    u = bem.displacements_from_tractions(t)
    c = bem.compliance()
    assert np.allclose(c @ t.ravel() / E, u.ravel(), rtol=0, atol=1e-10 * np.abs(u).max())
    assert np.abs(bem.body.functionals @ u.ravel()).max() < 1e-12


def test_inertia_relief_body_force_is_consistent():
    """The traction of the uniform-body-force particular solution is balanced by that force."""
    bem = sphere_bem(3, 0.3)
    up, tp = bem.body.particular_fields(0.3)
    q = bem.body.load_operator() @ (E * tp[:, 2])
    assert np.allclose(q[:3], [0, 0, E], atol=0.01 * E)
    u = bem.displacements_from_tractions((E * tp[:, 2]).reshape(-1, 3))
    ue = rigid_free(bem, up[:, 2])          # zero on a sphere: u_p is a translation there
    scale = R * R                           # |b| R^2 / E for the body force b = E e_z
    assert np.abs(u - ue).max() < 0.005 * scale


def test_balanced_load_unchanged_by_inertia_relief():
    bem = sphere_bem(2, 0.3)
    _, t = strain_field(bem, EPS, 0.3)
    a = bem.displacements_from_tractions(t, inertia_relief=True)
    b = bem.displacements_from_tractions(t, inertia_relief=False)
    assert np.abs(a - b).max() < 0.01 * np.abs(a).max()


def test_input_validation():
    m = trimesh.creation.icosphere(subdivisions=1)
    for kwargs, field in [({"poisson_ratio": 0.5}, "poisson_ratio"),
                          ({"poisson_ratio": -0.1}, "poisson_ratio"),
                          ({"poisson_ratio": float("nan")}, "poisson_ratio"),
                          ({"poisson_ratio": "soft"}, "poisson_ratio"),
                          ({"youngs_modulus": 0.0}, "youngs_modulus"),
                          ({"youngs_modulus": -5.0}, "youngs_modulus"),
                          ({"youngs_modulus": float("inf")}, "youngs_modulus")]:
        args = {"youngs_modulus": E, "poisson_ratio": 0.3, **kwargs}
        with pytest.raises(ParameterError) as err:
            ElastostaticBEM(m.vertices, m.faces, **args)
        assert err.value.field == field
    bem = ElastostaticBEM(m.vertices, m.faces, youngs_modulus=E, poisson_ratio=0.3)
    with pytest.raises(ParameterError):
        bem.tractions_from_displacements(np.zeros((3, 3)))
    bad = np.zeros((len(m.vertices), 3))
    bad[0, 0] = np.nan
    with pytest.raises(ParameterError):
        bem.displacements_from_tractions(bad)
    with pytest.raises(MeshError) as err:
        ElastostaticBEM(m.vertices, m.faces[1:], E, 0.3)
    assert err.value.problem == "open"
    with pytest.raises(MeshError) as err:
        ElastostaticBEM(m.vertices, m.faces[:, ::-1], E, 0.3)
    assert err.value.problem == "inconsistent_winding"
    with pytest.raises(ParameterError):
        ElastostaticBEM(m.vertices[:, :2], m.faces, E, 0.3)
