"""Benchmark of the BEM: accuracy against closed forms, Hertz contact, and speed.

Prints one JSON object to stdout. Run: ``python bench/bench_bem.py [--quick | --faceted]``
from the repo root (``--quick`` skips the 2562-node runs, about a minute instead of four;
``--faceted`` prints only the ``faceted`` and ``volume`` sections, about a minute).

* ``accuracy``: icospheres of radius R = 0.5 with 162, 642 and 2562 nodes, for
  nu = 0, 0.3, 0.49, 0.499 (see ``definitions`` in the output for every error measure).
* ``hertz``: the 642- and 2562-node icosphere pressed onto a plane (ContactDeformer, nu = 0.3):
  contact radius and approach against Hertz theory.
* ``performance``: precompute (cold, no cache: assembly and LU) of proxies of 400, 800 and
  1600 nodes built from a 10242-vertex icosphere, the compliance rows of the nodes the
  deepest press reaches, ms per contact frame of ContactDeformer.deform and of
  Squash.displacement. Times are the minimum over ``repeats`` runs (the machine is shared).
* ``faceted``: the patch test (u = eps x, t = sigma n) on a 602-node cube and a 226-node L
  prism with continuous tractions (the nodal layout) and with traction copies; the cube's
  squash at 296 and 602 nodes (nu = 0.49).
* ``volume``: the 642-node ball (nu = 0.49) pressed by 0.1 .. 0.5 R, volume change of the
  linear squash and after ``keep_volume``.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time

import numpy as np
import trimesh

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
# the faceted test bodies (unions of unit cubes) are the tests' own, not a second copy
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "engine"))

from shapes import voxel_surface  # noqa: E402

from elastic_anim.bem import (  # noqa: E402
    ContactDeformer,
    ElastostaticBEM,
    Squash,
    assemble,
    build_proxy,
    clear_memory_cache,
    keep_volume,
)
from elastic_anim.dynamics import PlaneCollider  # noqa: E402
from elastic_anim.mesh import ElasticBody  # noqa: E402

E = 2.0e6
R = 0.5
EPS = 1e-3 * np.array([[1.0, 0.3, 0.1], [0.3, -0.5, 0.2], [0.1, 0.2, 0.7]])
EPS_DEV = EPS - np.trace(EPS) / 3.0 * np.eye(3)
NUS = (0.0, 0.3, 0.49, 0.499)

DEFINITIONS = {
    "strain_dirichlet": "u = eps x prescribed; max_i |t_i - sigma n_i| / max_i |sigma n_i| "
                        "(n_i the exact sphere normal at node i)",
    "strain_neumann": "t = sigma n prescribed; max_i |u_i - u_exact_i| / max_i |u_exact_i|, "
                      "u_exact = eps x with its rigid part removed as the solver does",
    "*_dev": "the same with the deviatoric part of eps (no volume change)",
    "pressure_neumann_pR_E": "t = -p n; max |u - u_exact| / (p R / E), u_exact = "
                             "-p (1 - 2 nu) x / E (u_r = -p r (1 - 2 nu) / E)",
    "pressure_neumann_ur": "the same error / |u_r(R)| = p R (1 - 2 nu) / E",
    "pressure_dirichlet": "u = u_exact prescribed; max |t + p n| / p",
    "rigid_translation": "u = (1, -2, 0.5) 1e-3 R; max |t| / (E 1e-3)",
    "rigid_rotation": "u = (1, -2, 3) 1e-3 x x; max |t| / (E 1e-3)",
    "hertz": "ball R = 0.5, E = 1 MPa, nu = 0.3 pressed by depth d (rigid approach of the "
             "centre of mass, which the inertia-relief squash keeps fixed). F = sum of nodal "
             "area x pressure; a_hertz = (3 F R / (4 E*))^(1/3), E* = E / (1 - nu^2). "
             "a_area = sqrt(contact nodal area / pi); a_mid = mean of the largest contact-node "
             "radius and the smallest free-node radius below the equator. d_hertz = "
             "a_hertz^2 / R is the approach of points far away in a half-space; the centre "
             "of a ball is only R away and moves by ~F (3 - 2 nu) / (4 pi mu R) in the "
             "Boussinesq solution, so d_hertz_centre = d_hertz - that is the Hertz "
             "prediction of our d.",
}


def _round(x: float) -> float:
    return float(f"{x:.3g}")


def sphere(k: int) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=k, radius=R)


def lame(nu: float) -> tuple[float, float]:
    return E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))


def accuracy_errors(bem: ElastostaticBEM, nu: float) -> dict:
    """Every error measure of ``DEFINITIONS`` for one BEM (E = E, radius R)."""
    v = bem.vertices
    nrm = v / np.linalg.norm(v, axis=1, keepdims=True)
    lam, mu = lame(nu)
    res = {}
    for suffix, eps in (("", EPS), ("_dev", EPS_DEV)):
        sig = lam * np.trace(eps) * np.eye(3) + 2 * mu * eps
        u, t = v @ eps.T, nrm @ sig.T
        tb = bem.tractions_from_displacements(u)
        res["strain_dirichlet" + suffix] = np.abs(tb - t).max() / np.abs(t).max()
        ub = bem.displacements_from_tractions(t)
        ue = bem.body.remove_rigid(u.ravel()).reshape(-1, 3)
        res["strain_neumann" + suffix] = np.abs(ub - ue).max() / np.abs(ue).max()
    p = 1.0e3
    ue = -p * (1 - 2 * nu) / E * v
    ub = bem.displacements_from_tractions(-p * nrm)
    err = np.abs(ub - ue).max()
    res["pressure_neumann_pR_E"] = err / (p * R / E)
    res["pressure_neumann_ur"] = err / (p * R * (1 - 2 * nu) / E)
    res["pressure_dirichlet"] = np.abs(bem.tractions_from_displacements(ue) + p * nrm).max() / p
    scale = E * 1e-3
    tt = bem.tractions_from_displacements(np.tile([1e-3 * R, -2e-3 * R, 5e-4 * R], (len(v), 1)))
    res["rigid_translation"] = np.abs(tt).max() / scale
    tr = bem.tractions_from_displacements(np.cross([1e-3, -2e-3, 3e-3], v))
    res["rigid_rotation"] = np.abs(tr).max() / scale
    return {key: _round(val) for key, val in res.items()}


def accuracy(levels) -> dict:
    out = {}
    for k in levels:
        m = sphere(k)
        for nu in NUS:
            t0 = time.perf_counter()
            bem = ElastostaticBEM(m.vertices, m.faces, E, nu)
            t_asm = time.perf_counter() - t0
            row = accuracy_errors(bem, nu)
            row["assembly_s"] = round(t_asm, 3)
            out.setdefault(str(len(m.vertices)), {})[str(nu)] = row
            del bem
    return out


def hertz_measure(cd: ContactDeformer, depth: float, nu: float, youngs: float) -> dict:
    """Press ``cd`` (vertices centred on the ball centre) by ``depth`` onto z = const."""
    world = cd.vertices + [0.0, 0.0, 1.0]
    floor = world[:, 2].min() + depth
    cd.deform(world, [0.0, 0.0, floor], [0.0, 0.0, 1.0])
    cn = cd.contact_nodes
    force = float((cd.body.nodal_area * cd.pressures).sum())
    es = youngs / (1 - nu ** 2)
    mu = youngs / (2 * (1 + nu))
    radius = np.abs(cd.vertices[:, 2]).max()
    a_h = (3 * force * radius / (4 * es)) ** (1 / 3)
    d_h = a_h ** 2 / radius
    d_centre = d_h - force * (3 - 2 * nu) / (4 * np.pi * mu * radius)
    r = np.linalg.norm(cd.vertices[:, :2], axis=1)
    lower = np.flatnonzero(cd.vertices[:, 2] < 0)
    free = np.setdiff1d(lower, cn)
    a_max = r[cn].max()
    a_mid = 0.5 * (a_max + r[free].min())
    a_area = np.sqrt(cd.body.nodal_area[cn].sum() / np.pi)
    return {"depth": depth, "contact_nodes": int(len(cn)), "force_N": _round(force),
            "force_over_hertz_from_depth": _round(force / (4 / 3 * es * np.sqrt(radius)
                                                           * depth ** 1.5)),
            "a_hertz": _round(a_h), "a_area": _round(a_area), "a_mid": _round(a_mid),
            "a_max_contact_node": _round(a_max),
            "a_area_rel_err": _round(a_area / a_h - 1), "a_mid_rel_err": _round(a_mid / a_h - 1),
            "d_hertz": _round(d_h), "d_hertz_rel_err": _round(d_h / depth - 1),
            "d_hertz_centre": _round(d_centre),
            "d_hertz_centre_rel_err": _round(d_centre / depth - 1)}


def hertz(levels, depths=(0.02, 0.04, 0.06, 0.08), nu: float = 0.3) -> dict:
    out = {}
    for k in levels:
        m = sphere(k)
        clear_memory_cache()
        t0 = time.perf_counter()
        cd = ContactDeformer(m.vertices, m.faces, 1.0e6, nu)
        pre = time.perf_counter() - t0
        out[str(len(m.vertices))] = {"precompute_s": round(pre, 3),
                                     "presses": [hertz_measure(cd, d, nu, 1.0e6) for d in depths]}
        del cd
        clear_memory_cache()
    return out


def bench(budget: int, fine: trimesh.Trimesh, frames: int = 20, repeats: int = 3) -> dict:
    pv, pf = build_proxy(fine.vertices, fine.faces, node_budget=budget)
    pv = pv - trimesh.Trimesh(pv, pf, process=False).center_mass
    t_assembly, t_pre = [], []
    for _ in range(repeats):                 # best of `repeats`: the machine is shared
        t0 = time.perf_counter()
        assemble(pv, pf, 0.45)
        t_assembly.append(time.perf_counter() - t0)
        clear_memory_cache()
        t0 = time.perf_counter()
        cd = ContactDeformer(pv, pf, 1.0e6, 0.45)
        t_pre.append(time.perf_counter() - t0)
    world = pv + [0.0, 0.0, 2.0]
    low = world[:, 2].min()
    depths = np.linspace(0.002, 0.1, frames)
    # the compliance rows of the nodes the deepest press reaches (a bake solves those of
    # its contact frames at once before the first); timed apart from the frames
    t0 = time.perf_counter()
    cd.prefetch(np.flatnonzero(world[:, 2] < low + depths[-1]))
    t_rows = time.perf_counter() - t0
    cd.deform(world, [0, 0, low + depths[0]], [0, 0, 1])           # warm-up
    means, maxes, contacts = [], [], []
    for _ in range(3):
        times = []
        for d in depths:
            t0 = time.perf_counter()
            cd.deform(world, [0, 0, low + d], [0, 0, 1])
            times.append(time.perf_counter() - t0)
            contacts.append(len(cd.contact_nodes))
        means.append(np.mean(times))
        maxes.append(np.max(times))
    return {"nodes": len(pv), "faces": len(pf), "repeats": repeats,
            "assembly_s": round(min(t_assembly), 3),
            "precompute_s": round(min(t_pre), 3),
            "precompute_s_all": [round(t, 3) for t in t_pre],
            "compliance_rows_s": round(t_rows, 3), "compliance_row_nodes": int(cd.compliance.known.sum()),
            "ms_per_contact_frame": round(1e3 * float(min(means)), 3),
            "max_ms_per_contact_frame": round(1e3 * float(min(maxes)), 3),
            "mean_contact_nodes": round(float(np.mean(contacts)), 1)}


def squash_frame_ms(fine: trimesh.Trimesh, budget: int = 800, frames: int = 20) -> dict:
    """Squash.displacement (proxy deform + interpolation + clamping) on the fine mesh."""
    body = ElasticBody(fine.vertices, fine.faces, mass=1.0)
    floor = PlaneCollider()
    sq = Squash(body, [floor], poisson_ratio=0.45, node_budget=budget)
    radius = body.bounding_radius
    depths = np.linspace(0.004, 0.2, frames) * radius
    q = np.array([0.9, 0.1, 0.3, 0.2])
    q /= np.linalg.norm(q)
    means = []
    for _ in range(3):
        times = []
        for d in depths:
            x = [0.1, 0.2, radius - d]
            t0 = time.perf_counter()
            sq.displacement(x, q)
            times.append(time.perf_counter() - t0)
        means.append(np.mean(times))
    return {"render_vertices": len(fine.vertices), "proxy_nodes": sq.proxy_nodes,
            "ms_per_contact_frame": round(1e3 * float(min(means)), 3)}


def patch_errors(v, f, nu) -> dict:
    """Patch-test errors max |t - sigma n| / |sigma n| (face-interior nodes, every copy) and
    the Neumann error max |u - u_exact| / max |u_exact|, nodal layout vs traction copies."""
    lam, mu = lame(nu)
    sig = lam * np.trace(EPS) * np.eye(3) + 2 * mu * EPS
    t0 = time.perf_counter()
    bem = ElastostaticBEM(v, f, E, nu)
    t_asm = time.perf_counter() - t0
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    nrm = np.zeros((bem.m, 3))
    nrm[bem.layout.corner_copy.ravel()] = np.repeat(cr / np.linalg.norm(cr, axis=1)[:, None], 3, 0)
    exact = nrm @ sig.T
    u = v @ EPS.T
    whole = np.bincount(bem.layout.vertex)[:bem.n] == 1
    err = np.linalg.norm(bem.copy_tractions_from_displacements(u) - exact, axis=1) \
        / np.linalg.norm(exact, axis=1)
    h, g = assemble(bem.vertices, bem.faces, nu)
    tn = E * np.linalg.solve(g, h @ u.ravel()).reshape(-1, 3)
    err_n = np.linalg.norm(tn - exact[:bem.n], axis=1) / np.linalg.norm(exact[:bem.n], axis=1)
    ue = bem.body.remove_rigid(u.ravel()).reshape(-1, 3)
    un = bem.displacements_from_tractions(exact)
    return {"nodes": bem.n, "traction_copies": bem.m, "assembly_s": round(t_asm, 3),
            "dirichlet_face_interior_nodal_layout": _round(err_n[whole].max()),
            "dirichlet_face_interior": _round(err[:bem.n][whole].max()),
            "dirichlet_every_copy": _round(err.max()),
            "neumann": _round(np.abs(un - ue).max() / np.abs(ue).max())}


def cube_squash(k: int, nu: float = 0.49, depth: float = 0.02) -> dict:
    """Unit cube pressed by ``depth`` on a floor: side-face centre bulge, largest side bulge,
    top approach."""
    v, f = voxel_surface([(0, 0, 0)], k)
    clear_memory_cache()
    cd = ContactDeformer(v, f, 1.0e6, nu)
    world = v + [0.0, 0.0, 1.0]
    floor = world[:, 2].min() + depth
    u = cd.deform(world, [0.0, 0.0, floor], [0.0, 0.0, 1.0])
    side = (np.abs(np.abs(v[:, 0]) - 0.5) < 1e-9) & np.all(np.abs(v[:, 1:]) < 0.5 - 1e-9, axis=1)
    out = u[:, 0] * np.sign(v[:, 0])
    centre = side & np.all(np.abs(v[:, 1:]) < 0.5 / k + 1e-9, axis=1)
    top = np.argmin(np.linalg.norm(v - [0.0, 0.0, 0.5], axis=1))
    return {"nodes": len(v), "bulge_side_centre": _round(out[centre].mean()),
            "bulge_side_max": _round(out[side].max()), "top_dz": _round(u[top, 2])}


def faceted() -> dict:
    cube = voxel_surface([(0, 0, 0)], 10)
    prism = voxel_surface([(0, 0, 0), (1, 0, 0), (0, 1, 0)], 4)
    return {"patch_cube_602": {str(nu): patch_errors(*cube, nu) for nu in (0.3, 0.45)},
            "patch_L_prism_226": {str(nu): patch_errors(*prism, nu) for nu in (0.3, 0.45)},
            "cube_squash_nu_0.49": [cube_squash(7), cube_squash(10)]}


def volume_by_depth() -> dict:
    m = sphere(3)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    clear_memory_cache()
    cd = ContactDeformer(v, f, 1.0e5, 0.49)
    v0 = m.volume
    out = {}
    for depth in (0.1, 0.2, 0.3, 0.4, 0.47, 0.5):
        floor = [0.0, 0.0, v[:, 2].min() + depth * R]
        squashed = v + cd.deform(v, floor, [0.0, 0.0, 1.0])
        t0 = time.perf_counter()
        fixed = v + keep_volume(v, f, squashed, floor, [0.0, 0.0, 1.0])
        t_fix = time.perf_counter() - t0
        out[str(depth)] = {
            "linear": _round(trimesh.Trimesh(squashed, f, process=False).volume / v0 - 1),
            "kept": _round(trimesh.Trimesh(fixed, f, process=False).volume / v0 - 1),
            "keep_volume_ms": round(1e3 * t_fix, 2)}
    return out


def main() -> None:
    if "--faceted" in sys.argv[1:]:
        print(json.dumps({"faceted": faceted(), "volume": volume_by_depth()}, indent=1))
        return
    quick = "--quick" in sys.argv[1:]
    load_before = os.getloadavg()[0]
    t_all = time.perf_counter()
    levels = (2, 3) if quick else (2, 3, 4)
    acc = accuracy(levels)
    hz = hertz((3,) if quick else (3, 4))
    fine = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    t0 = time.perf_counter()
    build_proxy(fine.vertices, fine.faces, node_budget=800)
    t_proxy = time.perf_counter() - t0
    perf = [bench(b, fine, repeats=3 if b <= 800 else 2) for b in (400, 800, 1600)]
    sq = squash_frame_ms(fine)
    icos = sphere(3)
    t642 = []
    for _ in range(3):
        t0 = time.perf_counter()
        bem = ElastostaticBEM(icos.vertices, icos.faces, 1.0e6, 0.3)
        bem.compliance()
        t642.append(time.perf_counter() - t0)
    machine = {"python": platform.python_version(), "numpy": np.__version__,
               "cpus": os.cpu_count(),
               "load_average_1min_before_after": [round(load_before, 2),
                                                  round(os.getloadavg()[0], 2)],
               "total_s": round(time.perf_counter() - t_all, 1)}
    print(json.dumps({"machine": machine, "definitions": DEFINITIONS,
                      "accuracy": acc, "hertz": hz, "faceted": faceted(),
                      "volume": volume_by_depth(),
                      "performance": {"proxy_build_10242_to_800_s": round(t_proxy, 3),
                                      "icosphere_642_bem_plus_compliance_s": round(min(t642), 3),
                                      "proxies": perf, "squash_displacement": sq}},
                     indent=1))


if __name__ == "__main__":
    main()
