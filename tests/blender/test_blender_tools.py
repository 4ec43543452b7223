"""tools/bake_blend.py on a saved .blend, as a subprocess with the venv's bpy."""

import json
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


def test_bake_blend_installs_and_bakes(ext, scene, extension_zip, tmp_path, worker_user):
    ball = add_icosphere(location=(0.0, 0.0, 2.0), name="Ball")
    ball.elastic_anim.initial_velocity = (1.0, 0.0, 0.0)
    add_icosphere(location=(4.0, 0.0, 2.0), name="Other")   # not enabled: not baked
    src = str(tmp_path / "scene.blend")
    out = str(tmp_path / "baked.blend")
    bpy.ops.wm.save_as_mainfile(filepath=src, copy=True)
    # --zip installs the extension unless an earlier run of the session did
    proc = _run([src, "--object", "Ball", "--save", out, "--zip", extension_zip], worker_user)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Ball: frames 1-48" in proc.stdout
    with bpy.data.libraries.load(out) as (data_from, _):
        assert "EA Ball" in data_from.actions
        assert "EA Other" not in data_from.actions
    # The same user folder again: the installed extension is enabled, no zip needed.
    proc = _run([out, "--object", "Nope"], worker_user)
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


def _save_shots(tmp_path):
    """good.blend: an enabled icosphere whose Floor of the last bake is gone (a warning);
    open.blend: an enabled open plane (its bake fails)."""
    ball = add_icosphere(location=(0.0, 0.0, 2.0), name="Ball")
    ball.elastic_anim.enabled = True
    ball.elastic_anim.bake["floor_name"] = "Gone Floor"
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "good.blend"), copy=True)
    bpy.data.objects.remove(ball)
    bpy.ops.mesh.primitive_plane_add(size=2, location=(0, 0, 2))
    bpy.context.active_object.elastic_anim.enabled = True
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "open.blend"), copy=True)
    return [str(tmp_path / n) for n in ("good.blend", "open.blend", "missing.blend")]


def _summary(path):
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def test_bake_blend_several_files_in_processes(ext, scene, extension_zip, tmp_path, worker_user):
    files = _save_shots(tmp_path)
    out = tmp_path / "out"
    proc = _run([*files, "--output-dir", str(out), "--jobs", "2", "--zip", extension_zip],
                worker_user)
    assert proc.returncode == 2, proc.stdout + proc.stderr            # the worst of 0, 1, 2
    assert "bake_blend: 1 of 3 files baked; failed: " in proc.stdout
    good, bad, missing = (_summary(out / f"{n}.bake.json") for n in ("good", "open", "missing"))
    assert good["exit_code"] == 0 and good["saved"] == str(out / "good.blend")
    assert good["file"] == files[0] and good["errors"] == [] and good["seconds"] > 0
    [ball] = good["objects"]
    assert ball["name"] == "Ball" and ball["baked"] and ball["contacts"] == good["contacts"] > 0
    assert (ball["frame_start"], ball["frame_end"]) == (1, 48)
    assert any("Floor 'Gone Floor'" in w for w in good["warnings"])
    assert bad["exit_code"] == 1 and bad["saved"] == str(out / "open.blend")
    assert bad["objects"][0]["baked"] is False and "mesh" in bad["errors"][0]
    assert missing["exit_code"] == 2 and missing["saved"] is None
    assert "no such file" in missing["errors"][0]
    with bpy.data.libraries.load(str(out / "good.blend")) as (data_from, _):
        assert "EA Ball" in data_from.actions


def test_bake_blend_one_failing_file_does_not_stop_the_next(ext, scene, extension_zip, tmp_path,
                                                            worker_user):
    good, bad, _ = _save_shots(tmp_path)
    junk = tmp_path / "junk.blend"
    junk.write_text("not a blend file")
    proc = _run([bad, str(junk), good, "--output-dir", str(tmp_path / "out"),
                 "--zip", extension_zip], worker_user)                # one process
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert _summary(tmp_path / "out" / "open.bake.json")["exit_code"] == 1
    assert "cannot open" in _summary(tmp_path / "out" / "junk.bake.json")["errors"][0]
    assert _summary(tmp_path / "out" / "good.bake.json")["objects"][0]["baked"]
    with bpy.data.libraries.load(str(tmp_path / "out" / "good.blend")) as (data_from, _):
        assert "EA Ball" in data_from.actions
    proc = _run([bad, good, "--save", str(tmp_path / "x.blend")], worker_user)
    assert proc.returncode == 2 and "--save and --summary take one file" in proc.stderr
