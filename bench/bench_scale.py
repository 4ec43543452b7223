"""Scale benchmark of the engine side of a squash bake: a ~100k-vertex non-convex mesh.

Prints one JSON object to stdout. Run: ``python bench/bench_scale.py [--quick | --rigid |
--ball]`` from the repo root (``--quick``: only the main case, no scaling runs; ``--rigid``:
only the rigid simulation of the main case, 98306 vertices and 1000 frames, 3 times: min and
median, with the BLAS libraries and their thread counts, ``elastic_anim.blas``; ``--ball``:
the rigid simulation of bench_bake.py's scene in the engine, a 10242-vertex icosphere of
radius 1 m and 1 kg dropped from 2 m at 1.5 m/s, 250 frames, with the Blender defaults kappa
1e4, R 5, mu 0.1 and with kappa 5e4, R 2, 3 times each). Every run's seconds are listed: the
first simulation of a mesh prepares its clip data (``clip_cache``), later ones (a rebake with
new constants) reuse it.

The mesh is a bumpy, dented blob (non-convex, star-shaped): a cube subdivided 7 times (98306
vertices, 196608 triangles) pushed onto a sphere of radius 1 m with radial bumps and a
dent. The work mirrors the bake (``operators/pipeline.py`` + ``operators/shape_keys.py``)
without Blender: the rigid simulation (``elastic_anim.dynamics.simulate``) of 1000 frames at 24 fps
with the add-on's defaults (1 kg, kappa 1e4, R 1, E 1e5 Pa, nu 0.45, 800 BEM nodes), the
proxy (``build_proxy``), the precompute (``Squash``: compliance, cold, no disk cache, and the
interpolation matrix), ``Squash.frames`` at every frame, and the float32 shape-key offsets.
The Blender write (``foreach_set``) is measured elsewhere.

Scaling: render vertices (6146, 24578, 98306: subdivision 5, 6, 7), frames (250, 500,
1000, the first frames of the same trajectory) and proxy nodes (400, 800, 1600).
Times are single runs (a full run takes minutes; the machine is shared, so they are noisy);
``ms_per_contact_frame_best_of_5`` is the best of 5 timed slices of 20 contact frames
(``frames_ms_per_contact_frame``: the whole frames stage over its contact frames).
Memory: ``ru_maxrss_mb`` (process peak so far, after each stage) and, in
``main_traced_memory``, the tracemalloc peak of each squash stage of the main case, from a
second run of those stages (numpy reports its buffers to tracemalloc; tracing slows the
per-frame work by several ms, so no timing is taken with it on).
"""

from __future__ import annotations

import gc
import json
import os
import platform
import resource
import sys
import time
import tracemalloc

import numpy as np
import trimesh

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from elastic_anim.bem import Squash, build_proxy, clear_memory_cache, interpolation_matrix  # noqa: E402
from elastic_anim.dynamics import ContactParams, PlaneCollider, simulate  # noqa: E402
from elastic_anim.mesh import ElasticBody  # noqa: E402

FPS = 24.0
RADIUS = 1.0
YOUNGS, NU = 1.0e5, 0.45
CONTACT = ContactParams(1.0e4, 1.0)
FLOOR = PlaneCollider()


def log(msg: str) -> None:
    print(f"bench_scale: {msg}", file=sys.stderr, flush=True)


def rss_mb() -> float:
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)


