"""Refit seconds for 3, 6 and 12 bounces, sequential and joint, on a 642-vertex ball.

Two cases per size: reachable targets (markers of a simulation with other per-bounce
constants) and the last marker dragged 30 % farther (launch velocity and a 10 degree tilt
allowed). Prints one JSON object. Run: ``.venv/bin/python bench/bench_refit.py``.
"""

import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from elastic_anim.contact import PlaneCollider  # noqa: E402
from elastic_anim.dynamics import BounceModel, ContactParams  # noqa: E402
from elastic_anim.mesh import ElasticBody, icosphere  # noqa: E402
from elastic_anim.refit import RefitOptions, refit, targets_from_moves  # noqa: E402
from elastic_anim.simulate import initial_state, run  # noqa: E402

BASE = ContactParams(2.5e5, 0.3)


def scenario(n_bounces: int):
    v, f = icosphere(0.5, 3)
    model = BounceModel(ElasticBody(v, f, mass=1.0), [PlaneCollider()], (0, 0, -9.81))
    start = initial_state([0, 0, 1.5], [1.0, 0, 0], [1, 0, 0, 0], [0, 0, 0])
    long = run(model, start, BASE, [], 30.0)
    if len(long.contacts) < n_bounces + 1:
        raise SystemExit(f"scenario has only {len(long.contacts)} contacts")
    c = long.contacts[n_bounces - 1]
    duration = 0.5 * (c.end_time + long.contacts[n_bounces].start_time)
    return model, start, run(model, start, BASE, [], duration), duration


def measure(n_bounces: int, mode: str) -> dict:
    model, start, original, duration = scenario(n_bounces)
    rng = np.random.default_rng(n_bounces)
    truth = [ContactParams(BASE.kappa * rng.uniform(0.7, 1.4), rng.uniform(0.1, 0.6)) for _ in range(n_bounces)]
    source = run(model, start, BASE, truth, duration)
    targets = {}
    for k in source.contacts[:n_bounces]:
        targets[("start", k.index)] = k.start_position
        if k.end_time is not None:
            targets[("end", k.index)] = k.end_position
    t0 = time.perf_counter()
    res = refit(model, start, BASE, [], duration, original, targets, RefitOptions(mode=mode))
    reach_s = time.perf_counter() - t0
    reach_err = max(np.inf if r["error"] is None else r["error"] for r in res.residuals) / res.bounce_length

    last = original.contacts[-1]
    farther = last.end_position.copy()
    farther[0] = start.x[0] + 1.3 * (farther[0] - start.x[0])      # 30 % farther from the launch
    moved = {("end", last.index): farther}
    opts = RefitOptions(mode=mode, fit_launch_velocity=True, max_deflection_deg=10.0)
    targets = targets_from_moves(original, moved, fit_launch_velocity=True)
    t0 = time.perf_counter()
    res2 = refit(model, start, BASE, [], duration, original, targets, opts)
    drag_s = time.perf_counter() - t0
    return {"bounces": n_bounces, "mode": mode, "reachable_seconds": round(reach_s, 3),
            "reachable_max_error_per_bounce": float(reach_err), "reachable_mode_used": res.mode,
            "drag30_seconds": round(drag_s, 3),
            "drag30_max_error_per_bounce": float(max(np.inf if r["error"] is None else r["error"] for r in res2.residuals) / res2.bounce_length),
            "drag30_unreachable": len(res2.messages)}


if __name__ == "__main__":
    out = [measure(n, m) for n in (3, 6, 12) for m in ("sequential", "joint")]
    print(json.dumps({"benchmark": "refit", "vertices": 642, "results": out}, indent=1))
