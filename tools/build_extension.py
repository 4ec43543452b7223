#!/usr/bin/env python3
"""Build the installable extension zips with Blender's own extension builder.

Usage::

    python tools/build_extension.py                      # all four platforms
    python tools/build_extension.py --platform linux-x64 # only one (what `make build` does)

Writes ``dist/elastic_anim-<version>-<platform>.zip`` for each platform in
``linux-x64``, ``windows-x64``, ``macos-arm64``, ``macos-x64``.

Steps:

1. The runtime wheels the extension bundles (scipy, trimesh, threadpoolctl, and numba with
   llvmlite where they have wheels: ``JIT_PLATFORMS``; the versions pinned in
   ``requirements.txt``; numpy is never bundled, Blender ships it) are fetched for CPython
   3.11 (Blender 4.2-5.0) and 3.13 (Blender 5.1-5.3) of each platform with
   ``pip download --only-binary=:all: --no-deps`` into ``build/wheels/<platform>/cp3XX/``.
   A later build finds them there and needs no network.  One zip lists both sets; Blender
   keeps, when it installs the zip, the wheels whose tags match its own Python.
2. A copy of the source is staged in ``build/stage/`` (dev files left out with the manifest's
   own ``[build] paths_exclude_pattern``, using Blender's own pattern matcher) with a generated
   ``blender_manifest.toml`` that adds ``platforms = [...]`` and ``wheels = [...]``.
3. Blender's ``blender_ext.py`` (shipped in the ``bpy`` wheel, run under this plain Python)
   validates the staged source, builds one zip per platform (``--split-platforms``, which also
   filters the wheel list of each zip) and validates every zip it wrote.

Only the Python standard library is needed, plus an installed ``bpy`` wheel for the builder
(``--blender-ext PATH`` to point at another copy of ``blender_ext.py``).
"""

from __future__ import annotations

import argparse

try:
    import fcntl  # POSIX: serialise concurrent builds
except ImportError:  # Windows: no lock
    fcntl = None
import glob
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: Blender platform -> pip ``--platform`` tags (first one is the most compatible we accept).
PLATFORMS: dict[str, tuple[str, ...]] = {
    "linux-x64": ("manylinux_2_17_x86_64", "manylinux2014_x86_64"),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_12_0_arm64",),
    "macos-x64": ("macosx_11_0_x86_64",),
}

#: Distributions bundled as wheels (numpy is provided by Blender).
BUNDLED = ("scipy", "trimesh", "threadpoolctl")
#: The clip's compiler (``elastic_anim/dynamics/clip_kernels.py``), bundled on the platforms
#: that have wheels of it, with their tags (Linux: manylinux_2_28, which Blender 4.2+ needs
#: anyway); elsewhere the engine runs its numpy loops.
JIT_BUNDLED = ("numba", "llvmlite")
JIT_PLATFORMS: dict[str, tuple[str, ...]] = {
    "linux-x64": ("manylinux_2_28_x86_64",),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_12_0_arm64",),
}
#: CPython versions of the Blenders we support: 3.11 for 4.2-5.0, 3.13 for 5.1-5.3.
PYTHON_VERSIONS = ("3.11", "3.13")


def log(msg: str) -> None:
    print(f"build_extension: {msg}", flush=True)


def find_blender_ext() -> str:
    """Path of Blender's ``blender_ext.py`` inside the installed ``bpy`` wheel."""
    roots = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    roots.update(p for p in sys.path if p.endswith("site-packages"))
    for root in sorted(roots):
        hits = sorted(glob.glob(os.path.join(
            root, "bpy", "*", "scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")))
        if hits:
            return hits[-1]
    raise SystemExit("build_extension: bpy is not installed here; cannot find Blender's "
                     "blender_ext.py (make venv, or pip install -r requirements-bpy50.txt, "
                     "or --blender-ext)")


def pinned_versions(requirements: str) -> dict[str, str]:
    """``{name: version}`` for every ``name==version`` line of a requirements file."""
    pins = {}
    with open(requirements, encoding="utf-8") as fh:
        for line in fh:
            m = re.match(r"^\s*([A-Za-z0-9_.\-]+)\s*==\s*([^\s;#]+)", line)
            if m:
                pins[m.group(1).lower()] = m.group(2)
    return pins


