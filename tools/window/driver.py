# SPDX-License-Identifier: GPL-3.0-or-later
"""Blender-side driver of the window tests (runs inside Blender 4.3 in the chroot, with a window).

Started as ``blender --factory-startup --python driver.py -- EXCHANGE_DIR``. It installs the
extension from ``EXCHANGE_DIR/extension.zip`` and then, from a ``bpy.app.timers`` timer every
``PERIOD`` s:

* runs the command in ``EXCHANGE_DIR/command.json`` (``{"id": n, "action": name, "args": {}}``)
  once, when its id is new; only the actions of ``ACTIONS`` exist (no code is executed);
* writes ``EXCHANGE_DIR/state.json`` (atomically): the command id done and its result, the
  time, the active and selected objects, the running modal operators, every object of the
  scene with its world location, its window position (x, y in X screen pixels, origin top
  left) and radius in pixels, the ball's motion (location at a few frames), the sidebar's
  category and width, which of our panels poll true, the layout of the bounce list, the
  status bar's rectangle, how many markers get a minimum-size outline (``outlines``), how
  many undos and redos Blender ran (counted by ``undo_post`` /
  ``redo_post`` handlers) and the progress of our running modal operators (read from the
  operator's ``Progress``: fraction, calls, whether it drives the window manager's).

The host side (``tools/window/runner.py``) sends the real input with xdotool.
"""

import json
import os
import sys
import time
import traceback

import bpy

from bpy_extras import view3d_utils
from mathutils import Vector

PERIOD = 0.25
EXCHANGE = sys.argv[sys.argv.index("--") + 1] if "--" in sys.argv else "/tmp/ea_window"
STATE = os.path.join(EXCHANGE, "state.json")
COMMAND = os.path.join(EXCHANGE, "command.json")
EXT = "bl_ext.user_default.elastic_anim"
#: Frames at which the ball's location is reported (the motion a refit changes).
MOTION_FRAMES = (1, 12, 24, 36, 48, 60, 72, 84, 96)
_done = {"id": 0, "result": None, "error": None}
_boot = {"installed": False, "error": None}
#: How many times Blender ran its undo / redo handlers (counted by ``_count``).
_undo = {"undo": 0, "redo": 0}


def view3d():
    """(window, area, region WINDOW, region UI, space) of the biggest 3D View."""
    win = bpy.context.window_manager.windows[0]
    areas = [a for a in win.screen.areas if a.type == 'VIEW_3D']
    if not areas:
        return win, None, None, None, None
    area = max(areas, key=lambda a: a.width * a.height)
    regions = {r.type: r for r in area.regions}
    return win, area, regions.get('WINDOW'), regions.get('UI'), area.spaces.active


def screen_xy(win, region, rv3d, co):
    """X screen pixel (x, y from the top left) of world point ``co``, or None when behind."""
    p = view3d_utils.location_3d_to_region_2d(region, rv3d, co)
    if p is None:
        return None
    return [win.x + region.x + p.x, win.height - (region.y + p.y) + win.y]


def _object_state(o, win, region, rv3d):
    loc = o.matrix_world.translation
    d = {"type": o.type, "location": list(loc), "select": o.select_get(),
         "marker": o.get("elastic_anim_marker"), "hide_select": o.hide_select,
         "display": o.empty_display_type if o.type == 'EMPTY' else o.display_type,
         "size": o.empty_display_size if o.type == 'EMPTY' else max(o.dimensions) / 2}
    if region is not None:
        d["screen"] = screen_xy(win, region, rv3d, loc)
        edge = screen_xy(win, region, rv3d, loc + rv3d.view_rotation @ Vector((d["size"], 0, 0)))
        if d["screen"] and edge:
            d["screen_radius"] = abs(edge[0] - d["screen"][0])
    if o.type == 'CURVE' and o.data.splines:
        pts = o.data.splines[0].points
        d["points"] = len(pts)
        d["last_point"] = list(pts[-1].co[:3])
    return d


def _motion(obj):
    """The keyed location at ``MOTION_FRAMES`` (from the action's curves: changing the frame
    here would make Blender evaluate the depsgraph outside ``depsgraph_update_post``)."""
    curves = {fc.array_index: fc for fc in obj.animation_data.action.fcurves
              if fc.data_path == "location"}
    if len(curves) < 3:
        return None
    return {str(f): [curves[i].evaluate(f) for i in range(3)] for f in MOTION_FRAMES}


