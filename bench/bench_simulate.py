"""Seconds to simulate 10 s of a bouncing icosphere (>= 8 contacts) at 642, 2562, 10242 vertices.

Prints one JSON object. Run: ``.venv/bin/python bench/bench_simulate.py``.
"""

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


def run(subdivisions: int, repeats: int = 3) -> dict:
    v, f = icosphere(0.5, subdivisions)
    body = ElasticBody(v, f, mass=1.0)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        traj = simulate(body, [PlaneCollider()], (0, 0, -9.81), position=[0, 0, 1.5],
                        velocity=[1.0, 0.0, 0.0], contact=ContactParams(2.5e5, 0.2), duration=10.0)
        best = min(best, time.perf_counter() - t0)
    steps = sum(len(p.t) for p in traj.phases if hasattr(p, "t"))
    return {"vertices": len(v), "contacts": len(traj.contacts), "seconds": round(best, 4),
            "contact_steps": steps}


if __name__ == "__main__":
    results = [run(s) for s in (3, 4, 5)]
    print(json.dumps({"benchmark": "simulate_10s", "machine": platform.machine(),
                      "cpus": os.cpu_count(), "rtol": 1e-6, "results": results}, indent=1))
