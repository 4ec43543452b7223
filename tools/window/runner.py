# SPDX-License-Identifier: GPL-3.0-or-later
"""Host side of the window tests: a real Blender 4.3 window under Xvfb in the Debian 13 chroot.

``Window(root, zip_path, out_dir)`` (a context manager) bind-mounts /proc, /dev and /sys into
the chroot ``root`` (made by ``make_chroot.sh``), copies the extension zip and ``driver.py``
into ``root/tmp/ea_window``, starts ``Xvfb :99`` (1600 x 1000, GLX) and
``blender --factory-startup --python driver.py`` inside the chroot, and on exit stops both and
unmounts. Its methods:

* ``state()``: the last JSON state the driver wrote (every 0.25 s, see driver.py);
* ``command(action, **args)``: one driver action, waits until the driver says it ran it;
* ``wait(predicate, timeout)``: polls ``state()`` until ``predicate(state)`` is true;
* ``xdo(*args)``: xdotool on the window's display (real mouse and keys);
* ``screenshot(name, crop=None)``: ``import -window root`` into ``out_dir/name.png`` (only the
  rectangle ``crop`` = (x, y, width, height) when given);
* ``pixels_differ(a, b)``: how many pixels differ between two screenshots (ImageMagick).

Standard library only (it runs in the test venv, outside Blender).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_ROOT = "/var/cache/elastic_anim/trixie"
DISPLAY = ":99"
SCREEN = (1600, 1000)
INSIDE = "/tmp/ea_window"             # the exchange folder, as the chroot sees it
#: Seconds Blender gets to start, draw and install the zip (software GL, a loaded machine).
BOOT_TIMEOUT = 120.0


class WindowError(RuntimeError):
    """The window could not be started, or the driver reported an error."""


def chroot_root() -> str:
    return os.environ.get("ELASTIC_ANIM_CHROOT", DEFAULT_ROOT)


def ensure_chroot(root: str | None = None) -> str:
    """Make (or reuse) the chroot; raises WindowError with make_chroot.sh's output on failure."""
    root = root or chroot_root()
    r = subprocess.run([str(HERE / "make_chroot.sh"), root], capture_output=True, text=True)
    if r.returncode != 0:
        raise WindowError(f"cannot make the Blender chroot at {root}:\n{r.stdout}\n{r.stderr}")
    return root


