"""Issue 4 through the installed extension: markers, drag, refit, rebake, reset, undo, reload.

Scenes are small (icospheres of subdivision 2 or 3, 48 frames at 24 fps, two contacts) so a
refit takes about a second or three.
"""

import importlib

import bpy
import numpy as np
import pytest

from blender_helpers import EXT_MODULE, RecordingLayout, add_icosphere

TOL = 1e-3           # of the bounce length
KINDS = ("launch", "start", "end")


def mod(name):
    return importlib.import_module(f"{EXT_MODULE}.{name}")


@pytest.fixture(autouse=True)
def clean(ext, scene):
    """Also drop collections and curves (the shared ``scene`` fixture keeps them)."""
    for coll in list(bpy.data.collections):
        bpy.data.collections.remove(coll)
    for cu in list(bpy.data.curves):
        bpy.data.curves.remove(cu)
    mod("operators.markers.scheduler").clear_pending()
    yield
    mod("operators.markers.scheduler").clear_pending()


def ball(subdivisions=2, velocity=(1.5, 0.0, 0.0), name="Ball"):
    obj = add_icosphere(location=(0.0, 0.0, 2.0), subdivisions=subdivisions, name=name)
    obj.elastic_anim.initial_velocity = velocity
    return obj


def ours(obj=None):
    """Objects the extension created (by custom property), optionally only those of ``obj``."""
    out = []
    for o in bpy.data.objects:
        if o.get("elastic_anim_marker") is None and o.get("elastic_anim_curve") is None:
            continue
        if obj is None or o.get("elastic_anim_owner") == obj:
            out.append(o)
    return out


def empties(obj):
    return {(o["elastic_anim_marker"], o["elastic_anim_contact"]): o for o in ours(obj)
            if o.type == 'EMPTY'}


def baked_trajectory(obj):
    inputs = mod("operators.gather.inputs").gather(bpy.context, obj)
    return inputs, mod("operators.pipeline").simulate(inputs).trajectory


def markers_of(traj):
    return {m.key: m.position for m in mod("elastic_anim.refit").extract_markers(traj)}


def last_key(keys):
    return max((k for k in keys if k[0] != "launch"), key=lambda k: (k[1], k[0] == "end"))


def location_keys(obj):
    bpy_io = mod("operators.bpy_io")
    return {(fc.data_path, fc.array_index): bpy_io.fcurve_keys(fc).copy()
            for fc in bpy_io.action_fcurves(obj.animation_data.action, obj)}


def drag(marker, dx=0.0, dy=0.0):
    marker.location = (marker.location.x + dx, marker.location.y + dy, marker.location.z)
    bpy.context.view_layer.update()       # the depsgraph handler sees the move


def drag_last_farther(obj, factor=1.3):
    """Move the last marker ``factor`` times as far from the launch along x."""
    m = empties(obj)
    key = last_key(m)
    launch_x = m[("launch", -1)].location.x
    x = m[key].location.x
    drag(m[key], dx=(factor - 1.0) * (x - launch_x))
    return key, np.array(m[key].location, dtype=np.float64)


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
        assert o.type == 'EMPTY' and o.empty_display_type == 'SPHERE'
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


def test_refit_reaches_reachable_targets(ext, scene):
    """Every marker moved to where other per-bounce constants put it: reached to 1e-3."""
    obj = ball(subdivisions=2)
    bpy.ops.elastic_anim.bake()
    inputs, _ = baked_trajectory(obj)
    eng = mod("elastic_anim")
    model, start = mod("operators.refit.run").engine_setup(inputs)
    other = eng.dynamics.run(model, start, inputs.contact,
                             [eng.dynamics.ContactParams(7000.0, 1.6),
                              eng.dynamics.ContactParams(14000.0, 0.5)], inputs.duration)
    goal = markers_of(other)
    m = empties(obj)
    assert set(goal) == set(m)
    for key, pos in goal.items():
        if key[0] != "launch":
            m[key].location = pos
    bpy.context.view_layer.update()
    obj.elastic_anim.refit_mode = 'SEQUENTIAL'
    assert bpy.ops.elastic_anim.refit() == {'FINISHED'}
    res = mod("operators.refit.run").last_result("Ball")
    length = res.bounce_length
    got = markers_of(res.trajectory)
    m = empties(obj)
    for key, pos in goal.items():
        assert np.linalg.norm(got[key] - pos) < TOL * length, key          # engine
        assert np.linalg.norm(np.array(m[key].location) - pos) < TOL * length, key  # Empties
    seg = obj.elastic_anim.segments
    assert abs(seg[0].kappa / 7000.0 - 1) < 0.01 and abs(seg[0].damping - 1.6) < 0.02
    assert all(s.custom for s in seg) and all(0 <= s.residual < TOL * length for s in seg)
    assert all(o.empty_display_type == 'SPHERE' for o in m.values())   # all moved: none relocated
    assert "Ball.path.original" in bpy.data.objects                    # the ghost, before/after


