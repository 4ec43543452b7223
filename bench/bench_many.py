"""Bake many selected objects in one operator call: seconds and peak memory against the count.

Each count runs in its own bpy process (a clean peak resident memory, ``ru_maxrss``): N
icospheres (Blender's primitive, ``--subdivisions``, default 3 = 162 vertices) spread on a
grid, all selected, one ``bpy.ops.elastic_anim.bake()`` (rigid motion; ``--deform`` adds the
BEM squash). Prints one JSON object: per count the seconds of the bake call, seconds per
object, peak memory (MB) of the process, the memory at the start of the bake, the resident
memory after it (what Blender keeps: keyframes, markers, paths) and the transient peak above
that (what the bake held while it ran), and the frames.

Run: ``.venv/bin/python bench/bench_many.py`` (counts 25, 50, 100, 200; about 2-3 minutes on
two cores), or ``--counts 10,20``. The zip is built when older than the sources.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXT = "bl_ext.user_default.elastic_anim"
#: Frames of each bake (1..FRAMES at 24 fps) and the grid spacing (m) of the objects.
FRAMES = 48
SPACING = 3.0


def _resident_mb() -> float:
    """Resident memory (MB) of this process now (/proc/self/statm)."""
    with open("/proc/self/statm", encoding="ascii") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1024 ** 2


def one(count: int, subdivisions: int, deform: bool) -> dict:
    """Bake ``count`` objects in this process (bpy imported here, after the user folder)."""
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    import extension_zip
    extension_zip.throwaway_user_folder("elastic_anim_bench_user_")   # before bpy
    import bpy
    extension_zip.install(extension_zip.ensure_built(stdout=sys.stderr))
    scene = bpy.context.scene
    for obj in list(bpy.data.objects):           # the factory cube, camera and light
        bpy.data.objects.remove(obj)
    scene.frame_start, scene.frame_end = 1, FRAMES
    side = int(count ** 0.5) + 1
    for i in range(count):
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=subdivisions, radius=0.5,
                                              location=(SPACING * (i % side), SPACING * (i // side), 2.0))
        obj = bpy.context.active_object
        obj.elastic_anim.deform = deform
        obj.elastic_anim.enabled = True
    for obj in scene.objects:
        obj.select_set(True)
    start_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    result = bpy.ops.elastic_anim.bake()
    seconds = time.perf_counter() - t0
    end_mb = _resident_mb()
    baked = sum(bool(o.elastic_anim.bake.baked) for o in scene.objects if o.type == 'MESH')
    return {"count": count, "result": sorted(result), "baked": baked, "seconds": round(seconds, 3),
            "seconds_per_object": round(seconds / count, 4),
            "peak_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
            "start_peak_mb": round(start_kb / 1024, 1), "end_mb": round(end_mb, 1),
            "transient_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - end_mb, 1),
            "frames": FRAMES,
            "vertices": len(scene.objects[0].data.vertices), "deform": deform}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--counts", default="25,50,100,200")
    p.add_argument("--subdivisions", type=int, default=3)
    p.add_argument("--deform", action="store_true")
    p.add_argument("--one", type=int, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.one:
        print(json.dumps(one(a.one, a.subdivisions, a.deform)))
        return
    runs = []
    for n in (int(c) for c in a.counts.split(",")):
        cmd = [sys.executable, __file__, "--one", str(n), "--subdivisions", str(a.subdivisions)]
        out = subprocess.run(cmd + (["--deform"] if a.deform else []), capture_output=True,
                             text=True, check=True)
        # Blender's report line may end without a newline: the JSON follows it on that line
        runs.append(json.loads(out.stdout[out.stdout.rindex('{"count"'):].splitlines()[0]))
    first, last = runs[0], runs[-1]
    print(json.dumps({"runs": runs, "load_average": os.getloadavg()[0],
                      "per_object_ratio_last_to_first": round(last["seconds_per_object"]
                                                              / first["seconds_per_object"], 2)},
                     indent=1))


if __name__ == "__main__":
    main()
