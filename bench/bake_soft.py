"""The soft scenario of ``bench/bench_bake.py --scenario soft`` (see that module's docstring):
a first bake (``first_bake_s``: on a fresh install it also compiles the numba loops), then
cold bakes of a soft, lively throw with every stage's min and median, rebakes after kappa or R
changed, and Blender's Soft Body of the same mesh. Runs inside bench_bake's bpy process, with
its helpers passed in (``bench``); not a benchmark on its own.
"""

import importlib
import os
import platform
import statistics
import time

import bpy

#: The soft scenario (``--scenario soft``): contact constants and throw.
SOFT = {"kappa": 5.0e4, "damping": 2.0, "height_m": 1.77, "velocity_m_s": (4.5, 0.0, 0.0)}
#: Engine stages timed in the soft scenario: (module under the engine package, attribute path,
#: label). An attribute the installed engine does not have is skipped (older or newer code).
ENGINE_STAGES = (
    ("bem.proxy", "decimate", "proxy_decimation"),
    ("bem.solver", "assemble", "bem_assembly"),
    ("bem.assembly", "zeroed", "bem_matrix_pages"),
    ("bem.solver", "zeroed", "bem_matrix_pages"),
    ("bem.solver", "ElastostaticBEM.compliance_transposed", "dense_solve"),
    ("bem.solver", "ElastostaticBEM.compliance_factors", "dense_factor"),
    ("bem.solver", "ComplianceFactors.row_blocks", "dense_rows"),
    ("bem.squash", "interpolation_matrix", "interpolation"),
    ("bem.contact", "ContactDeformer.deform", "contact_solves"),
    ("bem.squash", "keep_volume", "keep_volume"),
)


def wrap_engine_stages(timer, engine) -> list:
    """Wrap the ``ENGINE_STAGES`` the installed engine has; returns the labels wrapped."""
    labels = []
    for module_name, path, label in ENGINE_STAGES:
        try:
            owner = importlib.import_module(f"{engine.__name__}.{module_name}")
            *parents, name = path.split(".")
            for part in parents:
                owner = getattr(owner, part)
            getattr(owner, name)
        except (ImportError, AttributeError):
            continue
        timer.wrap(owner, name, label)
        labels.append(label)
    return labels



#: The warm rebakes of the soft scenario: one contact constant changed by each factor in turn,
#: softer and stiffer (every value new, so the motion is integrated again; the squash caches
#: hold what earlier bakes solved, and a softer or new contact still solves new compliance rows).
WARM_CHANGES = {"kappa": (1.05, 0.9, 1.2, 0.8, 1.5), "damping": (1.05, 0.8, 1.2, 0.5, 1.5)}


def changed_rebakes(bench, obj, timer, ext, name: str) -> dict:
    """Rebakes after ``name`` (a contact constant) changed by each of its ``WARM_CHANGES``
    factors, each from the base bake, as an animator tweaks a value: every rebake timed (the
    first change after the cold bake included), then the constant restored and baked
    untimed. Min / median seconds and each stage's min / median."""
    settings = obj.elastic_anim
    base = getattr(settings, name)
    factors = WARM_CHANGES[name]
    timed = []
    for factor in factors:
        setattr(settings, name, base * factor)
        timed.append(bench.timed_bake(obj, timer, ext))
        setattr(settings, name, base)
        bench.timed_bake(obj, timer, ext)
    stages = sorted({k for run in timed for k in run[1]})
    return {"factors": list(factors), "seconds": bench.min_median(run[0] for run in timed),
            "stages_s": {k: bench.min_median(run[1].get(k, 0.0) for run in timed) for k in stages}}


