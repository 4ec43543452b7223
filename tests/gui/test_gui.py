"""Directing in a real Blender window: clicks, G-drags, numeric input and Esc sent with
xdotool; what happened is read from the driver's state file (written every 0.25 s by a
Blender timer), never inferred from when the input was sent.

One Blender session for the module (tests run in file order; each one makes its own scene).
Scenes: an icosphere of subdivision 2 (42 vertices) at z = 2 m, 1.5 m/s along x, frames
1-96 at 24 fps (4 contacts); the Esc test bakes a subdivision-5 ball (10242 vertices).
"""

import json
import math
import os
import time

from conftest import CATEGORY, OUT, open_tab

#: A marker smaller than this on screen (radius, px) is not readable at the default zoom.
MIN_MARKER_PX = 8.0
#: Seconds the auto refit + rebake may take after a drag (about 5 s measured; a loaded CI).
REFIT_TIMEOUT = 90.0
#: Pixels each text needs besides its glyphs inside a list column (padding of the widgets).
TEXT_PAD_PX = 8.0
#: Pixels of the sidebar that a list row cannot use (tabs, panel and list margins, scrollbar).
SIDEBAR_CHROME_PX = 66.0
PANELS = ("VIEW3D_PT_elastic_anim", "VIEW3D_PT_elastic_anim_physics",
          "VIEW3D_PT_elastic_anim_launch", "VIEW3D_PT_elastic_anim_direct")


def bake(w, **scene):
    w.command("scene", **scene)
    w.command("view")
    assert w.command("bake", timeout=180) == ["FINISHED"]
    return w.wait(lambda s: s.get("ball", {}).get("baked"), 30, "the bake")


def markers(s, kind=None):
    return {n: o for n, o in s["objects"].items()
            if o["marker"] and (kind is None or o["marker"] == kind)}


def last_end(s) -> str:
    return max(markers(s, "end"), key=lambda n: int(n.rsplit(".", 1)[1]))


def click_select(w, name) -> dict:
    """Click on ``name``'s projected screen position; the state once the click is seen."""
    w.command("select", name=None)
    s = w.fresh_state()
    w.click(s["objects"][name]["screen"])
    return w.wait(lambda s: s["active"] is not None, 20, f"a selection after clicking {name}")


def moved_motion(before):
    def check(s):
        m = s.get("motion")
        return m and any(math.dist(m[f], before[f]) > 1e-4 for f in before)
    return check


def warm_up_transform(w):
    """The first transform after start lags ~10 s (shaders): G then Esc, seen by the timer."""
    w.xdo("key", "g")
    w.wait(lambda s: any("translate" in op.lower() for op in s["modal"]), 60, "the G transform")
    w.xdo("key", "Escape")
    return w.wait(lambda s: not s["modal"], 30, "the transform's end")


# --------------------------------------------------------------------------- tests

def test_install_bake_shows_path_and_readable_markers(window):
    w = window
    s = bake(w)
    assert s["boot"]["installed"] and s["ball"]["contacts"] >= 2
    names = set(markers(s))
    n = s["ball"]["contacts"]
    assert names == {"Ball.launch"} | {f"Ball.{k}.{j}" for k in ("start", "end") for j in range(n)}
    assert s["objects"]["Ball.path"]["points"] > 96
    wx, wy, ww, wh = s["window"]
    for name in names:
        o = s["objects"][name]
        x, y = o["screen"]
        assert 0 < x < ww and 0 < y < wh, name
        assert o["screen_radius"] >= MIN_MARKER_PX, (name, o["screen_radius"])
    ends, starts = markers(s, "end"), markers(s, "start")
    assert min(o["size"] for o in ends.values()) > max(o["size"] for o in starts.values())
    assert s["objects"]["Ball.launch"]["hide_select"]
    w.command("redraw")
    w.fresh_state()
    w.screenshot("viewport_path_markers")


def test_click_on_the_ball_selects_the_ball(window):
    w = window
    s = bake(w)
    ball = s["objects"]["Ball"]
    assert math.dist(ball["screen"], s["objects"]["Ball.launch"]["screen"]) < 2.0
    s = click_select(w, "Ball")                        # the launch marker sits right here
    assert s["active"] == "Ball" and s["selected"] == ["Ball"]


def test_sidebar_tab_stays_with_a_marker_active(window):
    w = window
    s = bake(w)
    open_tab(w)
    end = last_end(s)
    s = click_select(w, end)
    assert s["active"] == end
    s = w.fresh_state()
    assert all(s["sidebar"]["panels"][p] for p in PANELS), s["sidebar"]["panels"]
    assert s["sidebar"]["category"] == CATEGORY
    w.command("redraw")
    w.fresh_state()
    w.screenshot("sidebar_marker_active")