def blob(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed, non-convex blob: subdivided cube on a bumpy sphere of radius ~1 m."""
    m = trimesh.creation.box()
    for _ in range(subdivisions):
        m = m.subdivide()
    v = np.asarray(m.vertices, dtype=np.float64)
    d = v / np.linalg.norm(v, axis=1, keepdims=True)
    r = RADIUS * (1.0 + 0.25 * d[:, 0] * d[:, 1] + 0.05 * np.sin(5.0 * d[:, 1])
                  - 0.18 * np.exp(-((d[:, 2] - 0.7) ** 2 + d[:, 0] ** 2) / 0.08))
    return d * r[:, None], np.asarray(m.faces, dtype=np.int64)


class Stage:
    """Times a block; optionally records the tracemalloc peak inside it."""

    def __init__(self, record: dict, name: str):
        self.record, self.name = record, name

    def __enter__(self):
        if tracemalloc.is_tracing():
            tracemalloc.reset_peak()
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.record[self.name + "_s"] = round(time.perf_counter() - self.t0, 3)
        if tracemalloc.is_tracing():
            self.record[self.name + "_traced_peak_mb"] = round(
                tracemalloc.get_traced_memory()[1] / 2 ** 20, 1)
        self.record[self.name + "_ru_maxrss_mb"] = rss_mb()
        return False


def run_simulation(body: ElasticBody, frames: int):
    times = np.arange(frames) / FPS
    traj = simulate(body, [FLOOR], position=body.center_of_mass + [0.0, 0.0, 2.0],
                    velocity=[1.5, 0.0, 0.0], angular_velocity=[0.0, 1.0, 0.5],
                    contact=CONTACT, duration=float(times[-1]))
    return traj, times


def frame_ms(sq: Squash, traj, times) -> float:
    """Best of 5 slices of 20 contact frames: ms per contact frame of Squash.displacement."""
    pos, ori, contact = traj.sample(times)
    idx = np.flatnonzero(contact)
    if len(idx) == 0:
        return float("nan")
    best = np.inf
    out = np.empty((len(sq.render_local), 3))
    for s in range(5):
        sl = idx[(s * len(idx)) // 5:][:20]
        t0 = time.perf_counter()
        for i in sl:
            sq.displacement(pos[i], ori[i], out=out)
        best = min(best, (time.perf_counter() - t0) / len(sl))
    return round(1e3 * best, 3)


def squash_case(body, traj, times, budget: int, proxy=None, record=None,
                offsets: bool = True) -> tuple:
    """Proxy, cold precompute, frames and (optionally) offsets for one (mesh, budget).

    Returns (record, proxy)."""
    rec = {} if record is None else record
    if proxy is None:
        with Stage(rec, "proxy"):
            proxy = build_proxy(body.vertices, body.faces, budget)
    clear_memory_cache()
    with Stage(rec, "precompute"):
        sq = Squash(body, [FLOOR], youngs_modulus=YOUNGS, poisson_ratio=NU,
                    node_budget=budget, cache_dir=None, proxy=proxy)
    t0 = time.perf_counter()
    interpolation_matrix(sq.proxy_local + body.center_of_mass, sq.proxy_faces, body.vertices)
    rec["precompute_of_which_interpolation_matrix_s"] = round(time.perf_counter() - t0, 3)
    rec["proxy_nodes"] = sq.proxy_nodes
    with Stage(rec, "frames"):      # float32, as operators/shape_keys.compute asks for
        idx, disp = sq.frames(traj, times, dtype=np.float32)
    rec["frames"] = len(times)
    rec["contact_frames"] = int(len(idx))
    rec["frames_ms_per_contact_frame"] = round(1e3 * rec["frames_s"] / max(1, len(idx)), 3)
    if offsets:
        with Stage(rec, "offsets"):     # to mesh-local in place, frame by frame, as the bake
            to_local = np.eye(3)
            for frame in disp:
                frame[...] = frame.astype(np.float64) @ to_local
        rec["offsets_mb"] = round(disp.nbytes / 2 ** 20, 1)
    rec["displacements_mb"] = round(disp.nbytes / 2 ** 20, 1)
    rec["max_displacement_m"] = round(float(np.abs(disp).max()) if len(disp) else 0.0, 4)
    del disp
    gc.collect()
    rec["ms_per_contact_frame_best_of_5"] = frame_ms(sq, traj, times)
    rec["peak_pressure_pa"] = round(sq.peak_pressure, 1)
    return rec, proxy


def main_case(out: dict) -> tuple:
    """The main case: 98306 vertices, 1000 frames, budget 800 (into ``out["main"]``, and
    its tracemalloc peaks into ``out["main_traced_memory"]``). Returns (body, traj, times,
    proxy, record)."""
    main_rec = {}
    with Stage(main_rec, "mesh"):
        v, f = blob(7)
    with Stage(main_rec, "body"):
        body = ElasticBody(v, f, mass=1.0)
    main_rec["render_vertices"], main_rec["render_faces"] = len(v), len(f)
    with Stage(main_rec, "simulate"):
        traj, times = run_simulation(body, 1000)
    log(f"simulate {main_rec['simulate_s']} s")
    _, main_proxy = squash_case(body, traj, times, 800, record=main_rec)
    log("main case done")
    # the same squash stages again with tracemalloc on (it slows numpy-heavy Python code
    # by several ms per frame, so the timings above are taken without it)
    mem = {}
    tracemalloc.start()
    squash_case(body, traj, times, 800, proxy=main_proxy, record=mem)
    tracemalloc.stop()
    out["main_traced_memory"] = {k: v for k, v in mem.items() if k.endswith("traced_peak_mb")}
    log("traced memory done")
    main_rec["total_engine_s"] = round(sum(main_rec[k] for k in (
        "body_s", "simulate_s", "proxy_s", "precompute_s", "frames_s", "offsets_s")), 3)
    out["main"] = main_rec
    return body, traj, times, main_proxy, main_rec


def scaling_frames(body, traj, times, main_proxy, main_rec) -> list:
    """Frames 250, 500 (prefixes of the same trajectory, same proxy), 1000 (main)."""
    by_frames = []
    for k in (250, 500):
        rec = {"frames": k}
        sq = Squash(body, [FLOOR], youngs_modulus=YOUNGS, poisson_ratio=NU, proxy=main_proxy)
        with Stage(rec, "frames"):
            idx, disp = sq.frames(traj, times[:k])
        rec["contact_frames"] = int(len(idx))
        rec["displacements_mb"] = round(disp.nbytes / 2 ** 20, 1)
        del disp, sq
        gc.collect()
        by_frames.append(rec)
    by_frames.append({k: main_rec[k] for k in ("frames", "frames_s", "contact_frames",
                                               "displacements_mb")})
    log("frames scaling done")
    return by_frames


def scaling_nodes(body, traj, times, main_rec) -> list:
    """Proxy nodes 400, 800 (the main case), 1600."""
    by_nodes = []
    for budget in (400, 1600):
        rec = {"node_budget": budget}
        squash_case(body, traj, times, budget, record=rec, offsets=False)
        by_nodes.append(rec)
        log(f"proxy budget {budget} done")
        gc.collect()
    by_nodes.insert(1, {"node_budget": 800, **{k: main_rec[k] for k in main_rec if k in (
        "proxy_s", "precompute_s", "proxy_nodes", "frames_s",
        "contact_frames", "frames_ms_per_contact_frame", "ms_per_contact_frame_best_of_5")}})
    return by_nodes


def scaling_vertices(main_rec) -> list:
    """Render vertices 6146, 24578 (own simulation each), 98306 (the main case)."""
    by_verts = []
    for sub in (5, 6):
        rec = {}
        v, f = blob(sub)
        body_k = ElasticBody(v, f, mass=1.0)
        rec["render_vertices"] = len(v)
        with Stage(rec, "simulate"):
            traj_k, times_k = run_simulation(body_k, 1000)
        squash_case(body_k, traj_k, times_k, 800, record=rec)
        log(f"{len(v)} vertices done")
        by_verts.append({k: rec[k] for k in (
            "render_vertices", "simulate_s", "proxy_s", "precompute_s", "frames_s",
            "contact_frames", "frames_ms_per_contact_frame",
            "ms_per_contact_frame_best_of_5", "offsets_s", "displacements_mb")})
        del traj_k, body_k
        gc.collect()
    by_verts.append({k: main_rec[k] for k in by_verts[0]})
    return by_verts


def rigid_only() -> dict:
    """The rigid simulation of the main case once untimed (``first_run_s``: in a fresh
    process it also loads or compiles the numba loops), then 3 times (wall and process CPU
    seconds, min and median of those three)."""
    from elastic_anim import blas

    v, f = blob(7)
    body = ElasticBody(v, f, mass=1.0)
    t0 = time.perf_counter()
    run_simulation(body, 1000)
    first = time.perf_counter() - t0
    log(f"first simulate {first:.2f} s")
    runs, cpu = [], []
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        traj, _ = run_simulation(body, 1000)
        runs.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        log(f"simulate {runs[-1]:.2f} s")
    in_order = [round(r, 3) for r in runs]
    runs.sort()
    cpu.sort()
    return {"render_vertices": len(v), "render_faces": len(f), "frames": 1000,
            "contacts": len(traj.contacts), "first_run_s": round(first, 3), "simulate_runs_s": in_order,
            "simulate_s_min_median": [round(runs[0], 3), round(runs[1], 3)],
            "simulate_cpu_s_min_median": [round(cpu[0], 3), round(cpu[1], 3)], "blas": blas.info()}


def ball_only() -> dict:
    """The 10242-vertex ball of bench_bake.py's scene, 250 frames, two sets of constants, 3
    runs each (wall seconds, in order)."""
    from elastic_anim.mesh import icosphere

    v, f = icosphere(RADIUS, 5)
    body = ElasticBody(v, f, mass=1.0)
    duration = 249.0 / FPS
    out = {"render_vertices": len(v), "render_faces": len(f), "frames": 250}
    for kappa, damping in ((1.0e4, 5.0), (5.0e4, 2.0)):
        runs = []
        for _ in range(3):
            t0 = time.perf_counter()
            traj = simulate(body, [FLOOR], position=body.center_of_mass + [0.0, 0.0, 2.0],
                            velocity=[1.5, 0.0, 0.0], duration=duration,
                            contact=ContactParams(kappa, damping, friction=0.1))
            runs.append(round(time.perf_counter() - t0, 3))
        ordered = sorted(runs)
        out[f"kappa_{kappa:g}_R_{damping:g}"] = {"contacts": len(traj.contacts), "runs_s": runs,
                                                 "min_median_s": [ordered[0], ordered[1]]}
        log(f"kappa {kappa:g} R {damping:g}: {runs}")
    return out


def main() -> None:
    quick = "--quick" in sys.argv[1:]
    if "--rigid" in sys.argv[1:] or "--ball" in sys.argv[1:]:
        load_before = os.getloadavg()[0]
        out = {"rigid" if "--rigid" in sys.argv[1:] else "ball":
               rigid_only() if "--rigid" in sys.argv[1:] else ball_only(),
               "machine": {"python": platform.python_version(), "numpy": np.__version__,
                           "cpus": os.cpu_count(), "load_average_1min_before_after":
                           [round(load_before, 2), round(os.getloadavg()[0], 2)]}}
        print(json.dumps(out, indent=1))
        return
    t_all = time.perf_counter()
    load_before = os.getloadavg()[0]
    out = {}
    body, traj, times, main_proxy, main_rec = main_case(out)
    if not quick:
        out["scaling_frames"] = scaling_frames(body, traj, times, main_proxy, main_rec)
        out["scaling_proxy_nodes"] = scaling_nodes(body, traj, times, main_rec)
        del traj, body
        gc.collect()
        out["scaling_render_vertices"] = scaling_vertices(main_rec)
    out["peak_ru_maxrss_mb"] = rss_mb()
    out["machine"] = {"python": platform.python_version(), "numpy": np.__version__,
                      "cpus": os.cpu_count(),
                      "load_average_1min_before_after": [round(load_before, 2),
                                                         round(os.getloadavg()[0], 2)],
                      "total_s": round(time.perf_counter() - t_all, 1)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
