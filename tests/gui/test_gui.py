"""Directing in a real Blender window: clicks, G-drags, numeric input and Esc sent with
xdotool; what happened is read from the driver's state file (written every 0.25 s by a
Blender timer), never inferred from when the input was sent.

One Blender session for the module (tests run in file order; each one makes its own scene).
Scenes: an icosphere of subdivision 2 (42 vertices) at z = 2 m, 1.5 m/s along x, frames
1-96 at 24 fps (4 contacts); the Esc and progress tests bake a subdivision-5 ball (10242
vertices).
"""

import json
import math
import os
import time

from conftest import CATEGORY, OUT, open_tab

#: A marker smaller than this on screen (radius, px) is not readable at the default zoom.
MIN_MARKER_PX = 8.0
#: Seconds the auto refit + rebake may take after a drag (3-7 s measured on a calm machine,
#: 90 s seen with the two cores shared by eight busy processes).
REFIT_TIMEOUT = 300.0
#: Pixels each text needs besides its glyphs inside a list column (padding of the widgets).
TEXT_PAD_PX = 8.0
#: Pixels of the sidebar that a list row cannot use (tabs, panel and list margins, scrollbar).
SIDEBAR_CHROME_PX = 66.0
#: Two motions (or places) closer than this (m, at every reported frame) are the same.
SAME_M = 1e-4
#: Seconds an undo or redo may take to show in the state (a memfile undo, a loaded machine).
UNDO_TIMEOUT = 30.0
#: Status-bar pixels that must change between two progress samples (the percentage's digits).
MIN_STATUS_PIXELS = 5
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


def same_motion(a, b) -> bool:
    return bool(a and b) and all(math.dist(a[f], b[f]) <= SAME_M for f in b)


def settled(s) -> bool:
    """Nothing of ours scheduled or being written, and no modal operator running."""
    ext = s["extension"]
    return not s["modal"] and not ext["writing"] and not any((ext["pending"] or {}).values())


