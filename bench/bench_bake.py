"""Full bake of a 10242-vertex icosphere (rigid bounce + BEM squash on shape keys) against
Blender's own Soft Body bake of the same mesh and frames, in one bpy process.

Prints one JSON object. Run: ``.venv/bin/python bench/bench_bake.py`` (about 2-4 minutes on
two cores). The extension is the built zip (``dist/elastic_anim-*-linux-x64.zip``, rebuilt
when older than the sources) installed into a throwaway Blender user folder, as in the tests.
The BEM caches live in that folder (``bpy.utils.extension_path_user``:
``<user>/extensions/.user/user_default/elastic_anim/cache``), so a fresh folder is a cold
cache; the in-process memory caches are emptied too for the cold runs.

"warm" is a rebake with every input of the motion unchanged (the motion is reused, the squash
caches are warm: e.g. after changing Young's modulus or baking again); "warm_kappa_changed"
changes the stiffness, so the motion is integrated again, with warm squash caches.

Options: ``--frames N`` (default 250, at 24 fps), ``--softbody-frames N`` (default 250; fewer
are extrapolated linearly to ``--frames`` and marked so), ``--subdivisions S`` (Blender's
icosphere primitive; default 6 = 10242 vertices, 5 is 2562), ``--budgets 400,800,1600``.
The machine's load average is in the JSON: on a shared machine every number scales with it.

``--scenario soft`` (``bake_soft.py``) bakes instead the soft, lively throw of ``SOFT`` (kappa 5e4 N/m^3, R 2 N s/m:
18-19 contacts and about 24 squash frames in 250 frames; both counts are in the JSON) once
(``first_bake_s``: on a fresh install it compiles the numba loops), then cold
``--runs`` times (default 3; caches emptied before each) and prints min and median of the
bake and of every stage (``ENGINE_STAGES``: proxy decimation, BEM assembly, dense solve,
interpolation, contact solves, volume keeping; plus rigid simulation and squash writing),
then rebakes after kappa or R changed (``WARM_CHANGES``: five factors each, softer and
stiffer, each from the base bake, all timed; warm squash caches; min / median), then Blender's Soft
Body of the same mesh from the same height (``--softbody-runs``, default 1).
"""

import argparse
import importlib
import json
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
import types

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tools"))
import extension_zip  # noqa: E402

USER_DIR = extension_zip.throwaway_user_folder("elastic_anim_bench_user_")  # before bpy

import numpy as np  # noqa: E402

import bpy  # noqa: E402

EXT = "bl_ext.user_default.elastic_anim"
FPS = 24


#: Modules of the installed extension the benchmarks time or read, by short name.
MODULES = {"inputs": "operators.gather.inputs", "pipeline": "operators.pipeline",
           "squash": "operators.squash.compute", "keys": "operators.squash.keys",
           "disk_cache": "operators.squash.disk_cache", "bpy_io": "operators.bpy_io",
           "bake_cache": "operators.bake.cache"}


def install():
    """Install the zip; returns (namespace of the ``MODULES``, the bundled engine package)."""
    extension_zip.install(extension_zip.ensure_built(stdout=sys.stderr))
    ext = types.SimpleNamespace(**{k: importlib.import_module(f"{EXT}.{v}")
                                   for k, v in MODULES.items()})
    return ext, importlib.import_module(EXT + ".elastic_anim")


def wrap_stages(timer, ext) -> None:
    """Time the stages of a bake: gather, rigid simulate/write, squash compute/write."""
    timer.wrap(ext.inputs, "gather", "gather")
    timer.wrap(ext.pipeline, "simulate", "rigid_simulate")
    timer.wrap(ext.pipeline, "write", "rigid_write")
    timer.wrap(ext.squash, "compute", "squash_compute")
    timer.wrap(ext.keys, "write", "squash_write")