def _wheel_glob(dist: str, version: str) -> str:
    return f"{dist.replace('-', '_')}-{version}-*.whl"


def python_tag(python_version: str) -> str:
    """``"3.13"`` -> ``"cp313"``."""
    return "cp" + python_version.replace(".", "")


def ensure_wheels(platform: str, pins: dict[str, str], cache: str) -> list[str]:
    """Wheel paths of every bundled distribution for ``platform`` and every CPython of
    ``PYTHON_VERSIONS`` (a pure-Python wheel once); downloads missing ones."""
    wheels: list[str] = []
    for python_version in PYTHON_VERSIONS:
        target = os.path.join(cache, platform, python_tag(python_version))
        os.makedirs(target, exist_ok=True)
        jit = JIT_BUNDLED if platform in JIT_PLATFORMS else ()
        for dist in BUNDLED + jit:
            if dist not in pins:
                raise SystemExit(f"build_extension: {dist} is not pinned (name==version) "
                                 "in requirements.txt")
            tags = JIT_PLATFORMS[platform] if dist in jit else PLATFORMS[platform]
            wheel = ensure_wheel(dist, pins[dist], tags, platform, python_version, target)
            if os.path.basename(wheel) not in {os.path.basename(w) for w in wheels}:
                wheels.append(wheel)
    if platform not in JIT_PLATFORMS:
        log(f"no {' / '.join(JIT_BUNDLED)} wheels for {platform}: its zip runs the numpy clip loops")
    return wheels


def ensure_wheel(dist: str, version: str, tags: tuple[str, ...], platform: str,
                 python_version: str, target: str) -> str:
    """Path of the one wheel of ``dist==version`` in ``target``, downloaded (for the pip
    platform ``tags``) when missing."""
    hits = sorted(glob.glob(os.path.join(target, _wheel_glob(dist, version))))
    if not hits:
        log(f"downloading {dist}=={version} for {platform}, Python {python_version}")
        cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
               "--only-binary=:all:", "--no-deps", "--python-version", python_version,
               "--implementation", "cp", "--dest", target]
        for tag in tags:
            cmd += ["--platform", tag]
        cmd.append(f"{dist}=={version}")
        subprocess.run(cmd, check=True)
        hits = sorted(glob.glob(os.path.join(target, _wheel_glob(dist, version))))
        if not hits:
            raise SystemExit(f"build_extension: pip wrote no wheel for {dist}=={version} "
                             f"({platform}, Python {python_version})")
    return hits[-1]


def load_blender_ext(path: str):
    """Import Blender's builder as a module (for its gitignore-style path matcher)."""
    spec = importlib.util.spec_from_file_location("_blender_ext", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def stage_source(stage: str, exclude: list[str], matcher_cls) -> None:
    """Copy the source tree to ``stage`` leaving out what the manifest excludes."""
    if os.path.isdir(stage):
        shutil.rmtree(stage)
    matcher = matcher_cls(list(exclude) + ["/wheels/", "/blender_manifest.toml"])
    for dirpath, dirnames, filenames in os.walk(ROOT):
        rel_dir = os.path.relpath(dirpath, ROOT).replace(os.sep, "/")
        rel_dir = "" if rel_dir == "." else rel_dir + "/"
        dirnames[:] = sorted(d for d in dirnames
                             if not d.startswith(".") and not matcher.test_path(rel_dir + d + "/"))
        for name in sorted(filenames):
            rel = rel_dir + name
            if name.startswith(".") or matcher.test_path(rel):
                continue
            dst = os.path.join(stage, rel)
            os.makedirs(os.path.dirname(dst), exist_ok=True)
            shutil.copy2(os.path.join(dirpath, name), dst)


def generated_manifest(text: str, platforms: list[str], wheels: list[str]) -> str:
    """The manifest with ``platforms`` and ``wheels`` added before its first table."""
    for key in ("platforms", "wheels"):
        if re.search(rf"(?m)^\s*{key}\s*=", text):
            raise SystemExit(f"build_extension: blender_manifest.toml must not set '{key}' "
                             "(the build generates it)")
    lines = text.splitlines(keepends=True)
    at = next((i for i, ln in enumerate(lines) if ln.lstrip().startswith("[")), len(lines))
    extra = ["# Generated by tools/build_extension.py\n",
             "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]\n",
             "wheels = [\n"] + [f'  "./wheels/{w}",\n' for w in wheels] + ["]\n", "\n"]
    return "".join(lines[:at] + extra + lines[at:])


def run_builder(blender_ext: str, *args: str) -> None:
    cmd = [sys.executable, blender_ext, *args]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stdout + proc.stderr)
        raise SystemExit(f"build_extension: Blender's builder failed: {' '.join(args[:1])}")


