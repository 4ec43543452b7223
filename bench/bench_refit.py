"""Refit seconds for 3, 6 and 12 bounces, sequential and joint, on 642- and 2562-vertex balls.

Two cases per size: reachable targets (markers of a simulation with other per-bounce
constants) and the last marker dragged 30 % farther (launch velocity and a 10 degree tilt
allowed). For the drag it also times what the artist waits for: the refit plus the rebake's
simulation sampled at every frame (24 fps), as ``elastic_anim.refit`` then
``elastic_anim.bake`` do. Timings are the minimum of ``--repeats`` runs (the machine is
shared: the minimum is the least disturbed). The simulate benchmark's numbers are included.
Prints one JSON object. Run: ``.venv/bin/python bench/bench_refit.py [--quick]``;
``--paths``: what the artist and the command line wait for instead, min and median of
``--repeats``:

* operator: in bpy (the installed zip, as the Blender tests), a Blender icosphere of 2562
  vertices (radius 0.5) launched at 1 m/s, 6 bounces, squash on, the default AUTO mode; every
  marker moved to where other per-bounce constants put them (reachable), then
  ``bpy.ops.elastic_anim.refit()`` timed (refit + rebake + squash, the squash caches warm from
  the first bake; each repeat starts from Reset Parameters), and its CPU seconds;
  then the artist's drags (``DRAGS_M``): only the last end marker moved 5 cm, and 2 m (out
  of reach), each ``refit()`` timed the same way; ``--accuracy DRAFT`` sets the object's
  Accuracy to Draft first (default Final);
* cli: ``python -m elastic_anim refit`` in a fresh process (its start included) on the
  5-bounce, 642-vertex scene with every marker of another simulation as a target.
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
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


# ------------------------------------------------- the operator and CLI paths (--paths)

CONSTANTS = (2.5e5, 0.3)               # kappa N/m^3, R N s/m of the scene
#: The operator's drags of the last end marker (m along x): a small one and one far out of reach.
DRAGS_M = (0.05, 2.0)
TRUTH = [(1.6e5, 0.5), (3.2e5, 0.2), (2.0e5, 0.45), (2.9e5, 0.25), (1.8e5, 0.35), (2.6e5, 0.3)]


def stats(xs) -> dict:
    return {"min": round(float(np.min(xs)), 3), "median": round(float(np.median(xs)), 3),
            "all": [round(float(x), 3) for x in xs]}


def operator_worker(repeats: int, subdivisions: int, bounces: int, accuracy: str = "FINAL") -> dict:
    """Runs inside bpy (see ``operator``); ``accuracy``: ``Object.elastic_anim.accuracy``."""
    import importlib
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    import bpy

    import extension_zip
    extension_zip.install(extension_zip.ensure_built(stdout=subprocess.DEVNULL))

    def mod(name):
        return importlib.import_module(extension_zip.MODULE + "." + name)

    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    sc = bpy.context.scene
    sc.render.fps, sc.frame_start, sc.frame_end = 24, 1, 400
    bpy.ops.mesh.primitive_ico_sphere_add(radius=0.5, subdivisions=subdivisions, location=(0, 0, 1.5))
    obj = bpy.context.active_object
    obj.name = "Ball"
    s = obj.elastic_anim
    s.initial_velocity = (1.0, 0.0, 0.0)
    s.kappa, s.damping = CONSTANTS
    s.auto_refit = False
    s.accuracy = accuracy
    inputs = mod("operators.gather.inputs").gather(bpy.context, obj)
    eng = mod("elastic_anim")
    model, start = mod("operators.refit.run").engine_setup(inputs)
    long = eng.dynamics.run(model, start, inputs.contact, [], inputs.duration)
    c = long.contacts[bounces - 1]
    end_t = 0.5 * (c.end_time + long.contacts[bounces].start_time)
    sc.frame_end = 1 + int(end_t * 24)
    t0 = time.perf_counter()
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    first_bake = time.perf_counter() - t0
    inputs = mod("operators.gather.inputs").gather(bpy.context, obj)
    truth = [eng.dynamics.ContactParams(k, r) for k, r in TRUTH[:bounces]]
    other = eng.dynamics.run(model, start, inputs.contact, truth, inputs.duration)
    goal = {m.key: m.position for m in eng.refit.extract_markers(other) if m.kind != "launch"}
    walls, cpus, engine, rebake, worst = [], [], [], [], []
    for _ in range(repeats):
        bpy.ops.elastic_anim.reset_parameters(object_name="Ball")
        bpy.ops.elastic_anim.reset_markers(object_name="Ball")
        found = mod("operators.markers.objects").find_markers(obj)
        for key, pos in goal.items():
            if key in found:
                found[key].location = tuple(pos)
        bpy.context.view_layer.update()
        w0, c0 = time.perf_counter(), time.process_time()
        assert bpy.ops.elastic_anim.refit(object_name="Ball") == {'FINISHED'}
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
        res = mod("operators.refit.run").last_result("Ball")
        engine.append(res.seconds)
        rebake.append(walls[-1] - res.seconds)
        errs = [r["error"] for r in res.residuals if r["error"] is not None]
        worst.append(max(errs) / res.bounce_length)
    out = {"path": "operator", "blender": bpy.app.version_string, "accuracy": accuracy,
           "vertices": len(obj.data.vertices),
           "bounces": len(res.segments), "deform": bool(s.deform), "mode": res.mode,
           "first_bake_seconds": round(first_bake, 3), "refit_and_rebake_seconds": stats(walls),
           "cpu_seconds": stats(cpus), "engine_refit_seconds": stats(engine),
           "rest_seconds": stats(rebake), "max_error_per_bounce": float(max(worst))}
    out["drags"] = [drag_case(mod, obj, dx, repeats) for dx in DRAGS_M]
    return out


def drag_case(mod, obj, dx: float, repeats: int) -> dict:
    """The artist's drag: only the last end marker moved ``dx`` m along x from where the bake
    put it (the others relocated by the refit), ``refit()`` timed (refit + rebake + squash)."""
    import bpy
    walls, cpus, engine, worst, unreached, modes = [], [], [], [], [], []
    for _ in range(repeats):
        bpy.ops.elastic_anim.reset_parameters(object_name=obj.name)
        bpy.ops.elastic_anim.reset_markers(object_name=obj.name)
        found = mod("operators.markers.objects").find_markers(obj)
        last = max(j for kind, j in found if kind == "end")
        found[("end", last)].location.x += dx
        bpy.context.view_layer.update()
        w0, c0 = time.perf_counter(), time.process_time()
        assert bpy.ops.elastic_anim.refit(object_name=obj.name) == {'FINISHED'}
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
        res = mod("operators.refit.run").last_result(obj.name)
        engine.append(res.seconds)
        errs = [r["error"] for r in res.residuals if r["error"] is not None]
        worst.append(max(errs) / res.bounce_length)
        unreached.append(len(res.messages))
        modes.append(res.mode)
    return {"drag_last_end_marker_m": dx, "refit_and_rebake_seconds": stats(walls),
            "cpu_seconds": stats(cpus), "engine_refit_seconds": stats(engine),
            "max_error_per_bounce": float(max(worst)), "markers_out_of_reach": max(unreached),
            "modes": sorted(set(modes))}


def operator(repeats: int, subdivisions: int = 5, bounces: int = 6, accuracy: str = "FINAL") -> dict:
    """The operator path in a fresh bpy process with a throwaway Blender user folder."""
    with tempfile.TemporaryDirectory(prefix="ea_bench_user_") as user:
        env = dict(os.environ, BLENDER_USER_RESOURCES=user)
        p = subprocess.run([sys.executable, os.path.abspath(__file__), "--worker", str(repeats),
                            str(subdivisions), str(bounces), accuracy], env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(p.stderr[-2000:])
    return json.loads(p.stdout.strip().splitlines()[-1])


def cli(repeats: int, subdivisions: int = 3, bounces: int = 5) -> dict:
    """``python -m elastic_anim refit`` wall seconds, process start included."""
    from elastic_anim.refit import extract_markers
    v, f = icosphere(0.5, subdivisions)
    model = BounceModel(ElasticBody(v + [0, 0, 1.5], f, mass=1.0), [PlaneCollider()], (0, 0, -9.81))
    start = initial_state([0, 0, 1.5], [1.0, 0, 0], [1, 0, 0, 0], [0, 0, 0])
    long = run(model, start, ContactParams(*CONSTANTS), [], 30.0)
    c = long.contacts[bounces - 1]
    duration = 0.5 * (c.end_time + long.contacts[bounces].start_time)
    other = run(model, start, ContactParams(*CONSTANTS), [ContactParams(k, r) for k, r in TRUTH[:bounces]],
                duration)
    scene = {"version": 1, "body": {"mesh": {"primitive": "icosphere", "radius": 0.5,
                                             "subdivisions": subdivisions}, "mass": 1.0},
             "initial": {"position": [0, 0, 1.5], "velocity": [1, 0, 0]},
             "contact": {"kappa": CONSTANTS[0], "damping": CONSTANTS[1]},
             "time": {"duration": duration, "fps": 24}}
    targets = {"markers": [{"contact": m.contact, "kind": m.kind, "position": m.position.tolist()}
                           for m in extract_markers(other) if m.kind != "launch"], "mode": "auto"}
    walls = []
    # the package's bytecode first, as pip writes it at install: with PYTHONDONTWRITEBYTECODE
    # set (as on CI machines), a source checkout would otherwise compile every module per run
    subprocess.run([sys.executable, "-m", "compileall", "-q", "elastic_anim"], check=True, cwd=ROOT)
    with tempfile.TemporaryDirectory(prefix="ea_bench_cli_") as d:
        for name, data in (("scene.json", scene), ("targets.json", targets)):
            with open(os.path.join(d, name), "w") as fh:
                json.dump(data, fh)
        cmd = [sys.executable, "-m", "elastic_anim", "refit", os.path.join(d, "scene.json"),
               "--targets", os.path.join(d, "targets.json"), "-o", os.path.join(d, "out.json")]
        for _ in range(repeats):
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True)
            walls.append(time.perf_counter() - t0)
        with open(os.path.join(d, "out.json")) as fh:
            out = json.load(fh)
    errs = [r["error"] for r in out["residuals"] if r["error"] is not None]
    return {"path": "cli", "vertices": len(v), "bounces": bounces, "mode": out["fit"]["mode"],
            "wall_seconds_with_process_start": stats(walls),
            "engine_refit_seconds": round(out["fit"]["seconds"], 3),
            "max_error_m": float(max(errs))}


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":       # inside bpy (``operator``)
        print(json.dumps(operator_worker(*map(int, sys.argv[2:5]), accuracy=sys.argv[5])))
        return
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="6 bounces, 642 vertices only")
    parser.add_argument("--vertices", type=int, nargs="*", default=[642, 2562])
    parser.add_argument("--bounces", type=int, nargs="*", default=[3, 6, 12])
    parser.add_argument("--paths", action="store_true",
                        help="only what the artist and the CLI wait for: the Blender operator (bpy, "
                             "installed zip) and the CLI (process start included)")
    parser.add_argument("--only", choices=("cli", "operator"), help="with --paths: one path only")
    parser.add_argument("--accuracy", choices=("FINAL", "DRAFT"), default="FINAL",
                        help="with --paths: the operator's Accuracy setting")
    args = parser.parse_args()
    if args.paths:
        paths = {"cli": cli, "operator": operator}
        chosen = [args.only] if args.only else list(paths)
        load = os.getloadavg()
        results = [paths[name](args.repeats, accuracy=args.accuracy) if name == "operator"
                   else paths[name](args.repeats) for name in chosen]
        print(json.dumps({"benchmark": "refit_paths", "repeats": args.repeats, "load_before": load,
                          "load_after": os.getloadavg(), "results": results}, indent=1))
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
