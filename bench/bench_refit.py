"""Refit seconds for 3, 6 and 12 bounces, sequential and joint, on 642- and 2562-vertex balls.

Two cases per size: reachable targets (markers of a simulation with other per-bounce
constants) and the last marker dragged 30 % farther (launch velocity and a 10 degree tilt
allowed). For the drag it also times what the artist waits for: the refit plus the rebake's
simulation sampled at every frame (24 fps), as ``elastic_anim.refit`` then
``elastic_anim.bake`` do. Timings are the minimum of ``--repeats`` runs (the machine is
shared: the minimum is the least disturbed). The simulate benchmark's numbers are included.
Prints one JSON object. Run: ``.venv/bin/python bench/bench_refit.py [--quick]``;
``--paths``: the Blender operator and the CLI paths instead (``bench_refit_paths.py``).
"""

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bench_simulate  # noqa: E402  (bench/ is on sys.path above)

from elastic_anim.dynamics import BounceModel, ContactParams, PlaneCollider, initial_state, run, simulate  # noqa: E402
from elastic_anim.mesh import ElasticBody, icosphere  # noqa: E402
from elastic_anim.refit import RefitOptions, refit, targets_from_moves  # noqa: E402

BASE = ContactParams(2.5e5, 0.3)
FPS = 24.0
SUBDIVISIONS = {642: 3, 2562: 4}        # icosphere vertices -> subdivision level
DRAG_FARTHER = 1.3                      # the dragged last marker goes 30 % farther
DRAG_TILT_DEG = 10.0                    # tilt allowed for the drag


def scenario(n_bounces: int, vertices: int = 642):
    v, f = icosphere(0.5, SUBDIVISIONS[vertices])
    model = BounceModel(ElasticBody(v, f, mass=1.0), [PlaneCollider()], (0, 0, -9.81))
    start = initial_state([0, 0, 1.5], [1.0, 0, 0], [1, 0, 0, 0], [0, 0, 0])
    long = run(model, start, BASE, [], 30.0)
    if len(long.contacts) < n_bounces + 1:
        raise SystemExit(f"scenario has only {len(long.contacts)} contacts")
    c = long.contacts[n_bounces - 1]
    duration = 0.5 * (c.end_time + long.contacts[n_bounces].start_time)
    return model, start, run(model, start, BASE, [], duration), duration


def _timed(fn, repeats: int):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _worst(res) -> float:
    return float(max(np.inf if r["error"] is None else r["error"] for r in res.residuals) / res.bounce_length)


def rebake(model, start, res, duration):
    """What the rebake does with the refit's constants: simulate from scratch, sample frames."""
    traj = simulate(model.body, model.colliders, model.gravity, position=start.x,
                    velocity=res.launch_velocity, orientation=start.q, angular_velocity=start.omega,
                    contact=BASE, segments=res.segments, air_drag=model.air_drag, duration=duration)
    frames = np.arange(0.0, duration + 1e-12, 1.0 / FPS)
    return traj.sample(frames)


def measure(n_bounces: int, mode: str, vertices: int, repeats: int) -> dict:
    model, start, original, duration = scenario(n_bounces, vertices)
    rng = np.random.default_rng(n_bounces)
    truth = [ContactParams(BASE.kappa * rng.uniform(0.7, 1.4), rng.uniform(0.1, 0.6)) for _ in range(n_bounces)]
    source = run(model, start, BASE, truth, duration)
    targets = {}
    for k in source.contacts[:n_bounces]:
        targets[("start", k.index)] = k.start_position
        if k.end_time is not None:
            targets[("end", k.index)] = k.end_position
    reach_s, res = _timed(lambda: refit(model, start, BASE, [], duration, original, targets,
                                        RefitOptions(mode=mode)), repeats)

    last = original.contacts[-1]
    farther = last.end_position.copy()
    farther[0] = start.x[0] + DRAG_FARTHER * (farther[0] - start.x[0])
    moved = {("end", last.index): farther}
    opts = RefitOptions(mode=mode, fit_launch_velocity=True, max_deflection_deg=DRAG_TILT_DEG)
    drag_targets = targets_from_moves(original, moved, fit_launch_velocity=True)
    drag_s, res2 = _timed(lambda: refit(model, start, BASE, [], duration, original, drag_targets, opts),
                          repeats)

    def refit_and_rebake():
        r = refit(model, start, BASE, [], duration, original, drag_targets, opts)
        rebake(model, start, r, duration)
        return r

    both_s, _ = _timed(refit_and_rebake, repeats)
    rebake_s, _ = _timed(lambda: rebake(model, start, res2, duration), repeats)
    return {"vertices": vertices, "bounces": n_bounces, "mode": mode,
            "reachable_seconds": round(reach_s, 3),
            "reachable_max_error_per_bounce": _worst(res), "reachable_mode_used": res.mode,
            "drag30_seconds": round(drag_s, 3),
            "drag30_refit_rebake_seconds": round(both_s, 3),
            "drag30_rebake_only_seconds": round(rebake_s, 3),
            "drag30_max_error_per_bounce": _worst(res2),
            "drag30_unreachable": len(res2.messages), "drag30_iterations": res2.iterations}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="6 bounces, 642 vertices only")
    parser.add_argument("--vertices", type=int, nargs="*", default=[642, 2562])
    parser.add_argument("--bounces", type=int, nargs="*", default=[3, 6, 12])
    parser.add_argument("--paths", action="store_true",
                        help="only what the artist and the CLI wait for (bench_refit_paths.py): the "
                             "Blender operator (bpy, installed zip) and the CLI (process start included)")
    args = parser.parse_args()
    if args.paths:
        import bench_refit_paths
        print(json.dumps({"benchmark": "refit_paths", "repeats": args.repeats, "load": os.getloadavg(),
                          "results": [bench_refit_paths.cli(args.repeats),
                                      bench_refit_paths.operator(args.repeats)]}, indent=1))
        return
    vertices, bounces = (args.vertices, args.bounces) if not args.quick else ([642], [6])
    out = [measure(n, m, nv, args.repeats) for nv in vertices for n in bounces
           for m in ("sequential", "joint")]
    sim = [bench_simulate.run(SUBDIVISIONS[nv], args.repeats) for nv in vertices]
    print(json.dumps({"benchmark": "refit", "machine": platform.machine(), "cpus": os.cpu_count(),
                      "repeats": args.repeats, "fps": FPS, "results": out,
                      "simulate_10s": sim}, indent=1))


if __name__ == "__main__":
    main()
