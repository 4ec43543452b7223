"""Markers through the installed extension: names, properties, drag, pins, the handler,
the timer, the Direct panel, save/reload and Clear (the refit itself: test_blender_refit.py).

Scenes are small (icospheres of subdivision 2 or 3, 48 frames at 24 fps, two contacts).
"""

import numpy as np
import pytest

import bpy

from blender_helpers import EXT_MODULE, RecordingLayout
from marker_helpers import (
    SHAPE,
    TreeLayout,
    activate,
    baked_trajectory,
    ball,
    clean,  # noqa: F401  (autouse fixture)
    drag,
    drag_last_farther,
    draw_panel,
    empties,
    markers_of,
    mod,
    ours,
)

#: Pixels per character of a number in Blender's UI font at scale 1 (digits; tests/gui
#: measures the real font).
CHAR_PX = 6.0
#: Pixels a text needs besides its glyphs inside a list cell.
TEXT_PAD_PX = 8
#: Width (px) a bounce-list row gets in the default sidebar (measured: tests/gui).
DEFAULT_LIST_PX = 216

# --------------------------------------------------------------------------- markers

def test_bake_writes_markers_with_names_and_properties(ext, scene):
    obj = ball()
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    inputs, traj = baked_trajectory(obj)
    expected = markers_of(traj)
    n = len(traj.contacts)
    assert n == 2
    m = empties(obj)
    names = {"Ball.launch"} | {f"Ball.{k}.{j}" for k in ("start", "end") for j in range(n)}
    assert {o.name for o in m.values()} == names
    assert set(m) == set(expected)
    coll = bpy.data.collections["EA Markers Ball"]
    assert coll.name in scene.collection.children and coll.hide_render
    radius = inputs.body.bounding_radius
    for (kind, j), o in m.items():
        assert o.name == ("Ball.launch" if kind == "launch" else f"Ball.{kind}.{j}")
        assert o["elastic_anim_marker"] == kind and o["elastic_anim_contact"] == j
        assert o["elastic_anim_owner"] == obj
        assert o.type == 'EMPTY' and o.empty_display_type == SHAPE[kind]
        assert not o.show_name and not o.show_axis and tuple(o.rotation_euler) == (0.0, 0.0, 0.0)
        assert 0.02 * radius < o.empty_display_size < 0.5 * radius
        assert o.hide_render and list(o.users_collection) == [coll]
        np.testing.assert_allclose(o.location, expected[(kind, j)], atol=1e-6)
    assert tuple(m[("launch", -1)].lock_location) == (True, True, True)
    path = bpy.data.objects["Ball.path"]
    assert path.type == 'CURVE' and path["elastic_anim_curve"] == "path" and path.hide_render
    pts = np.array([p.co[:3] for p in path.data.splines[0].points])
    assert len(pts) > len(inputs.frames) and np.abs(pts[0] - expected[("launch", -1)]).max() < 1e-6
    assert "Ball.path.original" not in bpy.data.objects         # no ghost before an edit
    s = obj.elastic_anim
    assert len(s.segments) == n and not s.pins
    assert all(not seg.custom and seg.kappa == s.kappa and seg.damping == s.damping
               for seg in s.segments)

def test_rebake_updates_in_place_and_survives_a_deleted_collection(ext, scene):
    obj = ball()
    bpy.ops.elastic_anim.bake()
    before = sorted(o.name for o in bpy.data.objects)
    counts = (len(bpy.data.objects), len(bpy.data.curves), len(bpy.data.collections))
    for _ in range(2):
        assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert sorted(o.name for o in bpy.data.objects) == before
    assert (len(bpy.data.objects), len(bpy.data.curves), len(bpy.data.collections)) == counts
    # The artist deletes the collection (its objects land in the scene collection) ...
    coll = bpy.data.collections["EA Markers Ball"]
    for o in list(coll.objects):
        scene.collection.objects.link(o)
    bpy.data.collections.remove(coll)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    coll = bpy.data.collections["EA Markers Ball"]
    assert sorted(o.name for o in bpy.data.objects) == before
    assert all(list(o.users_collection) == [coll] for o in ours(obj))
    # ... or renames it: it is still found by its custom properties, nothing duplicated.
    coll.name = "My markers"
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert sorted(o.name for o in bpy.data.objects) == before
    assert len(bpy.data.collections) == counts[2]
    # ... or deletes it with everything in it.
    for o in list(coll.objects):
        bpy.data.objects.remove(o)
    bpy.data.collections.remove(coll)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert sorted(o.name for o in bpy.data.objects) == before


