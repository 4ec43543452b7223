"""Seconds to simulate 10 s of a bouncing icosphere (>= 8 contacts) at 642, 2562, 10242 vertices.

Per size: min and median wall seconds of ``--repeats`` runs, the accepted contact steps and
the force law's evaluations (``ContactPhase.evaluations``: the integration's cost, which the
machine's load does not change). ``--rtol``: the contact tolerance (default: the engine's).
Prints one JSON object. Run: ``.venv/bin/python bench/bench_simulate.py [--rtol 1e-6]``.
"""

import argparse
import inspect
import json
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from elastic_anim.dynamics import (
    ContactParams,  # noqa: E402
    PlaneCollider,  # noqa: E402
    simulate,  # noqa: E402
)
from elastic_anim.mesh import ElasticBody, icosphere  # noqa: E402


def run(subdivisions: int, repeats: int = 3, rtol: float | None = None) -> dict:
    """One size: {"vertices", "contacts", "seconds" (min), "median_seconds", "contact_steps",
    "evaluations"}; ``rtol`` None is the engine's default."""
    v, f = icosphere(0.5, subdivisions)
    body = ElasticBody(v, f, mass=1.0)
    walls = []
    kw = {} if rtol is None else {"rtol": rtol}
    for _ in range(repeats):
        t0 = time.perf_counter()
        traj = simulate(body, [PlaneCollider()], (0, 0, -9.81), position=[0, 0, 1.5],
                        velocity=[1.0, 0.0, 0.0], contact=ContactParams(2.5e5, 0.2), duration=10.0, **kw)
        walls.append(time.perf_counter() - t0)
    contacts = [p for p in traj.phases if hasattr(p, "t")]
    return {"vertices": len(v), "contacts": len(traj.contacts), "seconds": round(min(walls), 4),
            "median_seconds": round(float(np.median(walls)), 4),
            "contact_steps": sum(len(p.t) for p in contacts),
            "evaluations": sum(p.evaluations for p in contacts)}


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--rtol", type=float, default=None, help="contact tolerance (default: the engine's)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    rtol = args.rtol if args.rtol is not None else inspect.signature(simulate).parameters["rtol"].default
    results = [run(s, args.repeats, args.rtol) for s in (3, 4, 5)]
    print(json.dumps({"benchmark": "simulate_10s", "machine": platform.machine(),
                      "cpus": os.cpu_count(), "load": os.getloadavg(), "rtol": rtol,
                      "repeats": args.repeats, "results": results}, indent=1))