class StageTimer:
    """Wraps module functions of the installed extension and sums their seconds per call."""

    def __init__(self):
        self.seconds = {}
        self._undo = []

    def wrap(self, module, name, label):
        original = getattr(module, name)

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.seconds[label] = self.seconds.get(label, 0.0) + time.perf_counter() - t0
        setattr(module, name, timed)
        self._undo.append((module, name, original))

    def take(self) -> dict:
        out, self.seconds = self.seconds, {}
        return {k: round(v, 4) for k, v in out.items()}


def forget_memory(ext, engine):
    """Empty the in-process caches (proxy, Squash objects, compliance); disk files stay."""
    ext.squash.clear_memory()
    engine.bem.clear_memory_cache()


def empty_caches(ext, engine):
    """Cold: no cache file, nothing in memory, not even the last bake's motion (a rebake from
    the same inputs reuses it: without this a second cold bake skips the rigid simulation)."""
    forget_memory(ext, engine)
    ext.bake_cache._LAST_BAKE.clear()
    folder = ext.disk_cache.cache_folder()
    if folder and os.path.isdir(folder):
        shutil.rmtree(folder)
    return ext.disk_cache.cache_folder()


def reset_scene(frames):
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    for coll in (bpy.data.meshes, bpy.data.actions):
        for item in list(coll):
            coll.remove(item)
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = 1, frames
    sc.render.fps, sc.render.fps_base = FPS, 1.0
    sc.use_gravity, sc.gravity = True, (0.0, 0.0, -9.81)
    sc.frame_set(1)
    return sc


def add_ball(subdivisions, name):
    bpy.ops.mesh.primitive_ico_sphere_add(radius=1.0, subdivisions=subdivisions,
                                          location=(0.0, 0.0, 2.0))
    obj = bpy.context.active_object
    obj.name = name
    return obj


def big_ball_args(argv):
    """``--frames`` (default 1000) and ``--segments`` (default 443: a ~97k-vertex UV sphere)
    of the big-ball benches."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--segments", type=int, default=443)
    return ap.parse_args(argv)


def add_uv_ball(segments, name="Ball"):
    """A UV sphere of radius 1 m at z = 2 m with ``segments`` x ``segments // 2`` faces."""
    bpy.ops.mesh.primitive_uv_sphere_add(segments=segments, ring_count=segments // 2,
                                         radius=1.0, location=(0.0, 0.0, 2.0))
    obj = bpy.context.active_object
    obj.name = name
    return obj


def timed_bake(obj, timer, ext):
    t0 = time.perf_counter()
    result = bpy.ops.elastic_anim.bake(object_name=obj.name)
    seconds = time.perf_counter() - t0
    assert result == {'FINISHED'}, result
    stages = timer.take()
    squash = {k: (round(v, 4) if isinstance(v, float) else v)
              for k, v in ext.squash.LAST_TIMINGS.items()}
    return seconds, stages, squash


def softbody_bake(subdivisions, frames, height=2.0):
    """Blender's Soft Body (defaults, no goal) of the same mesh dropped on a Collision plane."""
    bpy.ops.mesh.primitive_plane_add(size=40.0, location=(0.0, 0.0, 0.0))
    floor = bpy.context.active_object
    floor.modifiers.new("Collision", 'COLLISION')
    obj = add_ball(subdivisions, "SoftBall")
    obj.location.z = height
    mod = obj.modifiers.new("Softbody", 'SOFT_BODY')
    mod.settings.use_goal = False
    cache = mod.point_cache
    cache.frame_start, cache.frame_end = 1, frames
    sc = bpy.context.scene
    sc.frame_set(1)
    with bpy.context.temp_override(scene=sc, active_object=obj, object=obj, point_cache=cache):
        t0 = time.perf_counter()
        result = bpy.ops.ptcache.bake(bake=True)
        seconds = time.perf_counter() - t0
    assert result == {'FINISHED'}, result
    assert cache.is_baked
    # evidence it really fell onto the floor: lowest vertex at the last frame
    sc.frame_set(frames)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    co = np.empty(3 * len(ev.data.vertices), dtype=np.float32)
    ev.data.vertices.foreach_get("co", co)
    low = float((co.reshape(-1, 3) @ np.array(ev.matrix_world)[:3, :3].T)[:, 2].min()
                + ev.matrix_world.translation.z)
    sc.frame_set(1)
    return seconds, low


