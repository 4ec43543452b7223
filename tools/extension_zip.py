"""The built linux-x64 extension zip: where it is, rebuilding it when stale, installing it;
and the throwaway Blender user folders it is installed into (removed when the process exits).

Shared by the Blender tests (tests/blender/conftest.py) and the benchmarks that drive the
installed extension (bench/bench_bake.py), so both always test what ``make build`` ships.
"""

from __future__ import annotations

import atexit
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: what goes into the zip (a newer file here means the zip is stale)
SOURCES = ("__init__.py", "blender_manifest.toml", "operators", "ui", "elastic_anim",
           "requirements.txt")
MODULE = "bl_ext.user_default.elastic_anim"


def throwaway_user_folder(prefix: str) -> str:
    """A new empty Blender user folder, made the one bpy uses (call before importing bpy).

    Installing the zip unpacks its wheels there (about 0.5 GB), so the folder is removed when
    the process exits: a run of the benchmarks or tests leaves nothing behind in the temp dir.
    """
    folder = tempfile.mkdtemp(prefix=prefix)
    os.environ["BLENDER_USER_RESOURCES"] = folder
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return folder


def zip_path() -> str:
    """``dist/elastic_anim-<version>-linux-x64.zip`` as ``make build`` writes it."""
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as fh:
        manifest = tomllib.load(fh)
    return os.path.join(ROOT, "dist", f"{manifest['id']}-{manifest['version']}-linux-x64.zip")


def newest_source_mtime() -> float:
    newest = 0.0
    for name in SOURCES:
        path = os.path.join(ROOT, name)
        if os.path.isfile(path):
            newest = max(newest, os.path.getmtime(path))
        for folder, dirs, files in os.walk(path):
            dirs[:] = [d for d in dirs if d != "__pycache__"]
            for f in files:
                if f.endswith((".py", ".toml")):
                    newest = max(newest, os.path.getmtime(os.path.join(folder, f)))
    return newest


def ensure_built(stdout=None) -> str:
    """Path of the zip, rebuilt with tools/build_extension.py when missing or stale."""
    path = zip_path()
    if not os.path.isfile(path) or os.path.getmtime(path) < newest_source_mtime():
        subprocess.run([sys.executable, os.path.join(ROOT, "tools", "build_extension.py"),
                        "--platform", "linux-x64"], check=True, stdout=stdout)
    return path


def install(path: str) -> None:
    """Install and enable the zip in the running bpy (BLENDER_USER_RESOURCES decides where)."""
    import bpy
    result = bpy.ops.extensions.package_install_files(
        filepath=path, repo="user_default", enable_on_install=True)
    if result != {'FINISHED'}:
        raise RuntimeError(f"installing {path} failed: {result}")
