"""Benchmark of the BEM squash: precompute time per proxy size and time per contact frame.

Prints one JSON object to stdout. Run: ``python bench/bench_bem.py`` from the repo root.
Proxies are built from a 10242-vertex icosphere with budgets 400, 800 and 1600.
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

from elastic_anim.bem import ContactDeformer, build_proxy  # noqa: E402
from elastic_anim.bem import cache as bem_cache  # noqa: E402
from elastic_anim.bem.assembly import assemble  # noqa: E402
from elastic_anim.bem.solver import ElastostaticBEM  # noqa: E402


def bench(budget: int, fine: trimesh.Trimesh, frames: int = 20, repeats: int = 2) -> dict:
    pv, pf = build_proxy(fine.vertices, fine.faces, node_budget=budget)
    pv = pv - trimesh.Trimesh(pv, pf, process=False).center_mass
    t_assembly, t_pre = [], []
    for _ in range(repeats):                 # best of `repeats`: the machine is shared
        t0 = time.perf_counter()
        assemble(pv, pf, 0.45)
        t_assembly.append(time.perf_counter() - t0)
        bem_cache.clear_memory_cache()
        t0 = time.perf_counter()
        cd = ContactDeformer(pv, pf, 1.0e6, 0.45)
        t_pre.append(time.perf_counter() - t0)
    t_assembly, t_pre = min(t_assembly), min(t_pre)
    world = pv + [0.0, 0.0, 2.0]
    low = world[:, 2].min()
    depths = np.linspace(0.002, 0.1, frames)
    cd.deform(world, [0, 0, low + depths[0]], [0, 0, 1])           # warm-up
    contacts, times = [], []
    for d in depths:
        t0 = time.perf_counter()
        cd.deform(world, [0, 0, low + d], [0, 0, 1])
        times.append(time.perf_counter() - t0)
        contacts.append(len(cd.contact_nodes))
    return {"nodes": len(pv), "faces": len(pf), "assembly_s": round(t_assembly, 3),
            "precompute_s": round(t_pre, 3),
            "ms_per_contact_frame": round(1e3 * float(np.mean(times)), 3),
            "max_ms_per_contact_frame": round(1e3 * float(np.max(times)), 3),
            "mean_contact_nodes": round(float(np.mean(contacts)), 1)}


def main() -> None:
    fine = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    t0 = time.perf_counter()
    build_proxy(fine.vertices, fine.faces, node_budget=800)
    t_proxy = time.perf_counter() - t0
    load_before = os.getloadavg()[0]
    results = [bench(b, fine, repeats=2 if b <= 800 else 1) for b in (400, 800, 1600)]
    icos = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    t0 = time.perf_counter()
    bem = ElastostaticBEM(icos.vertices, icos.faces, 1.0e6, 0.3)
    bem.compliance()
    t_642 = time.perf_counter() - t0
    machine = {"python": platform.python_version(), "cpus": os.cpu_count(),
               "load_average_1min_before_after": [round(load_before, 2),
                                                  round(os.getloadavg()[0], 2)]}
    print(json.dumps({"machine": machine,
                      "proxy_build_10242_to_800_s": round(t_proxy, 3),
                      "icosphere_642_precompute_s": round(t_642, 3),
                      "proxies": results}, indent=2))


if __name__ == "__main__":
    main()
