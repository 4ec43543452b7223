#!/usr/bin/env python3
"""Bake Elastic Anim objects of .blend files headless, save them, and say what happened.

Inside Blender (the extension installed and enabled in that Blender)::

    blender -b FILE.blend -P tools/bake_blend.py -- [--object NAME ...] [--save OUT.blend]
    blender -b -P tools/bake_blend.py -- A.blend B.blend ... [--output-dir DIR] [--jobs N]

With Blender as a Python module (``pip install bpy``)::

    python tools/bake_blend.py FILE.blend [FILE.blend ...] [--object NAME ...]
        [--save OUT.blend | --output-dir DIR] [--summary OUT.json] [--jobs N] [--zip ZIP]

In the module case the extension is taken from the Blender user folder in use (set
``BLENDER_USER_RESOURCES`` to choose one): enabled if it is installed there, else installed
from ``--zip`` or from this checkout's ``dist/elastic_anim-*-<platform>.zip`` (``make build``).

Objects baked: every ``--object``; without it every object with ``elastic_anim.enabled``;
if none is enabled, the active object. Saved to ``--save`` (one file only), else into
``--output-dir`` under the same file name, else in place. Files are opened with scripts
disabled: nothing stored in a .blend runs. Several files are baked one after the other, or
``--jobs N`` at a time in N processes of their own; a failure in one file does not stop the
others.

Every file gets a JSON summary, ``--summary`` (one file only) or the saved file's name with
``.bake.json`` for ``.blend``: ``{"version": 1, "file", "saved" (null: not saved),
"exit_code", "seconds" (wall, open to save), "blender", "objects": [{"name", "baked",
"frame_start", "frame_end", "contacts", "seconds" (the bake's own), "error"}], "contacts",
"warnings": [str], "errors": [str]}``.
Exit status: 0 all baked, 1 a bake failed (its error is printed), 2 bad arguments or a file
that could not be opened or named a missing object; with several files, the worst of them.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import glob
import io
import json
import os
import platform
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXT_ID = "elastic_anim"
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
SUMMARY_VERSION = 1
SUMMARY_SUFFIX = ".bake.json"
#: operator reports as Blender prints them when an operator is called from Python
WARNING_PREFIX, ERROR_PREFIX = "Warning: ", "Error: "


class FileError(Exception):
    """A file that cannot be baked at all (exit 2): missing, no such object, nothing to bake."""


def log(msg: str) -> None:
    print(f"bake_blend: {msg}", flush=True)


def parse_args(argv: list[str]) -> argparse.Namespace:
    """The command line; a wrong combination exits 2 like any argparse error."""
    parser = argparse.ArgumentParser(prog="bake_blend.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="*", metavar="FILE",
                        help=".blend files to bake (none inside Blender: the open file)")
    parser.add_argument("--object", action="append", default=[], metavar="NAME",
                        help="object to bake (repeatable; the same names in every file)")
    parser.add_argument("--save", metavar="OUT.blend", help="save here (one file only)")
    parser.add_argument("--output-dir", metavar="DIR", help="save each file into DIR")
    parser.add_argument("--summary", metavar="OUT.json", help="JSON summary here (one file only)")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="bake N files at a time, each in a process of its own (default 1)")
    parser.add_argument("--zip", help="extension zip to install if it is not installed")
    args = parser.parse_args(argv)
    if len(args.files) > 1 and (args.save or args.summary):
        parser.error("--save and --summary take one file; use --output-dir for several")
    if args.save and args.output_dir:
        parser.error("--save and --output-dir exclude each other")
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    names = [os.path.basename(f) for f in args.files]
    if args.output_dir and len(set(names)) < len(names):
        parser.error("--output-dir: two files have the same name")
    return args


def run_as_python() -> bool:
    """True for ``python tools/bake_blend.py`` (bpy module), False inside a Blender binary."""
    return os.path.basename(sys.argv[0]) == os.path.basename(__file__)


def script_argv() -> list[str]:
    """Our arguments: after ``--`` inside Blender, else everything after the script."""
    if "--" in sys.argv:
        return sys.argv[sys.argv.index("--") + 1:]
    if run_as_python():
        return sys.argv[1:]          # python tools/bake_blend.py ...
    return []                        # blender -b FILE.blend -P tools/bake_blend.py


def this_platform() -> str:
    system = {"darwin": "macos"}.get(platform.system().lower(), platform.system().lower())
    machine = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64"}.get(
        platform.machine().lower(), platform.machine().lower())
    return f"{system}-{machine}"


def ensure_extension(zip_path: str | None) -> None:
    """Make ``bpy.ops.elastic_anim`` available: enable the installed extension or install it."""
    import bpy  # first: addon_utils is on sys.path once bpy is imported

    import addon_utils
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
            raise FileError(f"bake_blend: no object named {', '.join(missing)}")
        return names
    enabled = [o.name for o in bpy.context.scene.objects
               if o.type == 'MESH' and o.elastic_anim.enabled]
    if enabled:
        return enabled
    active = bpy.context.view_layer.objects.active
    if active is not None and active.type == 'MESH':
        return [active.name]
    raise FileError("bake_blend: nothing to bake: pass --object NAME or enable Elastic Anim "
                    "on an object")


def output_path(args: argparse.Namespace, src: str | None) -> str | None:
    """Where ``src`` is saved (None: in place, the open file's own path)."""
    if args.save:
        return os.path.abspath(args.save)
    if args.output_dir and src:
        return os.path.abspath(os.path.join(args.output_dir, os.path.basename(src)))
    return os.path.abspath(src) if src else None


def summary_path(args: argparse.Namespace, saved: str) -> str:
    """The summary of the file saved at ``saved``: ``--summary`` or ``NAME.bake.json``."""
    if args.summary:
        return os.path.abspath(args.summary)
    stem = saved[:-len(".blend")] if saved.lower().endswith(".blend") else saved
    return stem + SUMMARY_SUFFIX


def new_summary(src: str | None) -> dict:
    """An empty summary of one file (see the module docstring for the fields)."""
    import bpy
    return {"version": SUMMARY_VERSION, "file": os.path.abspath(src) if src else None,
            "saved": None, "exit_code": EXIT_OK, "seconds": 0.0,
            "blender": bpy.app.version_string, "objects": [], "contacts": 0,
            "warnings": [], "errors": []}


def write_summary(summary: dict, path: str) -> None:
    """Write ``summary`` as JSON to ``path`` (whole or not at all)."""
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2)
        fh.write("\n")
    os.replace(tmp, path)