def mouse_drag(w, name, dx_px=90):
    """G on ``name`` (the active object) and a real mouse move ``dx_px`` right, then a click."""
    s = w.fresh_state()
    start = s["objects"][name]["location"]
    x, y = s["objects"][name]["screen"]
    w.xdo("mousemove", int(x), int(y))
    w.xdo("key", "g")
    w.wait(lambda s: s["modal"], 30, "the G transform")
    for _ in range(dx_px // 15):
        w.xdo("mousemove_relative", "--", 15, 0)
        time.sleep(0.1)
    w.xdo("click", 1)
    return w.wait(lambda s: not s["modal"] and math.dist(s["objects"][name]["location"], start)
                  > 0.05, 30, "the drag's confirmation")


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
    assert {o["display"] for o in starts.values()} == {"SPHERE"}     # not only by size
    assert {o["display"] for o in ends.values()} == {"PLAIN_AXES"}
    assert s["objects"]["Ball.launch"]["hide_select"]
    w.command("redraw")
    w.fresh_state()
    w.screenshot("viewport_path_markers")


def test_markers_zoomed_out_keep_a_minimum_size(window):
    """Far out the Empties shrink with the body; every start/end marker drawn smaller than
    MIN_MARKER_PX gets an outline of that size (the launch, inside the body, none)."""
    w = window
    s = bake(w)
    assert s["outlines"] == 0                            # the default zoom: big enough
    w.command("view", distance=150.0)
    s = w.fresh_state()
    small = [n for n, o in markers(s).items()
             if n != "Ball.launch" and o["screen_radius"] < MIN_MARKER_PX]
    assert small and s["outlines"] == len(small), (small, s["outlines"])
    w.command("redraw")
    w.fresh_state()
    w.screenshot("zoomed_out_outlines")
    w.command("view")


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
        or o["display"] == "CUBE"                         # reached, or shown as unreachable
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


def test_ctrl_z_undoes_drag_and_refit_in_one_step_and_ctrl_shift_z_redoes(window):
    w = window
    s = bake(w)
    end = last_end(s)
    click_select(w, end)                          # an undo step holding the baked scene
    warm_up_transform(w)
    s = w.wait(settled, 30, "a calm scene before the drag")
    before, start = s["motion"], s["objects"][end]["location"]
    mouse_drag(w, end)
    w.wait(moved_motion(before), REFIT_TIMEOUT, "the auto refit's new motion")
    refitted = w.wait(settled, REFIT_TIMEOUT, "the end of the refit")
    moved = refitted["objects"][end]["location"]
    assert not same_motion(refitted["motion"], before)
    w.xdo("mousemove", 800, 400)                 # over the viewport, object mode
    n = dict(refitted["undo"])
    w.xdo("key", "ctrl+z")
    undone = w.wait(lambda s: s["undo"]["undo"] > n["undo"], UNDO_TIMEOUT, "Blender's undo")
    undone = w.wait(lambda s: s["time"] > undone["time"] + 2.0 and settled(s), REFIT_TIMEOUT,
                    "a calm scene after Ctrl+Z")      # a refit scheduled by the undo has run
    w.command("redraw")
    w.fresh_state()
    w.screenshot("after_ctrl_z")
    marker = undone["objects"][end]["location"]
    observed = {"undos": undone["undo"]["undo"] - n["undo"],
                "motion_back": same_motion(undone.get("motion"), before),
                "motion_refitted": same_motion(undone.get("motion"), refitted["motion"]),
                "marker_back": math.dist(marker, start) <= SAME_M,
                "marker_dragged": math.dist(marker, moved) <= SAME_M, "marker": marker,
                "start": start, "dragged": moved}
    w.timings["ctrl_z"] = observed
    assert observed["undos"] == 1, observed
    assert observed["motion_back"] and observed["marker_back"], \
        f"one Ctrl+Z did not undo the drag and its refit together: {observed}"
    w.xdo("key", "ctrl+shift+z")
    redone = w.wait(lambda s: s["undo"]["redo"] > n["redo"], UNDO_TIMEOUT, "Blender's redo")
    redone = w.wait(lambda s: s["time"] > redone["time"] + 1.0 and settled(s), REFIT_TIMEOUT,
                    "a calm scene after Ctrl+Shift+Z")
    w.screenshot("after_ctrl_shift_z")
    assert same_motion(redone["motion"], refitted["motion"]), "Ctrl+Shift+Z: not the refit"
    assert math.dist(redone["objects"][end]["location"], moved) <= SAME_M


def test_status_bar_shows_the_progress_of_a_long_bake(window):
    """While a modal bake runs, its Progress drives the window manager's progress and rises, and
    the status bar (pixels of screenshots, which lag the state by a redraw) shows a text that
    is not there at rest and that changes as the bake goes on."""
    w = window
    # 800 frames: the bake's stepped phases outlast a few screenshots (at 96 frames the compiled
    # contact loops finish the rigid phase between two of them)
    w.command("scene", subdivisions=5, deform=True, frame_end=800)
    w.command("view")
    w.xdo("mousemove", 600, 500)
    s = w.fresh_state()
    bar = s["statusbar"]
    if bar is None:                               # not among the screen's areas: the bottom strip
        wx, wy, ww, wh = s["window"]
        bar = [wx, wy + wh - 30, ww, 30]
    w.screenshot("status_bar_idle", crop=bar)
    assert w.command("bake", modal=True) == ["RUNNING_MODAL"]
    # the first progress the UI reported: the fraction must rise from it (the screenshots with
    # a status text may all fall in the BEM precompute, which holds the fraction)
    start = w.wait(lambda s: s["progress"] and s["progress"][0]["calls"] > 0, 60,
                   "the modal bake's progress")["progress"][0]
    shown = []                                    # (screenshot, progress) with a status text
    for i in range(1, 200):
        s = w.state()
        if not s or not s.get("progress"):
            break
        name = f"status_bar_progress_{i}"
        w.screenshot(name, crop=bar)
        if w.pixels_differ("status_bar_idle", name) >= MIN_STATUS_PIXELS:
            shown.append((name, s["progress"][0]))
        # until the text changed and the fraction rose (one stage of the bake, the BEM
        # precompute, holds the fraction while its text moves on)
        if (len(shown) >= 2 and w.pixels_differ(shown[0][0], shown[-1][0]) >= MIN_STATUS_PIXELS
                and shown[-1][1]["fraction"] > start["fraction"]):
            break
        time.sleep(0.3)
    w.screenshot("modal_bake_status_bar")
    w.timings["bake_progress"] = {"start": start, "shown": shown, "statusbar": bar, "areas": s.get("areas")}
    if (w.state() or {}).get("progress"):
        w.xdo("key", "Escape")
    w.wait(lambda s: not s["progress"] and not s["modal"], 60, "the end of the bake")
    assert len(shown) >= 2, f"the status bar showed no progress text: {shown}"
    (first, a), (last, b) = shown[0], shown[-1]
    assert w.pixels_differ(first, last) >= MIN_STATUS_PIXELS, "the status bar did not change"
    assert start["operator"] == a["operator"] == b["operator"] and "bake" in a["operator"].lower()
    assert a["window_manager"] and b["window_manager"], "no window-manager progress"
    assert 0.0 <= start["fraction"] <= a["fraction"] <= b["fraction"] <= 1.0
    assert start["fraction"] < b["fraction"] and b["calls"] > start["calls"]


def test_zz_write_timings(window):
    """Last: the measured times (start, drag to new motion, Esc) into out/gui/timings.json."""
    with open(os.path.join(OUT, "timings.json"), "w") as f:
        json.dump(window.timings, f, indent=1)
    assert window.alive()
