#!/usr/bin/env python3
"""The demo behind ``make demo``: a ball thrown onto a floor, baked by the installed extension.

Run with the venv's Python (Blender as the ``bpy`` module)::

    .venv/bin/python tools/demo.py [--out out] [--zip dist/elastic_anim-0.1.0-linux-x64.zip]

1. points Blender at a throwaway user folder and installs the built extension zip there,
2. builds a scene: a floor plane and an icosphere thrown sideways (+x) onto it,
3. bakes it with ``bpy.ops.elastic_anim.bake()`` and saves ``out/demo.blend``,
4. plots the centre-of-mass trajectory (x against z) with the contact start/end points, like
   the paper's Fig. 3, to ``out/demo.png`` (matplotlib, Agg),
5. drags the last collision marker 30 % farther along x, refits (launch velocity and floor
   tilt allowed), rebakes and plots the before/after figure ``out/demo_refit.png``
   (``tools/demo_refit.py``).
"""

from __future__ import annotations

import argparse
import glob
import importlib
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXT_MODULE = "bl_ext.user_default.elastic_anim"


def log(msg: str) -> None:
    print(f"demo: {msg}", flush=True)


def find_zip(zip_path: str | None) -> str:
    if zip_path:
        return os.path.abspath(zip_path)
    hits = sorted(glob.glob(os.path.join(ROOT, "dist", "elastic_anim-*-linux-x64.zip")),
                  key=os.path.getmtime)
    if not hits:
        subprocess.run([sys.executable, os.path.join(ROOT, "tools", "build_extension.py"),
                        "--platform", "linux-x64"], check=True)
        return find_zip(None)
    return hits[-1]


def build_scene(bpy):
    """Floor plane + icosphere with a sideways throw; returns (ball, floor)."""
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 180
    scene.render.fps, scene.render.fps_base = 24, 1.0

    bpy.ops.mesh.primitive_plane_add(size=60.0, location=(12.0, 0.0, 0.0))
    floor = bpy.context.active_object
    floor.name = "Floor"
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3, radius=1.0, location=(-6.0, 0.0, 3.0))
    ball = bpy.context.active_object
    ball.name = "Ball"
    bpy.ops.object.shade_smooth()
    for obj, color in ((floor, (0.55, 0.55, 0.5, 1.0)), (ball, (0.9, 0.25, 0.15, 1.0))):
        mat = bpy.data.materials.new(obj.name + " Material")
        mat.diffuse_color = color
        obj.data.materials.append(mat)

    s = ball.elastic_anim
    s.mass = 1.0
    s.kappa = 1.0e4
    s.damping = 1.0
    s.initial_velocity = (3.0, 0.0, 2.0)
    s.collider = floor

    cam_data = bpy.data.cameras.new("Camera")
    cam = bpy.data.objects.new("Camera", cam_data)
    scene.collection.objects.link(cam)
    cam.location = (6.0, -32.0, 5.0)
    cam.rotation_euler = (1.45, 0.0, 0.0)
    scene.camera = cam
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", type='SUN'))
    scene.collection.objects.link(sun)
    sun.rotation_euler = (0.6, 0.2, 0.4)
    bpy.context.view_layer.objects.active = ball
    return ball, floor


def plot(path: str, dense_t, dense_x, frames_x, contacts, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(9.0, 3.6), dpi=110)
    ax.axhline(0.0, color="0.35", lw=1.2)
    ax.plot(dense_x[:, 0], dense_x[:, 2], color="tab:blue", lw=1.4,
            label="centre of mass (engine)")
    ax.plot(frames_x[:, 0], frames_x[:, 2], ".", color="tab:blue", ms=3.0, alpha=0.6,
            label="baked frames")
    if contacts:
        start = np.array([c.start_position for c in contacts])
        end = np.array([c.end_position for c in contacts])
        ax.plot(start[:, 0], start[:, 2], "o", mfc="white", mec="k", ms=6,
                label="contact start / end")
        ax.plot(end[:, 0], end[:, 2], "o", mfc="white", mec="k", ms=6)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title(title, fontsize=10)
    ax.set_ylim(-0.3, 1.25 * float(dense_x[:, 2].max()))
    ax.grid(alpha=0.25)
    ax.legend(loc="upper right", fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=os.path.join(ROOT, "out"))
    parser.add_argument("--zip", default=None)
    args = parser.parse_args(argv)
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    zip_path = find_zip(args.zip)

    import extension_zip  # tools/ is on sys.path: a user folder removed at exit
    extension_zip.throwaway_user_folder("elastic_anim_demo_user_")  # before bpy is imported
    import numpy as np

    import bpy

    log(f"installing {os.path.relpath(zip_path, ROOT)} into a throwaway user folder")
    extension_zip.install(zip_path)
    pipeline = importlib.import_module(EXT_MODULE + ".operators.pipeline")
    gather = importlib.import_module(EXT_MODULE + ".operators.gather.inputs").gather

    ball, floor = build_scene(bpy)
    scene = bpy.context.scene
    # The same inputs the operator reads, simulated once more for a dense curve.
    inputs = gather(bpy.context, ball)
    result = pipeline.simulate(inputs)
    traj = result.trajectory
    dense_t = np.linspace(0.0, inputs.duration, 2000)
    dense_x = np.asarray(traj.sample(dense_t)[0])

    log("baking")
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    # Centre of mass of the baked object at each frame: matrix_world applied to the
    # body's centre in object space (frame_set per frame is fine for a plot).
    com_local = np.linalg.inv(inputs.matrix_world) @ np.append(inputs.body.center_of_mass, 1.0)
    frames_x = []
    for f in inputs.frames:
        scene.frame_set(int(f))
        m = np.array(ball.matrix_world, dtype=np.float64)
        frames_x.append((m @ com_local)[:3])
    frames_x = np.array(frames_x)
    err = np.abs(frames_x - result.positions).max()
    log(f"baked centre of mass vs engine: max error {err:.2e} m")
    scene.frame_set(scene.frame_start)

    blend = os.path.join(out, "demo.blend")
    bpy.context.preferences.filepaths.save_version = 0   # no demo.blend1
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    log(f"saved {os.path.relpath(blend, ROOT)}")
    png = os.path.join(out, "demo.png")
    n = len(traj.contacts)
    plot(png, dense_t, dense_x, frames_x, traj.contacts,
         f"Ball thrown onto the floor: {len(inputs.frames)} frames baked, {n} contacts "
         f"(kappa = {ball.elastic_anim.kappa:.0f} N/m³, R = {ball.elastic_anim.damping:g} N s/m)")
    log(f"wrote {os.path.relpath(png, ROOT)}")

    import demo_refit  # tools/ is on sys.path (this script's folder)
    refit_png = demo_refit.run(bpy, ball, out, log)["png"]
    log(f"wrote {os.path.relpath(refit_png, ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