def _panels(win, area, ui):
    """Our panels' poll in the sidebar's context, and the Direct panel's list layout."""
    try:
        ext = sys.modules[EXT + ".ui.panels"]
        direct = sys.modules[EXT + ".ui.direct"]
    except KeyError:
        return {}
    out = {}
    with bpy.context.temp_override(window=win, area=area, region=ui):
        for cls in list(ext.CLASSES) + [direct.VIEW3D_PT_elastic_anim_direct]:
            out[cls.__name__] = bool(cls.poll(bpy.context))
    return out


def _list_layout(ui):
    """Widths (px) of the bounce list's columns at this UI scale, the texts drawn in them
    with their widths (px, blf at the UI font size), and the sidebar's width."""
    direct = sys.modules.get(EXT + ".ui.direct")
    panels = sys.modules.get(EXT + ".ui.panels")
    obj = bpy.context.view_layer.objects.active
    if direct is None or panels is None or ui is None or not hasattr(direct, "cell_texts"):
        return None
    owner = panels.owner_of(obj)
    if owner is None or not owner.elastic_anim.segments:
        return None
    import blf
    scale = bpy.context.preferences.system.ui_scale
    blf.size(0, 11 * scale)

    def measured(texts):
        return [[t, blf.dimensions(0, t)[0]] for t in texts]
    return {"columns": direct.column_widths(scale), "header": measured(direct.HEADER),
            "rows": [measured(direct.cell_texts(i, seg))
                     for i, seg in enumerate(owner.elastic_anim.segments)],
            "caption": measured([direct.UNITS_CAPTION])[0], "scale": scale}


def _modal_progress(win):
    """The ``Progress`` of each running modal operator that has one (the modal bake)."""
    out = []
    for op in getattr(win, "modal_operators", ()):
        p = getattr(op, "_progress", None)
        if p is not None:
            out.append({"operator": op.bl_idname, "fraction": p.fraction, "calls": p.calls,
                        "window_manager": getattr(p, "_wm", None) is not None,
                        "cancelled": p.cancelled})
    return out


def _statusbar(win):
    """[x, y, width, height] (X screen pixels, from the top left) of the status bar, or None."""
    for a in win.screen.areas:
        if a.type == 'STATUSBAR':
            return [win.x + a.x, win.height - (a.y + a.height) + win.y, a.width, a.height]
    return None


def state() -> dict:
    win, area, region, ui, space = view3d()
    rv3d = space.region_3d if space is not None else None
    scene = bpy.context.scene
    obj = bpy.context.view_layer.objects.active
    s = {"time": time.monotonic(), "done": _done, "boot": _boot, "undo": _undo,
         "active": obj.name if obj else None,
         "selected": [o.name for o in bpy.context.selected_objects],
         "modal": [op.bl_idname for op in getattr(win, "modal_operators", ())],
         "frame_range": [scene.frame_start, scene.frame_end],
         "objects": {o.name: _object_state(o, win, region, rv3d) for o in scene.objects},
         "window": [win.x, win.y, win.width, win.height],
         "progress": _modal_progress(win), "statusbar": _statusbar(win),
         "areas": sorted({a.type for a in win.screen.areas})}
    if ui is not None:
        s["sidebar"] = {"width": ui.width, "x": ui.x, "top": win.height - (ui.y + ui.height),
                        "height": ui.height, "category": getattr(ui, "active_panel_category", None),
                        "panels": _panels(win, area, ui), "list": _list_layout(ui)}
    overlay = sys.modules.get(EXT + ".operators.markers.overlay")
    if overlay is not None and region is not None:
        with bpy.context.temp_override(window=win, area=area, region=region):
            s["outlines"] = len(overlay.outlines(bpy.context))
    guard = sys.modules.get(EXT + ".operators.markers.guard")
    sched = sys.modules.get(EXT + ".operators.markers.scheduler")
    s["extension"] = {
        "handlers": [f"{getattr(f, '__module__', '')}.{getattr(f, '__name__', '')}"
                     for f in bpy.app.handlers.depsgraph_update_post],
        "writing": guard.is_writing() if guard else None,
        "pending": {k: list(v) for k, v in sched.pending().items()} if sched else None}
    ball = bpy.data.objects.get("Ball")
    if ball is not None and ball.animation_data and ball.animation_data.action:
        s["motion"] = _motion(ball)
        st = ball.elastic_anim
        s["ball"] = {"baked": st.bake.baked, "contacts": st.bake.contacts,
                     "pins": len(st.pins), "report": st.refit_report,
                     "frame_start": st.frame_start, "frame_end": st.frame_end}
    return s


