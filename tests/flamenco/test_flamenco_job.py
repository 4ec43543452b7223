"""The Flamenco job type tools/flamenco/elastic_anim_bake.js, compiled under node.

The recorder (flamenco_recorder.js) plays Flamenco Manager's part: job settings in, the
tasks and commands the script authors out; these tests check the tasks and the exact
command lines a Worker would run.
"""

import os

import pytest

from flamenco_job import BAKE_SCRIPT, RECORDER, compile_job, python_argv, run_in_order

SCRIPT = "/farm/elastic_anim/tools/bake_blend.py"
VARIABLES = {"blender": "/opt/blender/blender", "blenderArgs": "-b -y"}


def settings(**overrides):
    base = {"blendfile": "/farm/shots/sh010.blend", "bake_script": SCRIPT,
            "output_dir": "/farm/baked"}
    base.update(overrides)
    return base


def test_job_type_settings():
    job = compile_job(settings())
    jt = job["jobType"]
    assert jt["name"] == "elastic-anim-bake" and jt["label"] == "Elastic Anim Bake"
    keys = {s["key"]: s for s in jt["settings"]}
    assert list(keys) == ["blendfile", "more_blendfiles", "object_lists", "output_dir",
                          "bake_script", "extension_zip"]
    assert all(s["type"] == "string" and s.get("description") for s in keys.values())
    assert {k for k, s in keys.items() if s.get("required")} == {"blendfile", "bake_script"}
    assert keys["output_dir"]["subtype"] == "dir_path"


def test_one_file_one_task_with_the_blender_command_line():
    job = compile_job(settings(), VARIABLES)
    assert job["printed"] == ["elastic-anim-bake: 1 file(s), 1 object list(s) each"]
    [task] = job["tasks"]
    assert (task["name"], task["type"], task["dependencies"]) == ("bake-1-sh010", "blender", [])
    [cmd] = task["commands"]
    assert cmd["type"] == "blender-render"
    p = cmd["parameters"]
    assert (p["exe"], p["exeArgs"]) == ("{blender}", "{blenderArgs}")
    assert p["argsBefore"] == ["-b", "--disable-autoexec"]
    assert p["blendfile"] == "/farm/shots/sh010.blend"
    assert p["args"] == ["--python", SCRIPT, "--", "--save", "/farm/baked/sh010.blend",
                         "--summary", "/farm/baked/sh010.bake.json"]
    # {exe} {exeArgs} {argsBefore} {blendfile} {args}, the Manager's variables expanded:
    # the -y of blenderArgs comes before --disable-autoexec, which wins
    assert cmd["argv"] == ["/opt/blender/blender", "-b", "-y", "-b", "--disable-autoexec",
                           "/farm/shots/sh010.blend", "--python", SCRIPT, "--",
                           "--save", "/farm/baked/sh010.blend",
                           "--summary", "/farm/baked/sh010.bake.json"]
    assert python_argv(cmd["argv"], "py") == [
        "py", SCRIPT, "/farm/shots/sh010.blend", "--save", "/farm/baked/sh010.blend",
        "--summary", "/farm/baked/sh010.bake.json"]


def test_several_files_are_independent_tasks():
    job = compile_job(settings(more_blendfiles="/farm/shots/sh020.blend;\n /farm/b/sh030.blend"
                                               "\n/farm/shots/sh010.blend",
                               extension_zip="/farm/ea.zip"), VARIABLES)
    names = [t["name"] for t in job["tasks"]]
    assert names == ["bake-1-sh010", "bake-2-sh020", "bake-3-sh030"]   # sh010 once
    for task, stem in zip(job["tasks"], ("sh010", "sh020", "sh030")):
        assert task["dependencies"] == []
        args = task["commands"][0]["parameters"]["args"]
        assert args[3:] == ["--save", f"/farm/baked/{stem}.blend",
                            "--summary", f"/farm/baked/{stem}.bake.json", "--zip", "/farm/ea.zip"]
    assert job["tasks"][2]["commands"][0]["parameters"]["blendfile"] == "/farm/b/sh030.blend"


def test_object_lists_run_one_after_the_other_on_the_saved_file():
    job = compile_job(settings(object_lists="Ball, Cube ;Sphere;;"), VARIABLES)
    first, second = job["tasks"]
    assert (first["name"], second["name"]) == ("bake-1-sh010.part1", "bake-1-sh010.part2")
    assert first["dependencies"] == [] and second["dependencies"] == ["bake-1-sh010.part1"]
    p1, p2 = (t["commands"][0]["parameters"] for t in (first, second))
    assert p1["blendfile"] == "/farm/shots/sh010.blend"
    assert p2["blendfile"] == "/farm/baked/sh010.blend"       # what part 1 saved
    assert p1["args"][3:] == ["--save", "/farm/baked/sh010.blend", "--summary",
                              "/farm/baked/sh010.part1.bake.json", "--object=Ball",
                              "--object=Cube"]
    assert p2["args"][3:] == ["--save", "/farm/baked/sh010.blend", "--summary",
                              "/farm/baked/sh010.part2.bake.json", "--object=Sphere"]
    assert [t["name"] for t in run_in_order(list(reversed(job["tasks"])))] == [
        first["name"], second["name"]]


def test_empty_output_dir_saves_in_place():
    job = compile_job(settings(output_dir=""))
    args = job["tasks"][0]["commands"][0]["parameters"]["args"]
    assert args[3:] == ["--save", "/farm/shots/sh010.blend",
                        "--summary", "/farm/shots/sh010.bake.json"]


@pytest.mark.parametrize("overrides, message", [
    ({"bake_script": ""}, "required setting bake_script is missing"),
    ({"blendfile": ""}, "required setting blendfile is missing"),
    ({"more_blendfiles": "/other/sh010.blend"}, "would both be saved as /farm/baked/sh010.blend"),
])
def test_rejected_jobs(overrides, message):
    job = compile_job(settings(**overrides))
    assert message in job["error"]


def test_the_recorder_checks_the_author_api(tmp_path):
    bad = tmp_path / "bad_job.js"
    bad.write_text('const JOB_TYPE = {label: "Bad", settings: []};\n'
                   'function compileJob(job) {\n'
                   '  const t = author.Task("t", "misc");\n'
                   '  t.addCommand(author.Command("exec", {exe: "ls", args: "-l"}));\n'
                   '  job.addTask(t);\n}\n')
    assert "parameter args must be strings" in compile_job({}, script=str(bad))["error"]
    bad.write_text('const JOB_TYPE = {label: "Bad", settings: []};\n')
    assert "no compileJob(job) function" in compile_job({}, script=str(bad))["error"]
    assert os.path.isfile(RECORDER) and os.path.isfile(BAKE_SCRIPT)
