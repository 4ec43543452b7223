#!/usr/bin/env python3
"""Where Blender's primitives end when thrown forward at the extension's Blender defaults.

Runs the engine (RIGID, the default model) on Blender's own cube, cylinder, cone and torus
(built with bpy, 1 kg, kappa 1e4, the damping R and friction mu of ``ui/fields.py``, read
from its source so no add-on is registered), thrown along +x from several heights (centre
of the body, m) and speeds (m/s), 3 s (72 frames at 24 fps) on the floor z = 0. Prints JSON:
per shape and throw the final x and the smallest x (m); ``backwards`` lists the throws whose
body fell behind its start by more than 1 mm.

    .venv/bin/python bench/bench_throws.py [--damping R] [--friction MU]
"""

import argparse
import ast
import itertools
import json
import os
import sys

import numpy as np

import bpy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from elastic_anim.dynamics import ContactParams, PlaneCollider, simulate  # noqa: E402
from elastic_anim.mesh import ElasticBody  # noqa: E402

SHAPES = ("cube", "cylinder", "cone", "torus")
HEIGHTS = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)
SPEEDS = (1.0, 2.0, 4.0)
KAPPA = 1.0e4
SECONDS = 3.0


def blender_defaults() -> dict:
    """``DAMPING_DEFAULT`` and ``FRICTION_DEFAULT`` from ui/fields.py (plain constants)."""
    tree = ast.parse(open(os.path.join(ROOT, "ui", "fields.py")).read())
    out = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            if node.targets[0].id in ("DAMPING_DEFAULT", "FRICTION_DEFAULT"):
                out[node.targets[0].id] = ast.literal_eval(node.value)
    return out


def primitive(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n,3) m and triangles (m,3) of Blender's primitive ``name`` at its defaults."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    getattr(bpy.ops.mesh, f"primitive_{name}_add")()
    mesh = bpy.context.active_object.data
    mesh.calc_loop_triangles()
    return (np.array([v.co for v in mesh.vertices]), np.array([t.vertices for t in mesh.loop_triangles]))


def main() -> None:
    defaults = blender_defaults()
    ap = argparse.ArgumentParser()
    ap.add_argument("--damping", type=float, default=defaults["DAMPING_DEFAULT"])
    ap.add_argument("--friction", type=float, default=defaults["FRICTION_DEFAULT"])
    args = ap.parse_args()
    contact = ContactParams(KAPPA, args.damping, friction=args.friction)
    result = {"damping": args.damping, "friction": args.friction, "kappa": KAPPA, "seconds": SECONDS,
              "throws": {}, "backwards": []}
    for name in SHAPES:
        v, f = primitive(name)
        rows = []
        for height, speed in itertools.product(HEIGHTS, SPEEDS):
            traj = simulate(ElasticBody(v, f, mass=1.0), [PlaneCollider((0, 0, 0), (0, 0, 1))],
                            position=(0, 0, height), velocity=(speed, 0, 0), contact=contact,
                            duration=SECONDS)
            x = traj.sample(np.linspace(0.0, SECONDS, 73))[0][:, 0]
            rows.append({"height": height, "speed": speed, "x_end": round(float(x[-1]), 3),
                         "x_min": round(float(x.min()), 4)})
            if x.min() < -1e-3:
                result["backwards"].append([name, height, speed])
        result["throws"][name] = rows
    print(json.dumps(result))


if __name__ == "__main__":
    main()
