"""tools/bake_blend.py on a saved .blend, as a subprocess with the venv's bpy."""

import os
import subprocess
import sys
import tempfile

import bpy

from blender_helpers import ROOT, add_icosphere


def _run(args, user_dir):
    env = dict(os.environ, BLENDER_USER_RESOURCES=user_dir)
    return subprocess.run([sys.executable, os.path.join(ROOT, "tools", "bake_blend.py"), *args],
                          env=env, capture_output=True, text=True, timeout=240)


def test_bake_blend_installs_and_bakes(ext, scene, extension_zip, tmp_path):
    ball = add_icosphere(location=(0.0, 0.0, 2.0), name="Ball")
    ball.elastic_anim.initial_velocity = (1.0, 0.0, 0.0)
    add_icosphere(location=(4.0, 0.0, 2.0), name="Other")   # not enabled: not baked
    src = str(tmp_path / "scene.blend")
    out = str(tmp_path / "baked.blend")
    bpy.ops.wm.save_as_mainfile(filepath=src, copy=True)
    with tempfile.TemporaryDirectory(prefix="ea_bake_blend_user_") as user:
        proc = _run([src, "--object", "Ball", "--save", out, "--zip", extension_zip], user)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert "Ball: frames 1-48" in proc.stdout
        with bpy.data.libraries.load(out) as (data_from, _):
            assert "EA Ball" in data_from.actions
            assert "EA Other" not in data_from.actions
        # Second run in the same user folder: the installed extension is enabled, no zip needed.
        proc = _run([out, "--object", "Nope"], user)
        assert proc.returncode == 2 and "no object named Nope" in proc.stderr


def test_bake_blend_reports_a_failing_bake(ext, scene, tmp_path, extension_zip):
    bpy.ops.mesh.primitive_plane_add(size=2, location=(0, 0, 2))   # open mesh
    bpy.context.active_object.name = "Sheet"
    src = str(tmp_path / "open.blend")
    bpy.ops.wm.save_as_mainfile(filepath=src, copy=True)
    with tempfile.TemporaryDirectory(prefix="ea_bake_blend_user_") as user:
        proc = _run([src, "--object", "Sheet", "--save", str(tmp_path / "o.blend"),
                     "--zip", extension_zip], user)
    assert proc.returncode == 1
    assert "bake_blend: Sheet: Error:" in proc.stderr and "mesh" in proc.stderr
