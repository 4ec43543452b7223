"""Window tests: a real Blender 4.3 window (Debian 13's package, in a chroot made by
tools/window/make_chroot.sh), real mouse and keys sent with xdotool, results read from the
state file the Blender-side driver writes (tools/window/driver.py).

Needs root (debootstrap, chroot, mounts) and the built linux zip (`make build`). A chroot
that cannot be made fails every test with make_chroot.sh's output; nothing is skipped.
Screenshots and Blender's log go to out/gui/.
"""

import glob
import os
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "tools", "window"))
import runner  # noqa: E402

OUT = os.path.join(ROOT, "out", "gui")
#: The sidebar tab our panels live in.
CATEGORY = "Elastic"
#: Width of the sidebar's tab strip (px) and the step of the clicks that look for a tab.
TAB_STRIP_PX = 20
TAB_STEP_PX = 20


def _zip() -> str:
    """The zip under test: $ELASTIC_ANIM_ZIP, else the newest built linux zip in dist/."""
    if os.environ.get("ELASTIC_ANIM_ZIP"):
        return os.environ["ELASTIC_ANIM_ZIP"]
    found = sorted(glob.glob(os.path.join(ROOT, "dist", "elastic_anim-*-linux-x64.zip")))
    if not found:
        pytest.fail("no dist/elastic_anim-*-linux-x64.zip: run `make build` first")
    return found[-1]


def open_tab(w, category: str = CATEGORY) -> dict:
    """Click down the sidebar's tab strip (its right edge) until the tab is ``category``."""
    s = w.fresh_state()
    bar = s["sidebar"]
    x = bar["x"] + bar["width"] - TAB_STRIP_PX // 2
    for y in range(bar["top"] + TAB_STEP_PX, bar["top"] + bar["height"] // 2, TAB_STEP_PX):
        if s["sidebar"]["category"] == category:
            return s
        w.click((x, y))
        s = w.fresh_state()
    if s["sidebar"]["category"] == category:
        return s
    pytest.fail(f"sidebar tab {category!r} not reached: at {s['sidebar']['category']!r}")


@pytest.fixture(scope="session")
def window():
    start = time.monotonic()
    root = runner.ensure_chroot()
    made = time.monotonic() - start
    with runner.Window(root, _zip(), OUT) as w:
        booted = time.monotonic() - start - made
        w.timings = {"chroot_s": round(made, 1), "boot_s": round(booted, 1)}
        w.xdo("mousemove", 800, 500)
        w.xdo("key", "Escape")                       # the splash screen
        w.command("scene")
        w.command("view")
        yield w
        import json
        with open(os.path.join(OUT, "timings.json"), "w") as f:
            json.dump(w.timings, f, indent=1)
