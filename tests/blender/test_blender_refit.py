"""The refit through the installed extension: drag, refit, rebake, reset, undo, cancel.

Scenes are small (icospheres of subdivision 2 or 3, 48 frames at 24 fps, two contacts) so a
refit takes about a second or three.
"""

import numpy as np
import pytest

import bpy

from marker_helpers import (
    SHAPE,
    TOL,
    activate,
    baked_trajectory,
    ball,
    clean,  # noqa: F401  (autouse fixture)
    drag,
    drag_last_farther,
    empties,
    last_key,
    location_keys,
    markers_of,
    mod,
)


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
    assert all(o.empty_display_type == SHAPE[k[0]] for k, o in m.items())   # all moved: none relocated
    assert "Ball.path.original" in bpy.data.objects                    # the ghost, before/after


def test_drag_last_marker_farther_refit_rebake_and_one_undo_step(ext, scene, capfd):
    scheduler = mod("operators.markers.scheduler")
    obj = ball(subdivisions=3)
    s = obj.elastic_anim
    s.contact_model = 'PAPER'                     # the Floor Tilt control of the paper model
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
    # Relocated markers are cones (an end's pointing down), the dragged one (pinned) keeps
    # its kind's shape with its name and axes, the launch shows axes.
    assert m[key].empty_display_type == SHAPE[key[0]] and m[key].show_name and m[key].show_axis
    assert m[("end", 0)].empty_display_type == 'CONE' and not m[("end", 0)].show_name
    np.testing.assert_allclose(m[("end", 0)].rotation_euler, (-0.5 * np.pi, 0.0, 0.0), atol=1e-6)
    assert m[("launch", -1)].empty_display_type == 'ARROWS'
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


def move_tool_drag(obj, factor=1.1):
    """The last marker moved by Blender's Move tool (``transform.translate`` with undo, which
    pushes the tool's "Move" step and registers the operator, as the modal tool does when it
    ends), then the depsgraph update that shows the move to the handler."""
    m = empties(obj)
    key = last_key(m)
    dx = (factor - 1.0) * (m[key].location.x - m[("launch", -1)].location.x)
    activate(m[key])
    assert bpy.ops.transform.translate('EXEC_DEFAULT', True, value=(dx, 0.0, 0.0)) == {'FINISHED'}
    bpy.context.view_layer.update()
    return key, tuple(empties(obj)[key].location)


def test_move_tool_drag_and_its_auto_refit_are_one_undo_step(ext, scene):
    """Ctrl+Z after a Move-tool drag and its auto refit gives back the bake before the drag
    (marker, pins, keys, constants); Ctrl+Shift+Z gives back the drag with its refit; neither
    schedules a refit."""
    scheduler = mod("operators.markers.scheduler")
    obj = ball(subdivisions=2)
    obj.elastic_anim.refit_mode = 'SEQUENTIAL'
    bpy.ops.elastic_anim.bake()
    activate(obj)
    bpy.ops.ed.undo_push(message="Bake")
    keys_before = location_keys(obj)
    sim_before = {k: tuple(o.location) for k, o in empties(obj).items()}
    key, where = move_tool_drag(obj)
    assert where != sim_before[key]
    assert scheduler.pending()["refit"] == ["Ball"] and scheduler.joins_move("Ball")
    assert scheduler.run_pending() == [("refit", "Ball", {'FINISHED'})]
    obj = bpy.data.objects["Ball"]
    keys_refit = location_keys(obj)
    refit_marker = tuple(empties(obj)[key].location)
    assert not all(np.array_equal(keys_before[k], keys_refit[k]) for k in keys_before)
    assert refit_marker != sim_before[key]                    # the rebake followed the drag
    assert bpy.ops.ed.undo() == {'FINISHED'}                 # one step: drag and refit
    obj = bpy.data.objects["Ball"]
    assert all(np.array_equal(keys_before[k], v) for k, v in location_keys(obj).items())
    assert {k: tuple(o.location) for k, o in empties(obj).items()} == sim_before
    assert len(obj.elastic_anim.pins) == 0
    assert not any(seg.custom for seg in obj.elastic_anim.segments)
    assert "Ball.path.original" not in bpy.data.objects
    bpy.context.view_layer.update()
    assert scheduler.pending()["refit"] == []
    assert bpy.ops.ed.redo() == {'FINISHED'}                 # one step: drag and refit again
    obj = bpy.data.objects["Ball"]
    assert all(np.array_equal(keys_refit[k], v) for k, v in location_keys(obj).items())
    assert tuple(empties(obj)[key].location) == refit_marker
    assert [(p.kind, p.contact) for p in obj.elastic_anim.pins] == [key]
    assert all(seg.custom for seg in obj.elastic_anim.segments)
    assert not bpy.ops.ed.redo.poll()                        # no drag-only step left over
    bpy.context.view_layer.update()
    assert scheduler.pending()["refit"] == []