class Window:
    def __init__(self, root: str, zip_path: str, out_dir: str):
        self.root = Path(root)
        self.zip_path = Path(zip_path)
        self.out_dir = Path(out_dir)
        self.exchange = self.root / INSIDE.lstrip("/")
        self.procs: list[subprocess.Popen] = []
        self.next_id = 0
        self.log = None

    # ------------------------------------------------------------------ lifetime
    def _in_chroot(self, *argv: str) -> list[str]:
        return ["chroot", str(self.root), "/usr/bin/env", f"DISPLAY={DISPLAY}",
                f"HOME={INSIDE}/home", "LANG=C.UTF-8", *argv]

    def __enter__(self) -> "Window":
        subprocess.run([str(HERE / "mounts.sh"), "mount", str(self.root)], check=True)
        if self.exchange.exists():
            shutil.rmtree(self.exchange)
        (self.exchange / "home").mkdir(parents=True)
        shutil.copy(self.zip_path, self.exchange / "extension.zip")
        shutil.copy(HERE / "driver.py", self.exchange / "driver.py")
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.log = open(self.out_dir / "blender.log", "w")
        lock = self.root / "tmp" / f".X{DISPLAY[1:]}-lock"
        lock.unlink(missing_ok=True)
        self.procs.append(subprocess.Popen(self._in_chroot(
            "Xvfb", DISPLAY, "-screen", "0", f"{SCREEN[0]}x{SCREEN[1]}x24", "+extension", "GLX",
            "-nolisten", "tcp"), stdout=self.log, stderr=subprocess.STDOUT))
        sock = self.root / "tmp" / ".X11-unix" / f"X{DISPLAY[1:]}"
        self._until(sock.exists, 30.0, "Xvfb did not start")
        self.procs.append(subprocess.Popen(self._in_chroot(
            "blender", "--factory-startup", "--window-geometry", "0", "0", str(SCREEN[0]),
            str(SCREEN[1]), "--python", f"{INSIDE}/driver.py", "--", INSIDE),
            stdout=self.log, stderr=subprocess.STDOUT))
        try:
            s = self.wait(lambda s: s["boot"]["installed"] or s["boot"]["error"], BOOT_TIMEOUT,
                          "Blender did not start and install the zip")
            if s["boot"]["error"]:
                raise WindowError(f"installing the zip failed: {s['boot']['error']}")
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        self.procs.clear()
        if self.log:
            self.log.close()
        subprocess.run([str(HERE / "mounts.sh"), "umount", str(self.root)], check=False)

    def alive(self) -> bool:
        return all(p.poll() is None for p in self.procs)

    def _until(self, fn, timeout: float, what: str):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            v = fn()
            if v:
                return v
            if not self.alive():
                raise WindowError(f"{what}: a process ended; see {self.out_dir}/blender.log")
            time.sleep(0.1)
        raise WindowError(f"{what} within {timeout:.0f} s; see {self.out_dir}/blender.log")

    # ------------------------------------------------------------------ protocol
    def state(self) -> dict | None:
        try:
            with open(self.exchange / "state.json") as f:
                return json.load(f)
        except (OSError, ValueError):
            return None

    def wait(self, predicate, timeout: float = 30.0, what: str = "condition") -> dict:
        """The first fresh state for which ``predicate(state)`` is true."""
        def ok():
            s = self.state()
            return s if s is not None and "state_error" not in s and predicate(s) else None
        return self._until(ok, timeout, f"{what} not seen")

    def command(self, action: str, timeout: float = 60.0, **args):
        """Run a driver action; returns its result (raises WindowError on its error)."""
        self.next_id += 1
        n = self.next_id
        tmp = self.exchange / "command.json.tmp"
        tmp.write_text(json.dumps({"id": n, "action": action, "args": args}))
        os.replace(tmp, self.exchange / "command.json")
        s = self.wait(lambda s: s["done"]["id"] >= n, timeout, f"command {action}")
        if s["done"]["error"]:
            raise WindowError(f"{action} failed in Blender:\n{s['done']['error']}")
        return s["done"]["result"]

    def fresh_state(self, timeout: float = 10.0) -> dict:
        """A state written after this call (the driver saw what was sent before it)."""
        t0 = (self.state() or {}).get("time", 0.0)
        return self.wait(lambda s: s["time"] > t0 + 0.3, timeout, "a fresh state")

    # ------------------------------------------------------------------ input, screenshots
    def xdo(self, *args) -> None:
        subprocess.run(self._in_chroot("xdotool", *map(str, args)), check=True,
                       capture_output=True)

    def click(self, xy, button: int = 1) -> None:
        self.xdo("mousemove", int(round(xy[0])), int(round(xy[1])))
        time.sleep(0.2)
        self.xdo("click", button)

    def screenshot(self, name: str, crop=None) -> Path:
        inside = f"{INSIDE}/{name}.png"
        extra = []
        if crop is not None:
            x, y, width, height = (int(round(v)) for v in crop)
            extra = ["-crop", f"{width}x{height}+{x}+{y}", "+repage"]
        subprocess.run(self._in_chroot("import", "-window", "root", *extra, inside), check=True,
                       capture_output=True)
        dest = self.out_dir / f"{name}.png"
        shutil.copy(self.root / inside.lstrip("/"), dest)
        return dest

    def pixels_differ(self, a: str, b: str) -> int:
        """Pixels that differ between screenshots ``a`` and ``b`` (taken by ``screenshot``)."""
        r = subprocess.run(self._in_chroot("compare", "-metric", "AE", f"{INSIDE}/{a}.png",
                                           f"{INSIDE}/{b}.png", "null:"),
                           capture_output=True, text=True)
        if r.returncode not in (0, 1):
            raise WindowError(f"compare {a} {b} failed: {r.stderr}")
        return int(float(r.stderr.split()[0]))
