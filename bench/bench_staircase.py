"""A 2562-vertex ball bouncing down a ~10k-triangle staircase mesh (RIGID model, mu = 0).

Wall time of the simulation, its contacts (which tread each lands on) and the mesh clips
it evaluated (every pose of every ``MeshClip.integrals`` call) per second. Prints one JSON
object; needs manifold3d (test-only dependency) to build the staircase. Run:
``.venv/bin/python bench/bench_staircase.py``.
"""

import json
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

# the same ~10k-triangle staircase as the mesh-collider bench (tread k at z = (k + 1) RISE
# over x in [k DEPTH, (k + 1) DEPTH], rising along +x)
from bench_mesh_collider import DEPTH, RISE, STEPS, staircase  # noqa: E402

from elastic_anim.dynamics import ContactParams, MeshCollider, simulate  # noqa: E402
from elastic_anim.dynamics.mesh_clip import MeshClip  # noqa: E402
from elastic_anim.mesh import ElasticBody, icosphere  # noqa: E402

RADIUS = 0.1
DURATION = 1.2


def main() -> dict:
    stairs = staircase()
    collider = MeshCollider(stairs.vertices, stairs.faces)
    v, f = icosphere(RADIUS, 4)
    body = ElasticBody(v, f, mass=1.0)
    counted = {"calls": 0, "poses": 0}
    original = MeshClip.integrals

    def integrals(self, rotation, position):
        counted["calls"] += 1
        counted["poses"] += len(np.asarray(position).reshape(-1, 3))
        return original(self, rotation, position)

    MeshClip.integrals = integrals
    start = [STEPS * DEPTH - 0.12, 0.0, STEPS * RISE + RADIUS + 0.05]
    t0 = time.perf_counter()
    traj = simulate(body, [collider], (0, 0, -9.81), position=start, velocity=[-1.0, 0.0, 0.0],
                    contact=ContactParams(5e6, 40.0, friction=0.0), duration=DURATION)
    wall = time.perf_counter() - t0
    MeshClip.integrals = original
    low = float(body.local_vertices[:, 2].min())
    treads = [int(np.floor((c.start_position[0]) / DEPTH)) for c in traj.contacts]
    heights = [round(float(c.start_position[2] + low), 5) for c in traj.contacts]
    return {"benchmark": "staircase", "body_vertices": len(v), "collider_triangles": len(stairs.faces),
            "duration_s": DURATION, "wall_s": round(wall, 3), "contacts": len(traj.contacts),
            "treads": treads, "contact_heights_m": heights,
            "clip_calls": counted["calls"], "clip_poses": counted["poses"],
            "clips_per_s": round(counted["poses"] / wall, 1),
            "machine": platform.machine(), "cpus": os.cpu_count()}


if __name__ == "__main__":
    print(json.dumps(main(), indent=1))