def test_drag_last_marker_farther_refit_rebake_and_one_undo_step(ext, scene, capfd):
    scheduler = mod("operators.markers.scheduler")
    obj = ball(subdivisions=3)
    s = obj.elastic_anim
    s.fit_launch_velocity = True
    s.use_deflection = True
    s.refit_mode = 'SEQUENTIAL'
    assert s.max_deflection_deg == 10.0
    bpy.ops.elastic_anim.bake()
    bpy.ops.ed.undo_push(message="Bake")
    keys_before = location_keys(obj)
    sim_before = {k: tuple(o.location) for k, o in empties(obj).items()}
    key, where = drag_last_farther(obj)
    bpy.ops.ed.undo_push(message="Move")          # what the Move tool pushes when it ends
    # The timer's work, run explicitly (background mode has no event loop).
    assert scheduler.pending()["refit"] == ["Ball"]
    done = scheduler.run_pending()
    assert done == [("refit", "Ball", {'FINISHED'})]
    out = capfd.readouterr().out
    assert "Refit 2 bounces of 'Ball'" in out
    res = mod("operators.refit.run").last_result("Ball")
    obj = bpy.data.objects["Ball"]
    s = obj.elastic_anim
    length = res.bounce_length
    got = markers_of(res.trajectory)
    m = empties(obj)
    np.testing.assert_allclose(res.targets[key], where, atol=1e-9)
    for k, target in res.targets.items():
        # Along the floor every marker lands on its target to 1e-3 of a bounce; the heights
        # of contact start/end follow the facet that touches (a few mm here, reported).
        assert np.linalg.norm((got[k] - target)[:2]) < TOL * length, k
        assert np.linalg.norm(got[k] - target) < 1e-2 * length, k
        assert np.abs(np.array(m[k].location) - got[k]).max() < 1e-5, k   # Empties = engine
    np.testing.assert_allclose(s.initial_velocity, res.launch_velocity, rtol=1e-6)
    assert np.linalg.norm(np.array(s.base_velocity) - (1.5, 0.0, 0.0)) < 1e-7
    assert s.launch_fitted and all(seg.custom for seg in s.segments)
    # Relocated markers are cones, the dragged one (pinned) a sphere, the launch a sphere.
    assert m[key].empty_display_type == 'SPHERE'
    assert m[("end", 0)].empty_display_type == 'CONE'
    assert m[("launch", -1)].empty_display_type == 'SPHERE'
    assert location_keys(obj)[("location", 0)][-1, 1] > keys_before[("location", 0)][-1, 1] + 0.3
    assert "Ball.path.original" in bpy.data.objects
    # One undo step gives back the previous bake (the dragged, pinned marker stays).
    bpy.ops.ed.undo()
    obj = bpy.data.objects["Ball"]
    again = location_keys(obj)
    assert all(np.array_equal(keys_before[k], again[k]) for k in keys_before)
    assert not any(seg.custom for seg in obj.elastic_anim.segments)
    assert tuple(obj.elastic_anim.initial_velocity) == (1.5, 0.0, 0.0)
    assert [(p.kind, p.contact) for p in obj.elastic_anim.pins] == [key]
    m = empties(obj)
    assert {k: tuple(o.location) for k, o in m.items() if k != key} == \
        {k: v for k, v in sim_before.items() if k != key}
    assert "Ball.path.original" not in bpy.data.objects
    bpy.context.view_layer.update()
    assert scheduler.pending()["refit"] == []       # undo does not re-trigger the refit
    scheduler.schedule_refit("Ball")
    bpy.ops.ed.redo()                              # undo/redo drop what was scheduled
    assert scheduler.pending()["refit"] == []
    assert bpy.data.objects["Ball"].elastic_anim.segments[0].custom   # the refit is back


def test_unreachable_sideways_drag_warns_and_changes_nothing_else(ext, scene, capfd):
    obj = ball(subdivisions=2)
    s = obj.elastic_anim
    s.auto_refit = False
    s.refit_mode = 'SEQUENTIAL'
    bpy.ops.elastic_anim.bake()
    start0 = tuple(empties(obj)[("start", 0)].location)
    m = empties(obj)
    key = last_key(m)
    drag(m[key], dy=0.6)
    capfd.readouterr()
    assert bpy.ops.elastic_anim.refit() == {'FINISHED'}
    out = capfd.readouterr().out
    warnings = [ln for ln in out.splitlines() if ln.startswith("Warning:")]
    assert any(f"Ball.{key[0]}.{key[1]}:" in ln and "tilt" in ln for ln in warnings), out
    assert any(line.startswith("!") for line in s.refit_report.splitlines())
    assert tuple(s.initial_velocity) == (1.5, 0.0, 0.0) and not s.launch_fitted
    assert s.kappa == 1.0e4 and s.damping == 1.0
    assert all(tuple(seg.tilt) == (0.0, 0.0) for seg in s.segments)
    m = empties(obj)
    assert tuple(m[("start", 0)].location) == start0          # start 0 needs the launch fit
    assert all(abs(o.location.y) < 1e-3 for o in m.values())   # no sideways motion
    assert [(p.kind, p.contact) for p in s.pins] == [key]      # the artist's place is kept
    assert abs(s.pins[0].position[1] - 0.6) < 1e-6
    assert s.segments[key[1]].residual > 0.5