# --------------------------------------------------------------------------- drag

def test_dragging_a_marker_pins_it_and_schedules_the_auto_refit(ext, scene):
    scheduler = mod("operators.markers.scheduler")
    obj = ball()
    bpy.ops.elastic_anim.bake()
    bpy.context.view_layer.update()
    assert not obj.elastic_anim.pins and scheduler.pending()["refit"] == []  # own writes ignored
    assert obj.elastic_anim.auto_refit                                      # default on
    key, where = drag_last_farther(obj)
    pins = obj.elastic_anim.pins
    assert [(p.kind, p.contact) for p in pins] == [key]
    np.testing.assert_allclose(pins[0].position, where, atol=1e-7)
    assert scheduler.pending()["refit"] == ["Ball"]
    # Dragging on (more depsgraph updates) moves the same pin; nothing else is pinned.
    drag(empties(obj)[key], dx=0.1)
    assert len(pins) == 1 and abs(pins[0].position[0] - (where[0] + 0.1)) < 1e-6
    # Without Auto Refit the marker is pinned but nothing is scheduled.
    scheduler.clear_pending()
    obj.elastic_anim.auto_refit = False
    drag(empties(obj)[("end", 0)], dx=0.2)
    assert len(pins) == 2 and scheduler.pending()["refit"] == []
    # The launch is locked and never pinned.
    drag(empties(obj)[("launch", -1)], dx=0.5)
    assert len(pins) == 2

