"""RIGID vs PAPER: seconds to simulate a bouncing 10242-vertex icosphere on a plane floor.

The same launch under both contact models (3 s, several contacts, mu = 0.5 for RIGID);
min and median of 3 runs each, and their ratio (the RIGID model should stay within 1.5x
of PAPER). Prints one JSON object. Run: ``.venv/bin/python bench/bench_models.py``.
"""

import json
import os
import platform
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from elastic_anim.dynamics import ContactParams, PlaneCollider, simulate  # noqa: E402
from elastic_anim.mesh import ElasticBody, icosphere  # noqa: E402

SUBDIVISIONS = 5            # 10242 vertices
DURATION = 3.0
REPEATS = 3


def run(body, model: str) -> dict:
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        traj = simulate(body, [PlaneCollider()], (0, 0, -9.81), position=[0, 0, 1.5],
                        velocity=[1.0, 0.0, 0.0], contact=ContactParams(2.5e5, 0.2, friction=0.5),
                        duration=DURATION, contact_model=model)
        times.append(time.perf_counter() - t0)
    steps = sum(len(p.t) for p in traj.phases if hasattr(p, "t"))
    return {"model": model, "contacts": len(traj.contacts), "contact_steps": steps,
            "min_s": round(min(times), 4), "median_s": round(statistics.median(times), 4)}


if __name__ == "__main__":
    v, f = icosphere(0.5, SUBDIVISIONS)
    body = ElasticBody(v, f, mass=1.0)
    rigid, paper = run(body, "rigid"), run(body, "paper")
    print(json.dumps({"benchmark": "contact_models", "vertices": len(v), "duration_s": DURATION,
                      "machine": platform.machine(), "cpus": os.cpu_count(),
                      "results": [rigid, paper],
                      "rigid_over_paper_min": round(rigid["min_s"] / paper["min_s"], 3),
                      "rigid_over_paper_median": round(rigid["median_s"] / paper["median_s"], 3)},
                     indent=1))
