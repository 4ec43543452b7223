"""Compile tools/flamenco/elastic_anim_bake.js under node, and run its tasks without a farm.

``compile_job`` runs the job compiler script in ``flamenco_recorder.js`` (a stand-in for
Flamenco Manager's job compiler, see its header) and returns what it authored.
``python_argv`` turns a task's Blender command line into the same bake with the ``bpy``
module standing in for the ``blender`` executable. Used by tests/flamenco (node only) and
tests/blender/test_blender_farm.py (the tasks run for real).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
JOB_SCRIPT = os.path.join(ROOT, "tools", "flamenco", "elastic_anim_bake.js")
RECORDER = os.path.join(HERE, "flamenco_recorder.js")
BAKE_SCRIPT = os.path.join(ROOT, "tools", "bake_blend.py")
NODE_TIMEOUT = 60  # s
#: Blender options a task may put before the .blend file (the bpy module is always
#: background and never runs scripts from a file it opens with bake_blend.py)
BLENDER_FLAGS = {"-b", "--background", "-y", "--enable-autoexec", "-Y", "--disable-autoexec"}


def node() -> str:
    """The ``node`` executable; a clear failure when Node.js is not installed."""
    found = shutil.which("node")
    if found is None:
        raise RuntimeError("the Flamenco job tests need Node.js: install it (Debian: "
                           "apt-get install nodejs) so that `node` is on PATH")
    return found


def compile_job(settings: dict, variables: dict | None = None, script: str = JOB_SCRIPT) -> dict:
    """What ``script``'s ``compileJob`` authors for a job with these settings.

    Returns the recorder's JSON: ``{"jobType", "tasks": [{"name", "type", "commands":
    [{"type", "parameters", "argv"}], "dependencies"}], "printed"}``, or ``{"error": msg}``
    for a job the script (or the Manager's settings check) rejects.
    """
    job = {"name": "test job", "settings": settings, "variables": variables or {}}
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as fh:
        json.dump(job, fh)
    try:
        proc = subprocess.run([node(), RECORDER, script, fh.name], capture_output=True,
                              text=True, timeout=NODE_TIMEOUT)
    finally:
        os.remove(fh.name)
    if not proc.stdout.strip():
        raise RuntimeError(f"the recorder printed nothing: {proc.stderr}")
    result = json.loads(proc.stdout)
    assert ("error" in result) == (proc.returncode != 0), proc.stdout + proc.stderr
    return result


def python_argv(argv: list[str], python: str) -> list[str]:
    """``blender [FLAGS] FILE --python SCRIPT -- ARGS`` as ``python SCRIPT FILE ARGS``.

    Refuses anything else before the file, and a ``-y`` not overridden by a later ``-Y``
    (scripts in the .blend would run on a real Worker).
    """
    at = argv.index("--python")
    before, blendfile = argv[1:at - 1], argv[at - 1]
    unknown = [a for a in before if a not in BLENDER_FLAGS]
    assert not unknown, f"unexpected Blender options before the file: {unknown}"
    last_autoexec = [a for a in before if a in ("-y", "--enable-autoexec", "-Y",
                                                  "--disable-autoexec")][-1:]
    assert last_autoexec in (["-Y"], ["--disable-autoexec"]), f"autoexec not disabled: {argv}"
    assert argv[at + 2] == "--", argv
    return [python, argv[at + 1], blendfile, *argv[at + 3:]]


def run_in_order(tasks: list[dict]) -> list[dict]:
    """The tasks in an order a farm may run them: each after the tasks it depends on."""
    done, order = set(), []
    pending = list(tasks)
    while pending:
        ready = [t for t in pending if set(t["dependencies"]) <= done]
        assert ready, f"dependency cycle among {[t['name'] for t in pending]}"
        for task in ready:
            order.append(task)
            done.add(task["name"])
            pending.remove(task)
    return order
