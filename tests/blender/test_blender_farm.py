"""Farm bakes: the Flamenco job's command lines, run for real with the bpy module as Blender.

The job compiler (tools/flamenco/elastic_anim_bake.js) runs under node against the recorder
of tests/flamenco; each task's ``{blender} ... FILE --python tools/bake_blend.py -- ARGS``
then runs as ``python tools/bake_blend.py FILE ARGS`` with this venv's bpy, in dependency
order, as Workers would. The saved files must hold the baked keyframes.
"""

import json
import os
import subprocess
import sys
import time

import bpy

from blender_helpers import ROOT, add_icosphere

sys.path.insert(0, os.path.join(ROOT, "tests", "flamenco"))
from flamenco_job import BAKE_SCRIPT, compile_job, python_argv, run_in_order  # noqa: E402

TASK_TIMEOUT = 240  # s
VARIABLES = {"blender": "blender", "blenderArgs": "-b -y"}   # Flamenco's default blenderArgs


def save_shot(path, names):
    """A .blend with one enabled icosphere per name, 3 m apart, launched sideways."""
    for i, name in enumerate(names):
        obj = add_icosphere(location=(3.0 * i, 0.0, 2.0), name=name)
        obj.elastic_anim.enabled = True
        obj.elastic_anim.initial_velocity = (1.0, 0.0, 0.0)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    for name in names:
        bpy.data.objects.remove(bpy.data.objects[name])


def run_tasks(job, user):
    """Every task's command, in dependency order, as a Worker would; seconds per task."""
    env = dict(os.environ, BLENDER_USER_RESOURCES=user)
    seconds = []
    for task in run_in_order(job["tasks"]):
        [cmd] = task["commands"]
        start = time.perf_counter()
        proc = subprocess.run(python_argv(cmd["argv"], sys.executable), env=env,
                              capture_output=True, text=True, timeout=TASK_TIMEOUT)
        seconds.append(time.perf_counter() - start)
        assert proc.returncode == 0, f"{task['name']}: {proc.stdout}{proc.stderr}"
    return seconds


def keyframes(path):
    """{action name: number of keyframes} of the motion actions (``EA NAME``) in ``path``.

    The squash's shape-key actions (``EA NAME Squash``) are left out.
    """
    with bpy.data.libraries.load(str(path)) as (src, dst):
        dst.actions = [n for n in src.actions
                       if n.startswith("EA ") and not n.endswith(" Squash")]
    counts = {}
    for action in dst.actions:
        if "slots" in bpy.types.Action.bl_rna.properties:
            curves = [fc for layer in action.layers for strip in layer.strips
                      for bag in strip.channelbags for fc in bag.fcurves]
        else:
            curves = list(action.fcurves)
        counts[action.name] = sum(len(fc.keyframe_points) for fc in curves)
        bpy.data.actions.remove(action)
    return counts


def summary(path):
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def test_farm_job_bakes_two_files(ext, scene, extension_zip, tmp_path, worker_user):
    save_shot(tmp_path / "sh010.blend", ["Ball"])
    save_shot(tmp_path / "sh020.blend", ["Drop", "Spin"])
    out = tmp_path / "baked"
    job = compile_job({"blendfile": str(tmp_path / "sh010.blend"),
                       "more_blendfiles": str(tmp_path / "sh020.blend"),
                       "output_dir": str(out), "bake_script": BAKE_SCRIPT,
                       "extension_zip": extension_zip}, VARIABLES)
    assert [t["name"] for t in job["tasks"]] == ["bake-1-sh010", "bake-2-sh020"]
    seconds = run_tasks(job, worker_user)
    print(f"farm tasks: {', '.join(f'{s:.1f} s' for s in seconds)}")
    for name, objects in (("sh010", ["Ball"]), ("sh020", ["Drop", "Spin"])):
        counts = keyframes(out / f"{name}.blend")
        assert set(counts) == {f"EA {o}" for o in objects} and min(counts.values()) > 0
    assert keyframes(tmp_path / "sh010.blend") == {}            # the source is untouched
    report = summary(out / "sh020.bake.json")
    assert report["exit_code"] == 0 and report["saved"] == str(out / "sh020.blend")
    assert [o["name"] for o in report["objects"]] == ["Drop", "Spin"]
    assert all(o["baked"] and o["frame_end"] == 48 for o in report["objects"])
    assert report["contacts"] == sum(o["contacts"] for o in report["objects"]) > 0
    assert report["errors"] == [] and report["seconds"] > 0


def test_farm_job_object_lists_bake_one_file_in_turn(ext, scene, tmp_path, worker_user):
    save_shot(tmp_path / "sh030.blend", ["Drop", "Spin"])
    job = compile_job({"blendfile": str(tmp_path / "sh030.blend"), "object_lists": "Spin;Drop",
                       "bake_script": BAKE_SCRIPT}, VARIABLES)    # in place
    assert [t["dependencies"] for t in job["tasks"]] == [[], ["bake-1-sh030.part1"]]
    run_tasks(job, worker_user)
    counts = keyframes(tmp_path / "sh030.blend")
    assert set(counts) == {"EA Drop", "EA Spin"} and min(counts.values()) > 0
    parts = [summary(tmp_path / f"sh030.part{k}.bake.json") for k in (1, 2)]
    assert [[o["name"] for o in p["objects"]] for p in parts] == [["Spin"], ["Drop"]]
