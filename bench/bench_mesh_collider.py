"""Cost of one mesh-collider evaluation: a 2562-vertex ball on a ~10k-triangle staircase.

Per evaluation (min and median of 3 repeats of a run of poses near one contact): the
clip (volume, centroid, normal) for B = 1 and B = 9 poses, ``lowest_height`` in contact and
near it, ``clearance`` far from it, and the one-off build costs. Also the plane collider's
clip on the same ball for scale. Prints one JSON object; needs manifold3d (test-only
dependency) to build the staircase. Run: ``.venv/bin/python bench/bench_mesh_collider.py``.
"""

import json
import os
import platform
import statistics
import sys
import time

import numpy as np
import trimesh

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from elastic_anim import rotation as rot  # noqa: E402
from elastic_anim.dynamics import ClippingMesh, PlaneCollider  # noqa: E402
from elastic_anim.dynamics.mesh_collider import MeshCollider  # noqa: E402
from elastic_anim.mesh import ElasticBody, icosphere  # noqa: E402

RADIUS = 0.1
STEPS, DEPTH, RISE, WIDTH = 20, 0.3, 0.15, 1.2
TARGET_TRIANGLES = 10_000
POSES = 40
REPEATS = 3


def staircase() -> trimesh.Trimesh:
    """A closed staircase solid, uniformly subdivided to about TARGET_TRIANGLES triangles."""
    boxes = []
    for k in range(STEPS):
        b = trimesh.creation.box(extents=[DEPTH * (STEPS - k), WIDTH, RISE * (k + 1)])
        b.apply_translation([DEPTH * k + DEPTH * (STEPS - k) / 2, 0.0, RISE * (k + 1) / 2])
        boxes.append(b)
    m = trimesh.boolean.union(boxes, engine="manifold")
    v, f = m.vertices, m.faces
    while len(f) < TARGET_TRIANGLES:
        v, f = trimesh.remesh.subdivide(v, f)
    return trimesh.Trimesh(v, f)


def poses(n: int, rng, centre):
    """n nearby poses around ``centre``: (n,3,3) rotations and (n,3) positions."""
    q = rot.normalize(np.array([1.0, 0.1, 0.2, 0.05]))
    R = np.array([rot.to_matrix(rot.normalize(q + 0.02 * rng.normal(size=4))) for _ in range(n)])
    X = centre + 2e-3 * rng.normal(size=(n, 3))
    return R, X


def timed(fn, calls: int) -> dict:
    """min / median over REPEATS of the mean seconds per call of fn(i) for i < calls."""
    runs = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for i in range(calls):
            fn(i)
        runs.append((time.perf_counter() - t0) / calls)
    return {
        "min_ms": round(1e3 * min(runs), 4),
        "median_ms": round(1e3 * statistics.median(runs), 4),
    }


def main() -> dict:
    rng = np.random.default_rng(0)
    stairs = staircase()
    v, f = icosphere(RADIUS, 4)
    body = ElasticBody(v, f, mass=1.0)
    mesh = ClippingMesh(body.local_vertices, body.faces)
    t0 = time.perf_counter()
    collider = MeshCollider(stairs.vertices, stairs.faces)
    build_collider = time.perf_counter() - t0
    # on the third tread (height 3 RISE, from x = 2 DEPTH), 3 cm from its nosing, 1 cm deep
    centre = np.array([2 * DEPTH + 0.03, 0.05, 3 * RISE + RADIUS - 0.01])
    R1, X1 = poses(POSES, rng, centre)
    t0 = time.perf_counter()
    clip = collider.local(mesh, R1[0], X1[0], 0.02 * RADIUS)
    build_local = time.perf_counter() - t0
    batches = [poses(9, rng, centre) for _ in range(POSES)]
    vol, _, normal = clip.clip(R1[0], X1[0])
    out = {
        "collider_triangles": len(stairs.faces),
        "body_vertices": len(v),
        "body_faces": len(f),
        "sheets": len(collider.sheets),
        "column_faces": int(sum(s.count for s in clip.sheets)),
        "volume_fraction": vol / body.volume,
        "normal": [round(float(c), 4) for c in normal],
        "build_collider_ms": round(1e3 * build_collider, 2),
        "build_local_ms": round(1e3 * build_local, 3),
        "clip_B1": timed(lambda i: clip.clip_batch(R1[i][None], X1[i][None]), POSES),
        "clip_B9": timed(lambda i: clip.clip_batch(*batches[i]), POSES),
        "lowest_height_in_contact": timed(lambda i: clip.lowest_height(R1[i], X1[i]), POSES),
    }
    near = centre + np.array([0.0, 0.0, 0.012])
    out["lowest_height_near_clear"] = timed(lambda i: clip.lowest_height(R1[i], near), POSES)
    far = centre + np.array([-0.5, 0.0, 0.8])
    out["clearance_far"] = timed(lambda i: collider.clearance(far + 1e-3 * i, RADIUS), POSES)
    plane = PlaneCollider((0.0, 0.0, 3 * RISE))
    local = mesh.local(R1[0], X1[0], plane, 0.02 * RADIUS)
    out["plane_clip_B1_for_scale"] = timed(
        lambda i: local.clip_batch(R1[i][None], X1[i][None]), POSES
    )
    out["rebuilds"] = clip.rebuilds
    return out


if __name__ == "__main__":
    print(
        json.dumps(
            {
                "benchmark": "mesh_collider",
                "machine": platform.machine(),
                "cpus": os.cpu_count(),
                "results": main(),
            },
            indent=1,
        )
    )