def proxy_precompute(engine, ext, vertices, faces, budget, nu, youngs):
    """Engine proxy + ContactDeformer (compliance) + Squash interpolation, empty caches."""
    folder = tempfile.mkdtemp(prefix="elastic_anim_bench_cache_")
    try:
        forget_memory(ext, engine)
        body = engine.mesh.ElasticBody(vertices, faces, mass=1.0)
        t0 = time.perf_counter()
        pv, pf = engine.bem.build_proxy(body.vertices, body.faces, budget)
        t1 = time.perf_counter()
        deformer = engine.bem.ContactDeformer(np.asarray(pv) - body.center_of_mass, pf,
                                              youngs, nu, folder)
        t2 = time.perf_counter()
        engine.bem.interpolation_matrix(pv, pf, body.vertices)
        t3 = time.perf_counter()
        return {"budget": budget, "nodes": int(deformer.n), "proxy_s": round(t1 - t0, 4),
                "compliance_s": round(t2 - t1, 4), "interpolation_s": round(t3 - t2, 4),
                "total_s": round(t3 - t0, 4), "cache_source": deformer.cache_source}
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def min_median(values) -> dict:
    values = [float(v) for v in values]
    return {"min": round(min(values), 4), "median": round(statistics.median(values), 4),
            "runs": [round(v, 4) for v in values]}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=250)
    ap.add_argument("--softbody-frames", type=int, default=250)
    ap.add_argument("--subdivisions", type=int, default=6)
    ap.add_argument("--budgets", default="400,800,1600")
    ap.add_argument("--scenario", choices=("default", "soft"), default="default")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--softbody-runs", type=int, default=1)
    args = ap.parse_args(argv)
    started = time.perf_counter()
    ext, engine = install()
    timer = StageTimer()
    wrap_stages(timer, ext)
    if args.scenario == "soft":
        import bake_soft  # bench/ is on sys.path (the script's folder)
        return bake_soft.soft_scenario(args, ext, engine, timer, sys.modules[__name__])

    reset_scene(args.frames)
    obj = add_ball(args.subdivisions, "Ball")
    obj.elastic_anim.initial_velocity = (1.5, 0.0, 0.0)
    settings = obj.elastic_anim
    n_vertices = len(obj.data.vertices)
    out = {"benchmark": "bake", "machine": platform.machine(), "cpus": os.cpu_count(),
           "blender": bpy.app.version_string, "vertices": n_vertices, "frames": args.frames,
           "fps": FPS, "throw": {"height_m": 2.0, "velocity_m_s": [1.5, 0.0, 0.0]},
           "poisson_ratio": round(settings.poisson_ratio, 4), "bem_nodes": settings.bem_nodes,
           "cache_folder": "<tmp user>/" + os.path.relpath(ext.disk_cache.cache_folder(), USER_DIR),
           "load_average_start": [round(x, 2) for x in os.getloadavg()]}

    colds = []                  # cold twice (caches emptied before each), the faster one kept
    for _ in range(2):
        empty_caches(ext, engine)
        colds.append(timed_bake(obj, timer, ext))
    cold, cold_stages, cold_squash = min(colds, key=lambda run: run[0])
    warm, warm_stages, warm_squash = timed_bake(obj, timer, ext)
    warm2, _, _ = timed_bake(obj, timer, ext)
    # warm caches but a changed contact constant: the motion is integrated again
    kappa0 = settings.kappa
    settings.kappa = kappa0 * 1.2
    changed, changed_stages, _ = timed_bake(obj, timer, ext)
    settings.kappa = kappa0
    timed_bake(obj, timer, ext)
    forget_memory(ext, engine)
    disk, disk_stages, disk_squash = timed_bake(obj, timer, ext)
    record = obj.elastic_anim.bake
    contact_frames = int(cold_squash.get("contact_frames", 0))
    out.update({
        "contacts": int(record.contacts), "contact_frames": contact_frames,
        "shape_keys": len(obj.data.shape_keys.key_blocks) - 1, "proxy_nodes": record.proxy_nodes,
        "cold_s": round(cold, 4), "cold_runs_s": [round(run[0], 4) for run in colds],
        "warm_s": round(min(warm, warm2), 4), "warm_runs_s": [round(warm, 4), round(warm2, 4)],
        "warm_kappa_changed_s": round(changed, 4),
        "disk_cache_s": round(disk, 4),
        "warm_squash_s": round(warm_stages.get("squash_compute", 0.0)
                               + warm_stages.get("squash_write", 0.0), 4),
        "ms_per_contact_frame": round(1000.0 * warm_squash["frames"] / max(contact_frames, 1), 3),
        "stages": {"cold": cold_stages, "warm": warm_stages,
                   "warm_kappa_changed": changed_stages, "disk_cache": disk_stages},
        "shape_keys_last_timings": {"cold": cold_squash, "warm": warm_squash,
                                    "disk_cache": disk_squash},
    })
    # the engine's precompute per node budget, empty caches (rest pose of the bake, world)
    bpy.context.scene.frame_set(1)
    vertices = ext.bpy_io.transform_points(
        np.array([list(r) for r in obj.matrix_world]), ext.bpy_io.mesh_vertices(obj.data))
    faces = ext.bpy_io.mesh_triangles(obj.data)
    out["precompute"] = []
    for budget in map(int, args.budgets.split(",")):   # best of 2 up to 800 nodes, else 1
        runs = [proxy_precompute(engine, ext, vertices, faces, budget,
                                 settings.poisson_ratio, settings.youngs_modulus)
                for _ in range(2 if budget <= 800 else 1)]
        out["precompute"].append(min(runs, key=lambda r: r["total_s"]))

    # Blender's Soft Body, same mesh, same frames (our ball removed so it costs nothing)
    reset_scene(args.frames)
    sb_frames = min(args.softbody_frames, args.frames)
    sb, low = softbody_bake(args.subdivisions, sb_frames)
    scale = args.frames / sb_frames
    out["softbody"] = {"frames_baked": sb_frames, "seconds_measured": round(sb, 4),
                       "extrapolated": sb_frames != args.frames,
                       "lowest_z_at_last_frame_m": round(low, 4),
                       "settings": "Blender defaults, use_goal off, Collision modifier on a "
                                   "40 m plane; dropped from 2 m without horizontal velocity"}
    out["softbody_s"] = round(sb * scale, 4)
    out["ratio_cold_over_softbody"] = round(cold / out["softbody_s"], 4)
    out["ratio_softbody_over_cold"] = round(out["softbody_s"] / cold, 3)
    out["ratio_softbody_over_warm"] = round(out["softbody_s"] / out["warm_s"], 3)
    out["goals"] = {
        "cold_5x_faster_than_softbody": out["ratio_softbody_over_cold"] >= 5.0,
        "warm_under_0.5_s": out["warm_s"] < 0.5,
        "warm_kappa_changed_under_0.5_s": out["warm_kappa_changed_s"] < 0.5,
        "precompute_800_under_2_s": next((p["total_s"] < 2.0 for p in out["precompute"]
                                          if p["budget"] == 800), None),
        "contact_frame_under_5_ms": out["ms_per_contact_frame"] < 5.0}
    out["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    out["bench_seconds"] = round(time.perf_counter() - started, 1)
    return out


def print_json_of(main, user_dir) -> None:
    """Run ``main()`` with fd 1 sent to stderr (Blender and the bake print progress there),
    then print its result as the only thing on stdout; removes the throwaway user folder."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        result = main()
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        shutil.rmtree(user_dir, ignore_errors=True)
    print(json.dumps(result, indent=1), flush=True)
    if bpy.app.version < (5, 0, 0):      # bpy 4.2 as a module may crash at exit (conftest)
        os._exit(0)


if __name__ == "__main__":
    print_json_of(main, USER_DIR)
