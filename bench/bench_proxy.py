"""Build time of the watertight physics proxy (Blender's voxel remesher) of open meshes:
Suzanne (507 vertices, 42 boundary edges) and Suzanne subdivided four times (about 126k
vertices, still open), in one bpy process.

Prints one JSON object. Run: ``.venv/bin/python bench/bench_proxy.py`` (under a minute). The
extension is the built zip (``dist/elastic_anim-*-linux-x64.zip``, rebuilt when older than the
sources) installed into a throwaway Blender user folder, as in the tests.

Per mesh: the whole ``gather.proxy.proxy_body`` (hole capping, voxel remesh with its voxel-size
correction, struts, local growth until the hull holds the mesh, the ElasticBody), cold (memory
cleared) ``--repeats`` times (min and median, s), and its stages timed once; then the BEM
decimation of that proxy to ``--budget`` nodes (``bem.build_proxy``, what the squash does
next). The machine's load average is in the JSON: on a shared machine every number scales with it.
"""

import argparse
import importlib
import json
import os
import platform
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tools"))
import extension_zip  # noqa: E402

USER_DIR = extension_zip.throwaway_user_folder("elastic_anim_bench_user_")  # before bpy

import numpy as np  # noqa: E402

import bpy  # noqa: E402

EXT = "bl_ext.user_default.elastic_anim"


def suzanne(levels: int):
    """Blender's Suzanne, with ``levels`` Catmull-Clark subdivisions applied (still open)."""
    bpy.ops.mesh.primitive_monkey_add(location=(0.0, 0.0, 2.0))
    obj = bpy.context.active_object
    if levels:
        mod = obj.modifiers.new("subdivide", 'SUBSURF')
        mod.levels = levels
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mesh = bpy.data.meshes.new_from_object(evaluated)
        obj.modifiers.remove(mod)
        old = obj.data
        obj.data = mesh
        bpy.data.meshes.remove(old)
    bpy.context.view_layer.update()
    return obj


def measure(mods, engine, obj, repeats: int, budget: int) -> dict:
    proxy, bpy_io, inputs = mods["proxy"], mods["bpy_io"], mods["inputs"]
    m0 = bpy_io.matrix_to_numpy(obj.matrix_world)
    world = bpy_io.transform_points(m0, bpy_io.mesh_vertices(obj.data))
    faces = bpy_io.mesh_triangles(obj.data)
    boundary = len(engine.mesh.edge_problems(faces, len(world))["boundary"])
    times, body = [], None
    for _ in range(repeats):
        proxy.clear_memory()
        t = time.perf_counter()
        body = proxy.proxy_body(bpy.context, obj, m0, 1.0, world, faces)
        times.append(time.perf_counter() - t)
    t0 = time.perf_counter()
    engine.physics_proxy.cap_holes(world, faces)
    t1 = time.perf_counter()
    pv, pf = proxy.voxel_proxy(bpy.context, world, faces)
    t2 = time.perf_counter()
    _, grown = engine.physics_proxy.enclose(pv, pf, world)
    t3 = time.perf_counter()
    bem_v, _ = engine.bem.build_proxy(body.vertices, body.faces, budget)
    t4 = time.perf_counter()
    size = float(np.ptp(world, axis=0).max())
    warm = time.perf_counter()
    inputs.gather(bpy.context, obj)                 # the memory holds this proxy now
    warm = time.perf_counter() - warm
    return {"vertices": len(world), "triangles": len(faces), "boundary_edges": boundary,
            "proxy_vertices": len(body.vertices), "proxy_volume_m3": body.volume,
            "largest_growth_of_size": grown / size,
            "proxy_body_s": {"min": min(times), "median": float(np.median(times)), "runs": times},
            "stages_s": {"cap_holes": t1 - t0, "caps_voxel_remesh_struts": t2 - t1,
                         "grow_until_hull_holds_mesh": t3 - t2},
            "bem_decimation_s": t4 - t3, "bem_nodes": len(bem_v),
            "gather_with_proxy_in_memory_s": warm}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--budget", type=int, default=800)
    args = ap.parse_args(argv)
    extension_zip.install(extension_zip.ensure_built(stdout=sys.stderr))
    mods = {k: importlib.import_module(f"{EXT}.operators.{v}") for k, v in
            (("proxy", "gather.proxy"), ("bpy_io", "bpy_io"), ("inputs", "gather.inputs"))}
    engine = importlib.import_module(EXT + ".elastic_anim")
    importlib.import_module(EXT + ".elastic_anim.physics_proxy")
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    out = {"bpy": bpy.app.version_string, "python": platform.python_version(),
           "load_average": os.getloadavg(), "proxy_nodes": mods["proxy"].PROXY_NODES}
    for name, levels in (("suzanne", 0), ("suzanne_subdivided_4", 4)):
        obj = suzanne(levels)
        out[name] = measure(mods, engine, obj, args.repeats, args.budget)
        bpy.data.objects.remove(obj)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