def test_bounce_list_fits_the_default_sidebar_width(window):
    w = window
    bake(w)
    click_select(w, "Ball")
    s = open_tab(w)
    layout = w.wait(lambda s: s["sidebar"]["list"], 10, "the bounce list layout")["sidebar"]
    lst = layout["list"]
    cols = lst["columns"]
    assert sum(cols) <= layout["width"] - SIDEBAR_CHROME_PX, (cols, layout["width"])
    for row in [lst["header"]] + lst["rows"]:
        for (text, width), col in zip(row, cols):
            assert width + TEXT_PAD_PX <= col, (text, width, col)
    assert lst["caption"][1] <= layout["width"] - SIDEBAR_CHROME_PX
    bar = s["sidebar"]
    w.xdo("mousemove", bar["x"] + bar["width"] // 2, 500)
    for _ in range(30):                                  # scroll down to the Direct panel
        w.xdo("click", 5)
    w.command("redraw")
    w.fresh_state()
    w.screenshot("sidebar_bounce_list")


def test_mouse_drag_of_an_end_marker_refits_the_motion(window):
    w = window
    s = bake(w)
    end = last_end(s)
    click_select(w, end)
    warm_up_transform(w)
    s = w.fresh_state()
    before, start = s["motion"], s["objects"][end]["location"]
    x, y = s["objects"][end]["screen"]
    w.xdo("mousemove", int(x), int(y))
    w.xdo("key", "g")
    w.wait(lambda s: s["modal"], 30, "the G transform")
    for _ in range(6):                                  # a real mouse drag, 90 px right
        w.xdo("mousemove_relative", "--", 15, 0)
        time.sleep(0.1)
    w.xdo("click", 1)
    done = w.wait(lambda s: not s["modal"] and math.dist(s["objects"][end]["location"], start)
                  > 0.05, 30, "the drag's confirmation")
    after = w.wait(moved_motion(before), REFIT_TIMEOUT, "the auto refit's new motion")
    w.timings["drag_to_new_motion_s"] = round(after["time"] - done["time"], 2)
    assert after["objects"][end]["location"][0] > start[0]
    assert after["active"] == end and end in after["selected"]
    assert after["ball"]["pins"] >= 1
    w.command("redraw")
    w.fresh_state()
    w.screenshot("after_drag_refit")


def test_long_numeric_drag_keeps_the_dragged_marker(window):
    w = window
    s = bake(w)
    end = last_end(s)
    click_select(w, end)
    s = w.fresh_state()
    before = s["motion"]
    x, y = s["objects"][end]["screen"]
    w.xdo("mousemove", int(x), int(y))
    for key in ("g", "x"):
        w.xdo("key", key)
    w.xdo("type", "3")
    w.xdo("key", "Return")
    after = w.wait(moved_motion(before), REFIT_TIMEOUT, "the refit after a long drag")
    after = w.wait(lambda s: not s["modal"], 30, "the end of the refit")
    assert end in after["objects"], "the dragged marker vanished"
    assert after["active"] == end and end in after["selected"]
    o = after["objects"][end]
    assert abs(o["location"][0] - (s["objects"][end]["location"][0] + 3.0)) < 0.5 \
        or o["display"] == "CUBE"
    w.timings["long_drag_report"] = after["ball"]["report"]
    w.screenshot("after_long_drag")


def test_esc_during_a_modal_bake_changes_nothing(window):
    w = window
    w.command("scene", subdivisions=5, deform=True)
    w.command("view")
    s = w.fresh_state()
    objects_before = sorted(s["objects"])
    assert w.command("bake", modal=True) == ["RUNNING_MODAL"]
    s = w.wait(lambda s: any("bake" in op.lower() for op in s["modal"]), 30, "the modal bake")
    w.xdo("mousemove", 600, 500)
    w.screenshot("modal_bake_progress")
    w.xdo("key", "Escape")
    t0 = s["time"]
    s = w.wait(lambda s: not any("bake" in op.lower() for op in s["modal"]), 60, "Esc")
    w.timings["esc_to_cancelled_s"] = round(s["time"] - t0, 2)
    assert sorted(s["objects"]) == objects_before
    assert "ball" not in s and "motion" not in s            # no action, not baked
    assert not markers(s)


def test_zz_write_timings(window):
    """Last: the measured times (start, drag to new motion, Esc) into out/gui/timings.json."""
    with open(os.path.join(OUT, "timings.json"), "w") as f:
        json.dump(window.timings, f, indent=1)
    assert window.alive()