def soft_scenario(args, ext, engine, timer, bench) -> dict:
    """Cold bakes of the ``SOFT`` throw, each stage's min / median, against Soft Body;
    ``bench``: the ``bench_bake`` module (its scene, bake and Soft Body helpers)."""
    started = time.perf_counter()
    labels = wrap_engine_stages(timer, engine)
    timer.wrap(ext.squash, "build_proxy", "proxy_build")        # splits + decimation
    bench.reset_scene(args.frames)
    obj = bench.add_ball(args.subdivisions, "Ball")
    obj.location.z = SOFT["height_m"]
    settings = obj.elastic_anim
    settings.kappa, settings.damping = SOFT["kappa"], SOFT["damping"]
    settings.initial_velocity = SOFT["velocity_m_s"]
    out = {"benchmark": "bake", "scenario": "soft", "machine": platform.machine(),
           "cpus": os.cpu_count(), "blender": bpy.app.version_string,
           "vertices": len(obj.data.vertices), "frames": args.frames, "fps": bench.FPS,
           "throw": {k: SOFT[k] for k in ("height_m", "velocity_m_s")},
           "kappa": settings.kappa, "damping": settings.damping,
           "contact_model": settings.contact_model, "friction": round(settings.friction, 4),
           "poisson_ratio": round(settings.poisson_ratio, 4), "bem_nodes": settings.bem_nodes,
           "stages_timed": labels, "load_average_start": [round(x, 2) for x in os.getloadavg()]}
    # The first bake of a fresh install also compiles the numba loops (once per machine and
    # Python): timed on its own, so the cold runs measure empty caches, not the compiler.
    bench.empty_caches(ext, engine)
    out["first_bake_s"] = round(bench.timed_bake(obj, timer, ext)[0], 4)
    runs = []
    for _ in range(args.runs):
        bench.empty_caches(ext, engine)
        runs.append(bench.timed_bake(obj, timer, ext))
    record = obj.elastic_anim.bake
    out.update({"contacts": int(record.contacts),
                "squash_frames": int(runs[0][2].get("contact_frames", 0)),
                "shape_keys": len(obj.data.shape_keys.key_blocks) - 1,
                "proxy_nodes": record.proxy_nodes,
                "cold_s": bench.min_median(run[0] for run in runs)})
    stages = sorted({k for run in runs for k in run[1]})
    out["cold_stages_s"] = {k: bench.min_median(run[1].get(k, 0.0) for run in runs) for k in stages}
    squash = sorted({k for run in runs for k, v in run[2].items() if isinstance(v, float)})
    out["cold_squash_timings_s"] = {k: bench.min_median(run[2][k] for run in runs) for k in squash}
    out["cold_squash_counts"] = {k: v for k, v in runs[0][2].items() if isinstance(v, int)}
    rigid = out["cold_stages_s"].get("rigid_simulate", {}).get("median", 0.0)
    out["rigid_share_of_cold_median"] = round(rigid / out["cold_s"]["median"], 4)
    out["warm_changed"] = {name: changed_rebakes(bench, obj, timer, ext, name)
                           for name in WARM_CHANGES}
    out["load_average_after_ours"] = [round(x, 2) for x in os.getloadavg()]
    bench.reset_scene(args.frames)
    sb = []
    for _ in range(args.softbody_runs):
        bench.reset_scene(args.frames)
        seconds, low = bench.softbody_bake(args.subdivisions, args.frames, SOFT["height_m"])
        sb.append(seconds)
    out["softbody_s"] = bench.min_median(sb)
    out["softbody"] = {"lowest_z_at_last_frame_m": round(low, 4),
                       "settings": "Blender defaults, use_goal off, Collision modifier on a "
                                   f"40 m plane; dropped from {SOFT['height_m']} m at rest"}
    out["ratio_softbody_over_cold_min"] = round(min(sb) / out["cold_s"]["min"], 3)
    out["ratio_softbody_over_cold_median"] = round(
        statistics.median(sb) / out["cold_s"]["median"], 3)
    out["goals"] = {"cold_10x_faster_than_softbody": out["ratio_softbody_over_cold_median"] >= 10}
    out["goals"].update({f"warm_{name}_changed_under_0.3_s": v["seconds"]["median"] <= 0.3
                         for name, v in out["warm_changed"].items()})
    out["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    out["bench_seconds"] = round(time.perf_counter() - started, 1)
    return out
