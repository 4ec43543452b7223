"""A 100k-vertex mesh baked for 1000 frames through the installed extension (the scale
requirement): the whole operator (rigid bake, BEM squash on shape keys, markers), then a
save of the .blend, with seconds per stage and the peak resident memory of the process.

Prints one JSON object. Run: ``.venv/bin/python bench/bench_scale_blender.py`` (about 2-3
minutes on two cores; ``--frames``, ``--segments`` to change the size). The engine-only
scaling (how each stage grows with vertices, frames and proxy nodes) is bench/bench_scale.py.
The mesh is Blender's UV sphere (``segments`` x ``segments // 2`` rings, 443 -> 98,049
vertices) thrown onto the floor, proxy budget 800 (the default).
"""

import os
import resource
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_bake  # noqa: E402  (sets BLENDER_USER_RESOURCES before bpy is imported)

import bpy  # noqa: E402


def rss_mb() -> float:
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)


def main(argv=None) -> dict:
    args = bench_bake.big_ball_args(argv)
    started = time.perf_counter()
    ext, engine = bench_bake.install()
    timer = bench_bake.StageTimer()
    bench_bake.wrap_stages(timer, ext)
    bench_bake.reset_scene(args.frames)
    bench_bake.empty_caches(ext, engine)
    obj = bench_bake.add_uv_ball(args.segments)
    obj.elastic_anim.initial_velocity = (1.5, 0.0, 0.0)
    out = {"benchmark": "scale_blender", "blender": bpy.app.version_string,
           "cpus": os.cpu_count(), "vertices": len(obj.data.vertices), "frames": args.frames,
           "bem_nodes": obj.elastic_anim.bem_nodes, "rss_before_mb": rss_mb(),
           "load_average_start": [round(x, 2) for x in os.getloadavg()]}
    seconds, stages, squash = bench_bake.timed_bake(obj, timer, ext)
    out.update(bake_s=round(seconds, 2), stages=stages, squash=squash,
               contacts=int(obj.elastic_anim.bake.contacts),
               shape_keys=len(obj.data.shape_keys.key_blocks) if obj.data.shape_keys else 0,
               rss_after_bake_mb=rss_mb())
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "scale.blend")
        t0 = time.perf_counter()
        bpy.ops.wm.save_as_mainfile(filepath=path, compress=False)
        out["save_s"] = round(time.perf_counter() - t0, 2)
        out["blend_mb"] = round(os.path.getsize(path) / 2 ** 20, 1)
    out["peak_rss_mb"] = rss_mb()
    out["total_s"] = round(time.perf_counter() - started, 1)
    return out


if __name__ == "__main__":
    bench_bake.print_json_of(main, bench_bake.USER_DIR)
