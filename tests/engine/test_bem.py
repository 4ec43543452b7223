"""BEM elastostatics against closed-form solutions on icospheres (162 and 642 nodes).

The error measures are those of ``bench/bench_bem.py`` (see its ``definitions``); the bounds
are about 1.2-1.3 times the errors measured with the current quadrature, so a regression of
the accuracy fails here. Measured at 642 nodes (and 2562 in the bench):

=====================  ========  ========  ========  ========
measure                nu = 0    0.3       0.49      0.499
=====================  ========  ========  ========  ========
strain_dirichlet       0.0068    0.0066    0.0128    0.122
strain_neumann         0.0020    0.0021    0.0156    0.151
strain_dirichlet_dev   0.0076    0.0078    0.0082    0.0082
strain_neumann_dev     0.0022    0.0020    0.0018    0.0018
pressure_neumann_pR_E  0.0016    0.0009    0.0008    0.0008
pressure_dirichlet     0.0067    0.0064    0.0130    0.122
=====================  ========  ========  ========  ========

Near nu = 0.5 the volumetric measures lose a factor ~1/(1 - 2 nu) (continuous linear
tractions cannot carry the face-wise constant pressure of a faceted surface, and the
single layer is nearly singular on the pressure mode); they still converge (2562 nodes:
0.0165 and 0.040 at nu = 0.499) and the deviatoric ones do not degrade at all.
"""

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
NUS = (0.0, 0.3, 0.49, 0.499)
_CACHE: dict = {}

#: (162-node bound, 642-node bound) per measure and nu
BOUNDS = {
    "strain_dirichlet": {0.0: (0.019, 0.0085), 0.3: (0.018, 0.0085), 0.49: (0.12, 0.016),
                         0.499: (0.65, 0.15)},
    "strain_neumann": {0.0: (0.0082, 0.0026), 0.3: (0.0082, 0.0026), 0.49: (0.085, 0.02),
                       0.499: (0.8, 0.19)},
    "strain_dirichlet_dev": {nu: (0.023, 0.0102) for nu in NUS},
    "strain_neumann_dev": {0.0: (0.0099, 0.0028), 0.3: (0.009, 0.0025), 0.49: (0.0083, 0.0023),
                           0.499: (0.0083, 0.0023)},
    "pressure_neumann_pR_E": {0.0: (0.0054, 0.002), 0.3: (0.0031, 0.00115),
                              0.49: (0.0043, 0.001), 0.499: (0.0043, 0.001)},
    "pressure_dirichlet": {0.0: (0.0184, 0.0084), 0.3: (0.017, 0.008), 0.49: (0.12, 0.0163),
                           0.499: (0.66, 0.153)},
}
#: measures that must meet the 1 % floor at 642 nodes, per nu
FLOOR = {0.0: tuple(BOUNDS), 0.3: tuple(BOUNDS),
         0.49: ("strain_dirichlet_dev", "strain_neumann_dev", "pressure_neumann_pR_E"),
         0.499: ("strain_dirichlet_dev", "strain_neumann_dev", "pressure_neumann_pR_E")}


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


def all_errors(bem, nu) -> dict:
    """Every measure of :data:`BOUNDS` (definitions as in bench/bench_bem.py)."""
    res = {}
    for suffix, eps in (("", EPS), ("_dev", EPS_DEV)):
        u, t = strain_field(bem, eps, nu)
        tb = bem.tractions_from_displacements(u)
        res["strain_dirichlet" + suffix] = np.abs(tb - t).max() / np.abs(t).max()
        ub = bem.displacements_from_tractions(t)
        ue = rigid_free(bem, u)
        res["strain_neumann" + suffix] = np.abs(ub - ue).max() / np.abs(ue).max()
    p = 1.0e3
    v = bem.vertices
    nrm = v / np.linalg.norm(v, axis=1, keepdims=True)
    u_exact = -p * (1 - 2 * nu) / E * v          # u_r = -p r (1 - 2 nu) / E
    u = bem.displacements_from_tractions(-p * nrm)
    res["pressure_neumann_pR_E"] = np.abs(u - u_exact).max() / (p * R / E)
    t = bem.tractions_from_displacements(u_exact)
    res["pressure_dirichlet"] = np.abs(t + p * nrm).max() / p
    return res


@pytest.fixture(scope="module", params=NUS)
def errors(request):
    """(nu, {k: {measure: error}}) for k = 2, 3 (162, 642 nodes), one nu per setup; BEMs
    other than nu = 0.3 are dropped once measured."""
    nu = request.param
    out = {}
    for k in (2, 3):
        out[k] = all_errors(sphere_bem(k, nu), nu)
        if nu != 0.3:
            del _CACHE[(k, nu)]
    return nu, out


@pytest.mark.parametrize("measure", sorted(BOUNDS))
def test_accuracy_against_closed_forms(errors, measure):
    nu, err = errors
    b162, b642 = BOUNDS[measure][nu]
    assert err[2][measure] < b162
    assert err[3][measure] < b642
    if measure in FLOOR[nu]:
        assert err[3][measure] < 0.01                     # the floor at ~600 nodes


def test_errors_shrink_under_refinement(errors):
    nu, err = errors
    for measure in BOUNDS:
        assert err[3][measure] < 0.6 * err[2][measure], measure   # measured 0.14 .. 0.47


def test_nearly_incompressible_does_not_blow_up():
    bem = sphere_bem(2, 0.4999)
    u, t = strain_field(bem, EPS, 0.4999)
    assert np.all(np.isfinite(bem.tractions_from_displacements(u)))
    assert np.all(np.isfinite(bem.displacements_from_tractions(t)))
    assert all_errors(bem, 0.4999)["strain_neumann_dev"] < 0.0083


@pytest.mark.parametrize("k", [2, 3])
def test_rigid_motions_give_zero_traction(k):
    bem = sphere_bem(k, 0.3)
    v = bem.vertices
    scale = E * 1e-3            # traction of a strain of 1e-3
    t = bem.tractions_from_displacements(np.tile([1e-3 * R, -2e-3 * R, 5e-4 * R], (len(v), 1)))
    assert np.abs(t).max() < 1e-9 * scale
    t = bem.tractions_from_displacements(np.cross([1e-3, -2e-3, 3e-3], v))
    assert np.abs(t).max() < 3e-5 * scale      # measured 8e-6 (162), 2.3e-5 (642) nodes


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


def test_assembly_workers_follow_the_idle_cores_and_change_nothing(monkeypatch):
    """A second assembly thread only for an idle core; H and G are the same bits either way."""
    from elastic_anim.bem import assemble, assembly

    monkeypatch.setattr(assembly, "WORKERS", 2)
    monkeypatch.setattr(assembly.os, "cpu_count", lambda: 2)
    counts = {}
    for load in (0.0, 0.4, 0.6, 1.5, 3.0):
        monkeypatch.setattr(assembly.os, "getloadavg", lambda load=load: (load, load, load))
        counts[load] = assembly.workers()
    assert counts == {0.0: 2, 0.4: 2, 0.6: 1, 1.5: 1, 3.0: 1}
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    monkeypatch.setattr(assembly, "workers", lambda: 1)
    one = assemble(v, f, 0.3)
    monkeypatch.setattr(assembly, "workers", lambda: 2)
    two = assemble(v, f, 0.3)
    assert all(np.array_equal(a, b) for a, b in zip(one, two))