def test_reset_markers_and_reset_parameters(ext, scene):
    obj = ball(subdivisions=2)
    s = obj.elastic_anim
    s.auto_refit = False
    s.fit_launch_velocity = True
    s.refit_mode = 'SEQUENTIAL'
    bpy.ops.elastic_anim.bake()
    keys0 = location_keys(obj)
    sim0 = {k: tuple(o.location) for k, o in empties(obj).items()}
    drag_last_farther(obj, 1.1)
    assert bpy.ops.elastic_anim.refit() == {'FINISHED'}
    assert any(o.empty_display_type == 'CONE' for o in empties(obj).values())
    drag(empties(obj)[("end", 0)], dx=0.3)                 # a new drag, not refit yet
    assert bpy.ops.elastic_anim.reset_markers() == {'FINISHED'}
    m = empties(obj)
    assert not s.pins and all(o.empty_display_type == 'SPHERE' for o in m.values())
    assert all(tuple(o.location) == tuple(o["elastic_anim_simulated"]) for o in m.values())
    assert all(seg.custom for seg in s.segments)           # the fit itself is kept
    assert bpy.ops.elastic_anim.reset_parameters() == {'FINISHED'}
    assert not any(seg.custom for seg in s.segments)
    assert all(seg.kappa == s.kappa and seg.damping == s.damping and tuple(seg.tilt) == (0, 0)
               for seg in s.segments)
    assert tuple(s.initial_velocity) == (1.5, 0.0, 0.0) and not s.launch_fitted
    assert "Ball.path.original" not in bpy.data.objects
    keys = location_keys(obj)
    assert all(np.array_equal(keys0[k], keys[k]) for k in keys0)    # the first bake again
    assert {k: tuple(o.location) for k, o in empties(obj).items()} == sim0


def test_editing_a_bounce_rebakes_with_its_constants(ext, scene):
    scheduler = mod("operators.markers.scheduler")
    obj = ball()
    bpy.ops.elastic_anim.bake()
    seg = obj.elastic_anim.segments[1]
    seg.damping = 4.0                                       # as in the list of the panel
    assert seg.custom and not obj.elastic_anim.segments[0].custom
    assert scheduler.pending()["rebake"] == ["Ball"]
    assert scheduler.run_pending() == [("rebake", "Ball", {'FINISHED'})]
    eng = mod("elastic_anim")
    inputs, traj = baked_trajectory(obj)
    assert [p.damping for p in inputs.segments] == [1.0, 4.0]
    model, start = mod("operators.refit.run").engine_setup(inputs)
    expect = markers_of(eng.dynamics.run(model, start, inputs.contact,
                                         [eng.dynamics.ContactParams(1e4, 1.0),
                                          eng.dynamics.ContactParams(1e4, 4.0)],
                                         inputs.duration))
    for key, o in empties(obj).items():
        np.testing.assert_allclose(o.location, expect[key], atol=1e-6)
    # The base Stiffness still drives the bounces that were not edited.
    obj.elastic_anim.kappa = 2.0e4
    bpy.ops.elastic_anim.bake()
    assert obj.elastic_anim.segments[0].kappa == 2.0e4
    assert obj.elastic_anim.segments[1].kappa == 1.0e4 and obj.elastic_anim.segments[1].custom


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


def test_refit_with_a_marker_active_refits_its_object(ext, scene):
    obj = ball()
    bpy.ops.elastic_anim.bake(object_name=obj.name)
    key, _ = drag_last_farther(obj, 1.05)
    marker = empties(obj)[key]
    bpy.context.view_layer.objects.active = marker
    assert bpy.ops.elastic_anim.refit() == {'FINISHED'}
    assert obj.elastic_anim.segments[key[1]].custom or obj.elastic_anim.segments[0].custom


def test_refit_prints_progress_and_a_cancel_changes_nothing(ext, scene, capfd, monkeypatch):
    obj = ball()
    bpy.ops.elastic_anim.bake(object_name=obj.name)
    keys = location_keys(obj)
    constants = [(s.kappa, s.damping, s.custom) for s in obj.elastic_anim.segments]
    drag_last_farther(obj, 1.1)
    refit_mod = mod("operators.refit.operator")
    real = refit_mod.Progress

    class CancelAtSecond(real):
        def __call__(self, fraction):
            super().__call__(fraction)
            self.cancelled = self.calls >= 2
            return self.cancelled

    monkeypatch.setattr(refit_mod, "Progress", CancelAtSecond)
    assert bpy.ops.elastic_anim.refit(object_name=obj.name) == {'CANCELLED'}
    assert "Refit of 'Ball' cancelled; nothing was changed" in capfd.readouterr().out
    monkeypatch.setattr(refit_mod, "Progress", real)
    for k, v in location_keys(obj).items():
        assert np.array_equal(v, keys[k])
    assert [(s.kappa, s.damping, s.custom) for s in obj.elastic_anim.segments] == constants
    capfd.readouterr()
    assert bpy.ops.elastic_anim.refit(object_name=obj.name) == {'FINISHED'}
    out = capfd.readouterr().out
    assert "elastic_anim: refit 100%" in out