class Tee(io.TextIOBase):
    """A text stream writing to ``stream`` and keeping a copy (operator reports go to stdout)."""

    def __init__(self, stream):
        self.stream, self.copy = stream, io.StringIO()

    def write(self, text: str) -> int:
        self.copy.write(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()


def bake_object(name: str, summary: dict) -> bool:
    """Bake one object; its entry, warnings and error go into ``summary``. True if baked."""
    import bpy
    entry = {"name": name, "baked": False, "frame_start": None, "frame_end": None,
             "contacts": 0, "seconds": 0.0, "error": None}
    summary["objects"].append(entry)
    tee = Tee(sys.stdout)
    try:
        with contextlib.redirect_stdout(tee):
            bpy.ops.elastic_anim.bake(object_name=name)
    except RuntimeError as err:
        entry["error"] = str(err).strip()
        summary["errors"].append(f"{name}: {entry['error']}")
        print(f"bake_blend: {name}: {entry['error']}", file=sys.stderr)
    finally:
        summary["warnings"] += [line[len(WARNING_PREFIX):] for line in
                                tee.copy.getvalue().splitlines()
                                if line.startswith(WARNING_PREFIX)]
    if entry["error"] is not None:
        return False
    state = bpy.data.objects[name].elastic_anim.bake
    entry.update(baked=True, frame_start=state.frame_start, frame_end=state.frame_end,
                 contacts=state.contacts, seconds=round(state.seconds, 3))
    summary["contacts"] += state.contacts
    log(f"{name}: frames {state.frame_start}-{state.frame_end}, "
        f"{state.contacts} contacts, {state.seconds:.2f} s")
    return True


def open_blend(src: str | None, save: str | None) -> None:
    """Open ``src`` with its scripts disabled (unless it is the open file); check a save target."""
    import bpy
    if src and os.path.abspath(src) != os.path.abspath(bpy.data.filepath or "."):
        if not os.path.isfile(src):
            raise FileError(f"bake_blend: no such file: {src}")
        try:
            bpy.ops.wm.open_mainfile(filepath=os.path.abspath(src), load_ui=False,
                                     use_scripts=False)
        except RuntimeError as err:                  # not a .blend, or a damaged one
            raise FileError(f"bake_blend: cannot open {src}: {str(err).strip()}") from None
    if not bpy.data.filepath and not save:
        raise FileError("bake_blend: no .blend given: pass FILE.blend or --save OUT.blend")


def bake_file(src: str | None, args: argparse.Namespace) -> int:
    """Open, bake, save one file and write its summary; the file's exit status."""
    import bpy
    start = time.perf_counter()
    summary = new_summary(src)
    out = output_path(args, src)
    try:
        open_blend(src, args.save)
        out = output_path(args, src or bpy.data.filepath)
        summary["file"] = summary["file"] or bpy.data.filepath
        names = objects_to_bake(args.object)
    except (FileError, SystemExit) as exc:
        print(exc, file=sys.stderr)
        summary["errors"].append(str(exc))
        summary["exit_code"] = EXIT_USAGE
    else:
        failed = sum(not bake_object(name, summary) for name in names)
        summary["exit_code"] = EXIT_FAILED if failed else EXIT_OK
        try:
            os.makedirs(os.path.dirname(out), exist_ok=True)
            bpy.ops.wm.save_as_mainfile(filepath=out)
        except (OSError, RuntimeError) as err:
            summary["errors"].append(f"bake_blend: cannot save {out}: {str(err).strip()}")
            summary["exit_code"] = EXIT_FAILED
            print(summary["errors"][-1], file=sys.stderr)
        else:
            summary["saved"] = out
            log(f"saved {out}")
    summary["seconds"] = round(time.perf_counter() - start, 3)
    if out:
        write_summary(summary, summary_path(args, out))
    return summary["exit_code"]


def child_command(src: str, args: argparse.Namespace) -> list[str]:
    """The command that bakes ``src`` alone, in a process of its own, like this one was run."""
    opts = [f"--object={name}" for name in args.object]
    out = output_path(args, src)
    opts += ["--save", out, "--summary", summary_path(args, out)]
    if args.zip:
        opts += ["--zip", os.path.abspath(args.zip)]
    script = os.path.abspath(__file__)
    if run_as_python():
        return [sys.executable, script, os.path.abspath(src), *opts]
    import bpy
    return [bpy.app.binary_path, "-b", "--disable-autoexec", "--python", script, "--",
            os.path.abspath(src), *opts]


def bake_in_child(src: str, args: argparse.Namespace) -> int:
    """Bake ``src`` in a child process; its output is printed whole when it ends.

    A child that crashes (no summary, or a status other than 0, 1, 2) has that added to its
    summary here, which then exits 1.
    """
    out = output_path(args, src)
    proc = subprocess.run(child_command(src, args), capture_output=True, text=True)
    sys.stdout.write(proc.stdout)
    sys.stderr.write(proc.stderr)
    path = summary_path(args, out)
    if proc.returncode in (EXIT_OK, EXIT_FAILED, EXIT_USAGE) and os.path.isfile(path):
        return proc.returncode
    summary = new_summary(src)                 # a crash: say so in the summary
    with contextlib.suppress(FileNotFoundError, ValueError):
        with open(path, encoding="utf-8") as fh:
            summary = json.load(fh)
    summary["exit_code"] = max(summary["exit_code"], EXIT_FAILED)
    summary["errors"].append(f"bake process exited with status {proc.returncode}")
    write_summary(summary, path)
    return summary["exit_code"]


def bake_all(args: argparse.Namespace) -> int:
    """Every file (in this process, or ``--jobs`` at a time in children); the worst status."""
    files = args.files or [None]
    try:
        ensure_extension(args.zip)   # once, before any child: they find it installed
    except SystemExit as exc:
        print(exc, file=sys.stderr)
        return EXIT_USAGE
    if args.jobs == 1 or len(files) == 1:
        codes = [bake_file(src, args) for src in files]
    else:
        for stale in (summary_path(args, output_path(args, src)) for src in files):
            with contextlib.suppress(FileNotFoundError):
                os.remove(stale)
        with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
            codes = list(pool.map(lambda src: bake_in_child(src, args), files))
    if len(files) > 1:
        failed = [f for f, c in zip(files, codes) if c != EXIT_OK]
        log(f"{len(files) - len(failed)} of {len(files)} files baked"
            + (f"; failed: {', '.join(failed)}" if failed else ""))
    return max(codes)


def main() -> int:
    try:
        args = parse_args(script_argv())
    except SystemExit as exc:
        return EXIT_USAGE if exc.code else EXIT_OK
    return bake_all(args)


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