# --------------------------------------------------------------------------- actions

def act_scene(subdivisions=2, velocity=(1.5, 0.0, 0.0), frame_end=96, deform=False):
    """A fresh scene: only ``Ball`` (an icosphere at z = 2), active and selected."""
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    for c in list(bpy.data.collections):
        bpy.data.collections.remove(c)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end, scene.frame_current = 1, frame_end, 1
    win, area, region, ui, space = view3d()
    with bpy.context.temp_override(window=win, area=area, region=region):
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=subdivisions, radius=0.5,
                                              location=(0.0, 0.0, 2.0))
    obj = bpy.context.view_layer.objects.active
    obj.name = "Ball"
    obj.elastic_anim.initial_velocity = velocity
    obj.elastic_anim.deform = deform
    # A lively ball (R 1, mu 0.5: the extension's defaults before they became deader): the
    # window tests drag markers of several bounces that all end inside the range.
    obj.elastic_anim.damping, obj.elastic_anim.friction = 1.0, 0.5
    return {"vertices": len(obj.data.vertices)}


def act_view(distance=9.0, x=2.0, z=0.6):
    """Front orthographic-free view: looking along +y at (x, 0, z), the sidebar open."""
    from mathutils import Euler
    win, area, region, ui, space = view3d()
    rv3d = space.region_3d
    rv3d.view_perspective = 'PERSP'
    rv3d.view_rotation = Euler((1.5708, 0.0, 0.0)).to_quaternion()
    rv3d.view_location = Vector((x, 0.0, z))
    rv3d.view_distance = distance
    space.show_region_ui = True
    space.overlay.show_floor = True
    return {"ui": space.show_region_ui}


def act_bake(modal=False):
    win, area, region, ui, space = view3d()
    with bpy.context.temp_override(window=win, area=area, region=region):
        r = bpy.ops.elastic_anim.bake('INVOKE_DEFAULT' if modal else 'EXEC_DEFAULT')
    return sorted(r)


def act_select(name=None):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    o = bpy.data.objects.get(name) if name else None
    if o is not None:
        o.select_set(True)
    bpy.context.view_layer.objects.active = o
    return name


def act_set(name, prop, value):
    """Set one ``Object.elastic_anim`` setting of object ``name``."""
    setattr(bpy.data.objects[name].elastic_anim, prop, value)
    return value


def act_screenshot_ready():
    """Force a redraw of every area (before the host takes a screenshot)."""
    for a in bpy.context.window_manager.windows[0].screen.areas:
        a.tag_redraw()
    return True


ACTIONS = {"scene": act_scene, "view": act_view, "bake": act_bake, "select": act_select,
           "set": act_set, "redraw": act_screenshot_ready}


def _run_command():
    try:
        with open(COMMAND) as f:
            cmd = json.load(f)
    except (OSError, ValueError):
        return
    if cmd.get("id", 0) <= _done["id"]:
        return
    try:
        result, error = ACTIONS[cmd["action"]](**cmd.get("args", {})), None
    except Exception:                       # reported to the host, which fails the test
        result, error = None, traceback.format_exc()
    _done.update(id=cmd["id"], result=result, error=error)


def _install():
    zip_path = os.path.join(EXCHANGE, "extension.zip")
    try:
        r = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                     enable_on_install=True)
        _boot["installed"] = "FINISHED" in r and EXT in bpy.context.preferences.addons
        if not _boot["installed"]:
            _boot["error"] = f"install returned {sorted(r)}; addons: " \
                             f"{[a.module for a in bpy.context.preferences.addons]}"
    except Exception:
        _boot["error"] = traceback.format_exc()


def tick():
    if not _boot["installed"] and _boot["error"] is None:
        _install()
    _run_command()
    try:
        data = state()
    except Exception:
        data = {"time": time.monotonic(), "done": _done, "boot": _boot,
                "state_error": traceback.format_exc()}
    tmp = STATE + ".tmp"
    with open(tmp, "w") as f:
        json.dump(data, f, default=str)
    os.replace(tmp, STATE)
    return PERIOD


def _count(kind):
    @bpy.app.handlers.persistent
    def handler(*_args):
        _undo[kind] += 1
    return handler


os.makedirs(EXCHANGE, exist_ok=True)
bpy.app.handlers.undo_post.append(_count("undo"))
bpy.app.handlers.redo_post.append(_count("redo"))
bpy.app.timers.register(tick, first_interval=1.0, persistent=True)