def build(platforms: list[str], dist_dir: str, blender_ext: str) -> list[str]:
    """Build one zip per platform; returns the zip paths."""
    manifest_path = os.path.join(ROOT, "blender_manifest.toml")
    with open(manifest_path, "rb") as fh:
        manifest = tomllib.load(fh)
    with open(manifest_path, encoding="utf-8") as fh:
        manifest_text = fh.read()
    pins = pinned_versions(os.path.join(ROOT, "requirements.txt"))
    cache = os.path.join(ROOT, "build", "wheels")

    wheel_paths: list[str] = []
    for platform in platforms:
        for w in ensure_wheels(platform, pins, cache):
            if os.path.basename(w) not in {os.path.basename(p) for p in wheel_paths}:
                wheel_paths.append(w)

    bext = load_blender_ext(blender_ext)
    stage = os.path.join(ROOT, "build", "stage")
    stage_source(stage, manifest.get("build", {}).get("paths_exclude_pattern", []),
                 bext.PathPatternMatch)
    os.makedirs(os.path.join(stage, "wheels"), exist_ok=True)
    for w in wheel_paths:
        shutil.copy2(w, os.path.join(stage, "wheels", os.path.basename(w)))
    with open(os.path.join(stage, "blender_manifest.toml"), "w", encoding="utf-8") as fh:
        fh.write(generated_manifest(manifest_text, platforms,
                                    [os.path.basename(w) for w in wheel_paths]))

    log("validating staged source")
    run_builder(blender_ext, "validate", stage)
    out_tmp = os.path.join(ROOT, "build", "out")
    shutil.rmtree(out_tmp, ignore_errors=True)
    os.makedirs(out_tmp)
    log("building " + ", ".join(platforms))
    run_builder(blender_ext, "build", "--source-dir", stage, "--output-dir", out_tmp,
                "--split-platforms")

    os.makedirs(dist_dir, exist_ok=True)
    written = []
    for platform in platforms:
        produced = os.path.join(
            out_tmp, f"{manifest['id']}-{manifest['version']}-{platform.replace('-', '_')}.zip")
        if not os.path.isfile(produced):
            raise SystemExit(f"build_extension: builder wrote no package for {platform}")
        final = os.path.join(dist_dir, f"{manifest['id']}-{manifest['version']}-{platform}.zip")
        os.replace(produced, final)
        run_builder(blender_ext, "validate", final)
        log(f"wrote {os.path.relpath(final, ROOT)} ({os.path.getsize(final) / 1e6:.1f} MB)")
        written.append(final)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--platform", action="append", choices=sorted(PLATFORMS),
                        help="build only this platform (repeatable); default: all four")
    parser.add_argument("--dist", default=os.path.join(ROOT, "dist"), help="output folder")
    parser.add_argument("--blender-ext", default=None, help="path of Blender's blender_ext.py")
    args = parser.parse_args(argv)
    platforms = args.platform or list(PLATFORMS)
    # build/ (wheel cache, stage, out) is shared: concurrent builds (parallel test runs) wait
    os.makedirs(os.path.join(ROOT, "build"), exist_ok=True)
    with open(os.path.join(ROOT, "build", ".lock"), "w") as lock:
        if fcntl is not None:
            fcntl.flock(lock, fcntl.LOCK_EX)
        build(platforms, os.path.abspath(args.dist), args.blender_ext or find_blender_ext())
    return 0


if __name__ == "__main__":
    sys.exit(main())
