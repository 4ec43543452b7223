#!/usr/bin/env python3
"""Bake Elastic Anim objects of a .blend file headless, and save it.

Inside Blender (the extension installed and enabled in that Blender)::

    blender -b FILE.blend -P tools/bake_blend.py -- [--object NAME ...] [--save OUT.blend]

With Blender as a Python module (``pip install bpy``)::

    python tools/bake_blend.py FILE.blend [--object NAME ...] [--save OUT.blend] [--zip ZIP]

In the module case the extension is taken from the Blender user folder in use (set
``BLENDER_USER_RESOURCES`` to choose one): enabled if it is installed there, else installed
from ``--zip`` or from this checkout's ``dist/elastic_anim-*-<platform>.zip`` (``make build``).

Objects baked: every ``--object``; without it every object with ``elastic_anim.enabled``;
if none is enabled, the active object. Without ``--save`` the file is saved in place.
Exit status: 0 all baked, 1 a bake failed (its error is printed), 2 bad arguments.
"""

from __future__ import annotations

import argparse
import glob
import os
import platform
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXT_ID = "elastic_anim"


def log(msg: str) -> None:
    print(f"bake_blend: {msg}", flush=True)


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="bake_blend.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("file", nargs="?", help=".blend to open (optional inside Blender)")
    parser.add_argument("--object", action="append", default=[], metavar="NAME",
                        help="object to bake (repeatable)")
    parser.add_argument("--save", metavar="OUT.blend", help="save here instead of in place")
    parser.add_argument("--zip", help="extension zip to install if it is not installed")
    return parser.parse_args(argv)


def script_argv() -> list[str]:
    """Our arguments: after ``--`` inside Blender, else everything after the script."""
    if "--" in sys.argv:
        return sys.argv[sys.argv.index("--") + 1:]
    if os.path.basename(sys.argv[0]) == os.path.basename(__file__):
        return sys.argv[1:]          # python tools/bake_blend.py ...
    return []                        # blender -b FILE.blend -P tools/bake_blend.py


def this_platform() -> str:
    system = {"darwin": "macos"}.get(platform.system().lower(), platform.system().lower())
    machine = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64"}.get(
        platform.machine().lower(), platform.machine().lower())
    return f"{system}-{machine}"


def ensure_extension(zip_path: str | None) -> None:
    """Make ``bpy.ops.elastic_anim`` available: enable the installed extension or install it."""
    import addon_utils
    import bpy
    if hasattr(bpy.types, "ELASTIC_ANIM_OT_bake"):
        return
    for repo in bpy.context.preferences.extensions.repos:
        if repo.enabled and os.path.isdir(os.path.join(repo.directory, EXT_ID)):
            module = f"bl_ext.{repo.module}.{EXT_ID}"
            addon_utils.enable(module, default_set=True, handle_error=None)
            if hasattr(bpy.types, "ELASTIC_ANIM_OT_bake"):
                log(f"enabled {module}")
                return
    if zip_path is None:
        hits = sorted(glob.glob(os.path.join(ROOT, "dist", f"{EXT_ID}-*-{this_platform()}.zip")),
                      key=os.path.getmtime)
        if not hits:
            raise SystemExit("bake_blend: the extension is not installed and no zip was found; "
                             "run `make build` or pass --zip")
        zip_path = hits[-1]
    log(f"installing {zip_path}")
    result = bpy.ops.extensions.package_install_files(
        filepath=os.path.abspath(zip_path), repo="user_default", enable_on_install=True)
    if result != {'FINISHED'} or not hasattr(bpy.types, "ELASTIC_ANIM_OT_bake"):
        raise SystemExit(f"bake_blend: could not install {zip_path}")


def objects_to_bake(names: list[str]) -> list[str]:
    import bpy
    if names:
        missing = [n for n in names if n not in bpy.data.objects]
        if missing:
            raise SystemExit(f"bake_blend: no object named {', '.join(missing)}")
        return names
    enabled = [o.name for o in bpy.context.scene.objects
               if o.type == 'MESH' and o.elastic_anim.enabled]
    if enabled:
        return enabled
    active = bpy.context.view_layer.objects.active
    if active is not None and active.type == 'MESH':
        return [active.name]
    raise SystemExit("bake_blend: nothing to bake: pass --object NAME or enable Elastic Anim "
                     "on an object")


def main() -> int:
    try:
        args = parse_args(script_argv())
    except SystemExit as exc:
        return 2 if exc.code else 0
    import bpy
    try:
        if args.file and os.path.abspath(args.file) != os.path.abspath(bpy.data.filepath or "."):
            if not os.path.isfile(args.file):
                raise SystemExit(f"bake_blend: no such file: {args.file}")
            bpy.ops.wm.open_mainfile(filepath=os.path.abspath(args.file))
        if not bpy.data.filepath and not args.save:
            raise SystemExit("bake_blend: no .blend given: pass FILE.blend or --save OUT.blend")
        ensure_extension(args.zip)
        names = objects_to_bake(args.object)
    except SystemExit as exc:
        print(exc, file=sys.stderr)
        return 2
    failed = 0
    for name in names:
        try:
            bpy.ops.elastic_anim.bake(object_name=name)
            state = bpy.data.objects[name].elastic_anim.bake
            log(f"{name}: frames {state.frame_start}-{state.frame_end}, "
                f"{state.contacts} contacts, {state.seconds:.2f} s")
        except RuntimeError as err:
            failed += 1
            print(f"bake_blend: {name}: {str(err).strip()}", file=sys.stderr)
    out = os.path.abspath(args.save) if args.save else bpy.data.filepath
    bpy.ops.wm.save_as_mainfile(filepath=out)
    log(f"saved {out}")
    return 1 if failed else 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    bpy_module = sys.modules.get("bpy")
    if ("--" not in sys.argv and bpy_module is not None
            and bpy_module.app.version < (5, 0, 0)):
        # bpy < 5.0 as a Python module can segfault while the interpreter shuts down with
        # add-on classes registered; everything is saved by now, so skip the teardown.
        os._exit(code)
    sys.exit(code)
