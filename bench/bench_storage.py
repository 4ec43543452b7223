"""On-disk size of the squash in each storage: a ~98k-vertex ball over 1000 frames.

Bakes Blender's UV sphere (443 segments: 98,049 vertices) thrown onto the floor with a soft
kappa (many contact frames) through the installed extension, three times from the same
trajectory: Compact (the default), Frames and Deform off, saving the .blend (uncompressed)
after each. Prints one JSON object: the three sizes in MB, the squash's own share
(size - size without squash) in each storage and their ratio. Takes several minutes and a few
GB of memory. Run: ``.venv/bin/python bench/bench_storage.py`` (``--frames``, ``--segments``).
"""

import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_bake  # noqa: E402  (sets BLENDER_USER_RESOURCES before bpy is imported)

import bpy  # noqa: E402

#: soft contact: the ball sinks slowly, so most frames of a bounce are in contact
SOFT_KAPPA = 3.0e3


def saved_mb(folder: str, name: str) -> float:
    path = os.path.join(folder, name)
    bpy.ops.wm.save_as_mainfile(filepath=path, compress=False, copy=True)
    return round(os.path.getsize(path) / 2 ** 20, 2)


def main(argv=None) -> dict:
    args = bench_bake.big_ball_args(argv)
    started = time.perf_counter()
    ext, engine = bench_bake.install()
    bench_bake.reset_scene(args.frames)
    bench_bake.empty_caches(ext, engine)
    obj = bench_bake.add_uv_ball(args.segments)
    s = obj.elastic_anim
    s.initial_velocity, s.initial_angular_velocity = (1.5, 0.0, 0.0), (0.0, 3.0, 0.0)
    s.kappa, s.poisson_ratio = SOFT_KAPPA, 0.49
    out = {"benchmark": "storage", "blender": bpy.app.version_string,
           "vertices": len(obj.data.vertices), "frame_count": args.frames, "kappa": SOFT_KAPPA,
           "load_average_start": [round(x, 2) for x in os.getloadavg()]}
    with tempfile.TemporaryDirectory() as folder:
        for storage in ("COMPACT", "FRAMES"):
            s.squash_storage = storage
            t0 = time.perf_counter()
            assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
            cage = s.squash_cage
            out[storage.lower()] = {
                "bake_s": round(time.perf_counter() - t0, 1),
                "contact_frames": int(s.bake.squash_frames),
                "cage_nodes": len(cage.data.vertices) if cage is not None else 0,
                "summary": ext.keys.summary(obj),
                "blend_mb": saved_mb(folder, storage.lower() + ".blend")}
        s.deform = False
        assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
        out["no_squash_blend_mb"] = saved_mb(folder, "none.blend")
    base = out["no_squash_blend_mb"]
    frames_mb = out["frames"]["blend_mb"] - base
    compact_mb = out["compact"]["blend_mb"] - base
    out.update(squash_frames_mb=round(frames_mb, 2), squash_compact_mb=round(compact_mb, 2),
               squash_ratio=round(frames_mb / compact_mb, 2) if compact_mb > 0 else None,
               load_average_end=[round(x, 2) for x in os.getloadavg()],
               total_s=round(time.perf_counter() - started, 1))
    return out


if __name__ == "__main__":
    bench_bake.print_json_of(main, bench_bake.USER_DIR)