def test_a_refit_after_another_registered_operator_is_its_own_undo_step(ext, scene):
    """A selection between the drag and the refit: the Move step is no longer the active one,
    so the refit is a step of its own (undoing it keeps the drag and the selection)."""
    scheduler = mod("operators.markers.scheduler")
    obj = ball(subdivisions=2)
    obj.elastic_anim.refit_mode = 'SEQUENTIAL'
    bpy.ops.elastic_anim.bake()
    activate(obj)
    bpy.ops.ed.undo_push(message="Bake")
    key, where = move_tool_drag(obj)
    assert bpy.ops.object.select_all('EXEC_DEFAULT', True, action='DESELECT') == {'FINISHED'}
    assert not scheduler.joins_move("Ball")
    assert scheduler.run_pending() == [("refit", "Ball", {'FINISHED'})]
    assert bpy.ops.ed.undo() == {'FINISHED'}
    obj = bpy.data.objects["Ball"]
    assert tuple(empties(obj)[key].location) == where        # the drag stays
    assert not any(seg.custom for seg in obj.elastic_anim.segments)
    assert not bpy.context.selected_objects
    bpy.context.view_layer.update()
    assert scheduler.pending()["refit"] == []                # the restored drag is not new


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
    assert not s.pins and all(o.empty_display_type == SHAPE[k[0]] for k, o in m.items())
    assert not any(o.show_name or o.show_axis for o in m.values())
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


@pytest.mark.parametrize("accuracy", ["FINAL", "DRAFT"])
def test_rebake_writes_the_refit_motion_which_a_fresh_run_reproduces(ext, scene, accuracy):
    """The refit stores float32 constants and hands its trajectory to the bake cache: the
    rebake writes exactly the refit's motion, and simulating the stored inputs again from
    scratch gives the same contacts, at either Accuracy (the refit integrates at the bake's
    tolerance)."""
    obj = ball(subdivisions=2)
    obj.elastic_anim.refit_mode = 'SEQUENTIAL'
    obj.elastic_anim.accuracy = accuracy
    bpy.ops.elastic_anim.bake()
    drag_last_farther(obj, factor=1.05)
    assert bpy.ops.elastic_anim.refit() == {'FINISHED'}
    res = mod("operators.refit.run").last_result("Ball")
    inputs, traj = baked_trajectory(obj)            # the bake cache's, for the stored inputs
    assert traj is res.trajectory
    eng = mod("elastic_anim")
    model, start = mod("operators.refit.run").engine_setup(inputs)
    assert model.rtol == {"FINAL": eng.dynamics.DEFAULT_RTOL, "DRAFT": eng.dynamics.DRAFT_RTOL}[accuracy]
    again = eng.dynamics.run(model, start, inputs.contact, list(inputs.segments), inputs.duration)
    assert len(again.contacts) == len(traj.contacts)
    for a, b in zip(again.contacts, traj.contacts):
        np.testing.assert_allclose(a.start_position, b.start_position, rtol=0, atol=1e-12)
        if b.end_time is not None:
            np.testing.assert_allclose(a.end_position, b.end_position, rtol=0, atol=1e-12)
    m = empties(obj)
    for key, pos in markers_of(traj).items():        # the Empties are where that motion has them
        np.testing.assert_allclose(np.array(m[key].location), pos, atol=1e-6)