def test_save_reload_keeps_markers_pins_bounces_and_the_handler(ext, scene, tmp_path):
    scheduler = mod("operators.markers.scheduler")
    obj = ball()
    s = obj.elastic_anim
    s.auto_refit = False
    s.refit_mode = 'SEQUENTIAL'
    bpy.ops.elastic_anim.bake()
    key, where = drag_last_farther(obj, 1.1)
    assert bpy.ops.elastic_anim.refit() == {'FINISHED'}
    segs = [(g.kappa, g.damping, tuple(g.tilt), g.custom, g.end_residual) for g in s.segments]
    names = sorted(o.name for o in ours(obj))
    path = str(tmp_path / "directed.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects["Ball"]
    s = obj.elastic_anim
    assert sorted(o.name for o in ours(obj)) == names
    assert [(g.kappa, g.damping, tuple(g.tilt), g.custom, g.end_residual)
            for g in s.segments] == segs
    assert [(p.kind, p.contact) for p in s.pins] == [key]
    np.testing.assert_allclose(s.pins[0].position, where, atol=1e-7)
    assert "Ball.path.original" in bpy.data.objects
    assert any(getattr(f, "__name__", "") == "on_depsgraph_update"
               for f in bpy.app.handlers.depsgraph_update_post)
    bpy.context.view_layer.update()
    assert len(s.pins) == 1                              # loading is not a drag
    s.auto_refit = True
    drag(empties(obj)[("end", 0)], dx=0.25)             # the handler still works
    assert len(s.pins) == 2 and scheduler.pending()["refit"] == ["Ball"]

def test_clear_removes_markers_and_curves_only(ext, scene):
    obj = ball()
    obj.elastic_anim.contact_model = 'PAPER'            # five markers in the range, as counted below
    impostor = bpy.data.objects.new("Ball.start.0", None)   # the artist's own, same name
    scene.collection.objects.link(impostor)
    bpy.ops.elastic_anim.bake()
    drag_last_farther(obj, 1.1)
    obj.elastic_anim.refit_mode = 'SEQUENTIAL'
    bpy.ops.elastic_anim.refit()
    assert len(ours(obj)) == 7                          # 5 markers, path and ghost
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert ours() == [] and len(bpy.data.curves) == 0
    assert "EA Markers Ball" not in bpy.data.collections
    assert impostor.name in bpy.data.objects and impostor.get("elastic_anim_marker") is None
    assert not obj.elastic_anim.pins and not obj.elastic_anim.bake.baked

def test_direct_panel_and_bounce_list_draw(ext, scene):
    obj = ball()
    bpy.ops.elastic_anim.bake()
    log = []
    fake = type("P", (), {"layout": RecordingLayout(log)})()
    bpy.types.VIEW3D_PT_elastic_anim_direct.draw(fake, bpy.context)
    assert {"elastic_anim.refit", "elastic_anim.reset_markers", "elastic_anim.reset_parameters",
            "auto_refit", "refit_mode", "fit_launch_velocity", "use_deflection",
            "max_deflection_deg", "ELASTIC_ANIM_UL_segments"} <= set(log)
    log.clear()
    ul = bpy.types.ELASTIC_ANIM_UL_segments
    s = obj.elastic_anim
    ul.draw_item(None, bpy.context, RecordingLayout(log), s, s.segments[0], 0, s, "active_segment", 0)
    assert log.count("kappa") == 1 and log.count("damping") == 1
    assert log.count("elastic_anim.toggle_pin") == 2

def test_handler_is_removed_on_disable_and_added_once_on_enable(ext, scene):
    import addon_utils

    def ours_registered():
        return [f for f in bpy.app.handlers.depsgraph_update_post
                if getattr(f, "__name__", "") == "on_depsgraph_update"
                and getattr(f, "__module__", "").startswith(EXT_MODULE)]

    assert len(ours_registered()) == 1
    addon_utils.disable(EXT_MODULE)
    try:
        assert ours_registered() == []
    finally:
        addon_utils.enable(EXT_MODULE, default_set=True)
    assert len(ours_registered()) == 1

def test_timer_callback_waits_for_the_debounce_then_runs(ext, scene):
    """The ``bpy.app.timers`` callback itself (background mode never calls it on its own)."""
    import time
    scheduler = mod("operators.markers.scheduler")
    obj = ball()
    bpy.ops.elastic_anim.bake()
    assert not scheduler.transform_running()
    before = tuple(empties(obj)[("end", 0)].location)
    obj.elastic_anim.segments[0].kappa = 2.0e4
    wait = scheduler.on_timer()
    assert wait is not None and 0.0 < wait <= scheduler.DEBOUNCE    # too early: nothing ran
    assert scheduler.pending()["rebake"] == ["Ball"]
    time.sleep(scheduler.DEBOUNCE + 0.05)
    assert scheduler.on_timer() is None                               # ran, timer ends
    assert scheduler.pending() == {"refit": [], "rebake": []}
    assert tuple(empties(obj)[("end", 0)].location) != before     # rebaked: a harder bounce

def test_a_new_object_of_a_removed_ones_name_gets_the_documented_marker_names(ext, scene):
    old = ball()
    bpy.ops.elastic_anim.bake(object_name=old.name)
    stale = {o.name for o in ours(old)}
    assert "Ball.end.0" in stale
    bpy.data.objects.remove(old)                      # its markers are orphans now
    assert all(o.get("elastic_anim_owner") is None for o in ours())
    new = ball()
    assert new.name == "Ball"
    assert bpy.ops.elastic_anim.bake(object_name="Ball") == {'FINISHED'}
    names = {o.name for o in ours(new)}
    assert "Ball.launch" in names and "Ball.end.0" in names and "Ball.path" in names
    assert not any(".00" in n for n in names)
    assert len(ours()) == len(names)                  # the orphans that held the names went
    assert bpy.data.collections.get("EA Markers Ball").get("elastic_anim_owner") == new

# --------------------------------------------------------------------------- what the window shows

PANELS = ("VIEW3D_PT_elastic_anim", "VIEW3D_PT_elastic_anim_physics",
          "VIEW3D_PT_elastic_anim_launch", "VIEW3D_PT_elastic_anim_squash",
          "VIEW3D_PT_elastic_anim_direct")


def test_panels_show_the_owner_while_a_marker_or_the_path_is_active(ext, scene):
    obj = ball()
    bpy.ops.elastic_anim.bake()
    obj.elastic_anim.mass = 2.5
    other = bpy.data.objects.new("Plain empty", None)
    scene.collection.objects.link(other)
    for o in [obj, bpy.data.objects["Ball.path"]] + list(empties(obj).values()):
        activate(o)
        assert all(getattr(bpy.types, p).poll(bpy.context) for p in PANELS), o.name
        log = []
        for p in PANELS:
            draw_panel(p, log)
        props = [(e[1], e[2]) for e in log if e[0] == "prop"]
        assert (obj.elastic_anim, "mass") in props
        assert ("list", mod("ui.idnames").SEGMENTS_LIST) in log
    activate(other)
    assert not any(getattr(bpy.types, p).poll(bpy.context) for p in PANELS)


def test_launch_marker_gives_way_and_kinds_look_distinct(ext, scene):
    obj = ball()
    bpy.ops.elastic_anim.bake()
    inputs, _ = baked_trajectory(obj)
    radius = inputs.body.bounding_radius
    m = empties(obj)
    launch = m[("launch", -1)]
    assert launch.hide_select and not any(o.hide_select for k, o in m.items() if k[0] != "launch")
    sizes = {kind: {round(o.empty_display_size / radius, 6) for k, o in m.items() if k[0] == kind}
             for kind in ("launch", "start", "end")}
    assert all(len(v) == 1 for v in sizes.values())
    assert max(sizes["launch"]) < min(sizes["start"]) < min(sizes["end"]) < 0.5
    assert not any(o.show_name for o in m.values())            # nothing pinned yet
    obj.elastic_anim.auto_refit = False
    key, _ = drag_last_farther(obj)
    assert [k for k, o in empties(obj).items() if o.show_name] == [key]   # pinned: named
    assert [k for k, o in empties(obj).items() if o.show_axis] == [key]   # and with axes
    assert empties(obj)[key].empty_display_type == SHAPE[key[0]]          # its kind's shape


def test_start_end_pinned_relocated_unreachable_look_distinct(ext):
    """Apart from size: start and end differ in every state; plain, pinned, relocated and
    unreachable differ for each kind; a relocated cone points up at a start, down at an end."""
    look = mod("operators.markers.objects").look
    states = {"plain": {}, "pinned": {"pinned": True}, "relocated": {"relocated": True},
              "unreachable": {"unreachable": True, "pinned": True}}
    looks = {(kind, st): look(kind, **kw) for kind in ("start", "end") for st, kw in states.items()}
    for st in ("plain", "pinned", "relocated"):
        assert looks[("start", st)] != looks[("end", st)], st
    for kind in ("start", "end"):
        assert len({looks[(kind, st)] for st in states}) == len(states), kind
    assert look("launch") not in looks.values()
    assert looks[("start", "plain")][0] == 'SPHERE' and looks[("end", "plain")][0] == 'PLAIN_AXES'
    assert looks[("end", "unreachable")][0] == 'CUBE'
    assert looks[("start", "relocated")][:2] == ('CONE', pytest.approx(0.5 * np.pi))
    assert looks[("end", "relocated")][:2] == ('CONE', pytest.approx(-0.5 * np.pi))
    assert looks[("end", "unreachable")][2] and looks[("end", "pinned")][2:] == (True, True)


def test_minimum_size_outlines_follow_the_marker_shapes(ext):
    """The outline of a too small marker, in region pixels (y up) around c = (100, 50), r = 8:
    a circle, a square, a triangle pointing as the cone does, an X; none for the launch."""
    glyph = mod("operators.markers.overlay").glyph
    c, r = np.array([100.0, 50.0]), 8.0
    circle = glyph('SPHERE', 0.0, c, r)
    assert circle.shape[1:] == (2, 2) and len(circle) >= 12
    np.testing.assert_allclose(np.linalg.norm(circle - c, axis=2), r)
    np.testing.assert_allclose(circle[:, 1], np.roll(circle[:, 0], -1, axis=0))   # closed
    square = glyph('CUBE', 0.0, c, r)
    np.testing.assert_allclose(np.sort(np.abs(square[:, 0] - c).ravel()), [r] * 8)
    for tilt, sign in ((0.5 * np.pi, 1.0), (-0.5 * np.pi, -1.0)):
        tri = glyph('CONE', tilt, c, r)[:, 0]
        assert len(tri) == 3
        apex = tri[np.argmax(sign * tri[:, 1])]
        np.testing.assert_allclose(apex, c + (0.0, sign * r), atol=1e-9)
        np.testing.assert_allclose(tri.mean(axis=0), c, atol=1e-9)
    cross = glyph('PLAIN_AXES', 0.0, c, r)
    assert len(cross) == 2
    np.testing.assert_allclose(cross.mean(axis=1), [c, c])
    np.testing.assert_allclose(np.linalg.norm(cross[:, 1] - cross[:, 0], axis=1), 2 * np.sqrt(2) * r)
    assert glyph('ARROWS', 0.0, c, r).shape == (0, 2, 2)


def test_pinned_marker_of_a_contact_out_of_range_is_kept_as_unreachable(ext, scene):
    obj = ball()
    s = obj.elastic_anim
    s.auto_refit = False
    bpy.ops.elastic_anim.bake()
    key, where = drag_last_farther(obj)
    marker = empties(obj)[key]
    activate(marker)
    s.use_scene_range = False
    s.frame_start, s.frame_end = 1, int(s.segments[key[1]].frame) - 2   # that contact is gone
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    m = empties(obj)
    assert key in m and m[key] == marker and ("start", key[1]) not in m
    assert marker["elastic_anim_unreachable"] and marker.empty_display_type == 'CUBE'
    assert marker.show_name and not marker.show_axis
    np.testing.assert_allclose(marker.location, where, atol=1e-6)
    assert bpy.context.view_layer.objects.active == marker and marker.select_get()
    assert not any(o.get("elastic_anim_unreachable") for k, o in m.items() if k != key)
    s.use_scene_range = True                                # the contact is back
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    marker = empties(obj)[key]
    assert not marker["elastic_anim_unreachable"] and marker.empty_display_type == SHAPE[key[0]]
    assert marker.show_name and marker.show_axis                 # still pinned


def test_scene_range_shows_the_range_it_uses(ext, scene):
    obj = ball()
    s = obj.elastic_anim
    scene.frame_start, scene.frame_end = 3, 30
    s.frame_start, s.frame_end = 1, 250
    for use_scene, data, enabled in ((True, scene, False), (False, s, True)):
        s.use_scene_range = use_scene
        log = []
        draw_panel("VIEW3D_PT_elastic_anim_launch", log)
        drawn = {e[2]: (e[1], e[3]) for e in log if e[0] == "prop" and e[2].startswith("frame_")}
        assert drawn == {"frame_start": (data, enabled), "frame_end": (data, enabled)}
    assert s.frame_range(scene) == (1, 250)


def test_bounce_list_columns_have_a_header_widths_and_short_texts(ext, scene):
    direct = mod("ui.direct")
    obj = ball()
    bpy.ops.elastic_anim.bake()
    settings = obj.elastic_anim
    settings.segments[0].kappa = 12500.0
    log = []
    draw_panel("VIEW3D_PT_elastic_anim_direct", log)
    widths = [units for _, units in direct.COLUMNS]
    header = [(e[1], e[2]) for e in log if e[0] == "label" and e[1] in direct.HEADER]
    assert header == list(zip(direct.HEADER, widths))           # one cell per column
    assert not any("  " in e[1] for e in log if e[0] == "label")  # no spaced-out typed header
    log = []
    ul = bpy.types.ELASTIC_ANIM_UL_segments
    ul.draw_item(None, bpy.context, TreeLayout(log), settings, settings.segments[0], 0,
                 settings, "active_segment", 0)
    texts = direct.cell_texts(0, settings.segments[0])
    assert texts[0] == "0*"                                  # edited: its own constants
    assert [e for e in log if e[0] == "label"] == [("label", texts[0], widths[0]),
                                                   ("label", texts[4], widths[4])]
    for seg in settings.segments:
        texts = direct.cell_texts(0, seg)
        assert texts[1] == f"{seg.kappa:.1f}"
        for text, px in zip(texts, direct.column_widths()):
            assert len(text) * CHAR_PX + TEXT_PAD_PX <= px, (text, px)
    assert direct.miss_text(0.0469) == "46.9" and direct.miss_text(-1.0) == "-"
    assert sum(direct.column_widths()) <= DEFAULT_LIST_PX
