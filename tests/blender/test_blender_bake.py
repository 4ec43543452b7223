"""Bake / clear through the installed extension in background mode (no window)."""

import math

import numpy as np
import pytest

import bpy

from blender_helpers import RecordingLayout, add_icosphere, baked_world_vertices, expected_motion, triangles, volume_com

TOL = 1e-5  # m


def fcurves_of(obj, ext):
    from importlib import import_module
    bpy_io = import_module(ext.__name__ + ".operators.bpy_io")
    return {(fc.data_path, fc.array_index): fc
            for fc in bpy_io.action_fcurves(obj.animation_data.action, obj)}, bpy_io


def test_bake_keys_every_frame(ext, scene, capfd):
    obj = add_icosphere()
    assert bpy.app.background  # no real window: console progress
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    out = capfd.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith("elastic_anim: bake ")]
    assert len(lines) >= 2 and lines[-1] == "elastic_anim: bake 100%"
    assert "Baked 48 frames," in out and " contacts in " in out
    action = obj.animation_data.action
    assert action.name == "EA Icosphere"
    assert obj.rotation_mode == 'QUATERNION'
    curves, bpy_io = fcurves_of(obj, ext)
    assert set(curves) == {("location", i) for i in range(3)} | {
        ("rotation_quaternion", i) for i in range(4)}
    for fc in curves.values():
        keys = bpy_io.fcurve_keys(fc)
        assert np.array_equal(keys[:, 0], np.arange(1, 49))
        assert all(k.interpolation == 'LINEAR' for k in fc.keyframe_points)
    state = obj.elastic_anim.bake
    assert state.baked and state.action_name == action.name and state.contacts >= 1
    assert obj.elastic_anim.enabled


def _rotated_scaled(obj):
    obj.rotation_mode = 'XYZ'
    obj.rotation_euler = (0.3, -0.5, 1.1)
    obj.scale = (1.0, 0.7, 1.3)


def _origin_off_com(obj):
    # Move the mesh data, not the object: the origin is 0.4 m from the centre of mass.
    obj.data.transform(__import__("mathutils").Matrix.Translation((0.4, -0.25, 0.3)))


def _parented(obj):
    parent = bpy.data.objects.new("Parent", None)
    bpy.context.scene.collection.objects.link(parent)
    parent.location = (0.5, -1.0, 0.7)
    parent.rotation_euler = (0.2, 0.4, -0.9)
    parent.scale = (1.5, 1.5, 1.5)
    bpy.context.view_layer.update()
    world = obj.matrix_world.copy()
    obj.parent = parent
    obj.matrix_parent_inverse = parent.matrix_world.inverted()
    obj.matrix_world = world
    _rotated_scaled(obj)
    _origin_off_com(obj)
    # The parent's float32 matrices round the inputs by ~1e-7 m; the paper model's imposed
    # rolling keeps that below TOL, the rigid model's free spin and friction amplify it to
    # ~1.5e-5 m over the bounces (its own motion test is test_blender_rigid.py).
    obj.elastic_anim.contact_model = 'PAPER'


@pytest.mark.parametrize("setup", [None, _origin_off_com, _rotated_scaled, _parented],
                         ids=["plain", "origin_off_com", "rotated_scaled", "parented"])
def test_world_motion_matches_engine(ext, scene, setup):
    obj = add_icosphere(location=(0.2, 0.1, 2.0))
    s = obj.elastic_anim
    s.deform = False                       # rigid motion only: the squash has its own tests
    s.initial_velocity = (1.5, 0.5, 0.0)
    s.initial_angular_velocity = (0.0, 2.0, 1.0)
    if setup is not None:
        setup(obj)
    frames, com, verts, traj, rest = expected_motion(obj, scene)
    assert len(traj.contacts) >= 1
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    baked = baked_world_vertices(obj, scene, frames)
    tris = triangles(obj)
    baked_com = np.array([volume_com(v, tris) for v in baked])
    assert np.abs(baked_com - com).max() < TOL
    assert np.abs(baked - verts).max() < TOL          # rotation too, not only the COM
    assert np.abs(baked[0] - rest).max() < TOL        # the first frame is the initial pose


def test_contacts_are_visible(ext, scene):
    obj = add_icosphere(location=(0.0, 0.0, 2.0))
    obj.elastic_anim.deform = False        # the rigid rest mesh, not the squash
    scene.frame_end = 72
    frames, com, *_ = expected_motion(obj, scene)
    bpy.ops.elastic_anim.bake()
    assert obj.elastic_anim.bake.contacts >= 1
    z = np.array([baked_world_vertices(obj, scene, [f])[0][:, 2].min() for f in frames])
    lowest = int(np.argmin(z))
    assert z[lowest] < -0.05               # the rest mesh dips into the floor (soft contact) ...
    assert z[lowest] > -0.25               # ... but only 10-20 % of the radius
    assert z[lowest:].max() > 0.5          # and bounces back up
    assert com[:, 2].min() < 0.95


def test_default_icosphere_bounces_softly(ext, scene):
    """Blender's icosphere at the extension's defaults, dropped from 2 m: sinks about a tenth
    of its radius, bounces visibly (back above 1.5 m) and a few times, and loses height."""
    obj = add_icosphere(location=(0.0, 0.0, 2.0), lively=False)
    scene.frame_end = 250
    frames, com, verts, traj, _ = expected_motion(obj, scene)
    depth = -verts[:, :, 2].min()
    assert 0.08 < depth < 0.2
    assert len(traj.contacts) >= 3
    after_first = com[frames > frames[0] + 24 * traj.contacts[0].end_time, 2]
    assert 1.5 < after_first.max() < 1.95  # visible bounce, and energy lost


def _snapshot(obj):
    ad = obj.animation_data
    return dict(action=ad.action.name if ad and ad.action else None,
                has_ad=ad is not None, mode=obj.rotation_mode,
                loc=tuple(obj.location), eul=tuple(obj.rotation_euler),
                quat=tuple(obj.rotation_quaternion), aa=tuple(obj.rotation_axis_angle),
                scale=tuple(obj.scale),
                fake=ad.action.use_fake_user if ad and ad.action else None,
                actions=sorted(a.name for a in bpy.data.actions))


def test_clear_restores_previous_action_and_transform(ext, scene):
    obj = add_icosphere(location=(0.0, 0.0, 3.0))
    obj.rotation_mode = 'XZY'
    obj.rotation_euler = (0.1, 0.2, 0.3)
    obj.keyframe_insert("location", frame=1)
    obj.location = (1.0, 0.0, 3.0)
    obj.keyframe_insert("location", frame=48)
    obj.animation_data.action.name = "Artist"
    scene.frame_set(1)
    before = _snapshot(obj)
    bpy.ops.elastic_anim.bake()
    assert obj.animation_data.action.name == "EA Icosphere"
    assert bpy.data.actions["Artist"].use_fake_user  # kept safe while unassigned
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert _snapshot(obj) == before
    assert "EA Icosphere" not in bpy.data.actions
    assert not obj.elastic_anim.bake.baked


def test_clear_without_previous_animation(ext, scene):
    obj = add_icosphere(location=(0.3, 0.0, 2.5))
    before = _snapshot(obj)
    bpy.ops.elastic_anim.bake()
    bpy.ops.elastic_anim.clear_bake()
    assert _snapshot(obj) == before and obj.animation_data is None
    assert len(bpy.data.actions) == 0


def test_rebake_is_idempotent_and_deterministic(ext, scene):
    obj = add_icosphere(location=(0.0, 0.0, 2.0))
    obj.rotation_mode = 'AXIS_ANGLE'
    obj.rotation_axis_angle = (0.4, 0.0, 0.6, 0.8)
    obj.elastic_anim.initial_velocity = (1.0, 0.0, 0.0)
    before = _snapshot(obj)
    bpy.ops.elastic_anim.bake()
    curves, bpy_io = fcurves_of(obj, ext)
    first = {k: bpy_io.fcurve_keys(fc).copy() for k, fc in curves.items()}
    n_actions = len(bpy.data.actions)
    scene.frame_set(20)  # the current (baked) pose must not become the new start
    for _ in range(2):
        assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert len(bpy.data.actions) == n_actions
    assert obj.animation_data.action.name == "EA Icosphere"
    curves, _ = fcurves_of(obj, ext)
    again = {k: bpy_io.fcurve_keys(fc) for k, fc in curves.items()}
    assert all(np.array_equal(first[k], again[k]) for k in first)
    scene.frame_set(1)
    bpy.ops.elastic_anim.clear_bake()
    assert _snapshot(obj) == before


def test_draft_accuracy_bakes_at_the_draft_tolerance(ext, scene):
    """Accuracy Draft integrates at the engine's draft tolerance: the motion is that run's, a
    little off the Final one (within the draft's error), and going back to Final bakes the
    Final motion again (the motion cache tells the two apart)."""
    import importlib
    eng = importlib.import_module(ext.__name__ + ".elastic_anim")
    obj = add_icosphere(location=(0.2, 0.1, 2.0))
    s = obj.elastic_anim
    s.deform = False
    s.initial_velocity = (1.5, 0.5, 0.0)
    frames, _, final, _, _ = expected_motion(obj, scene)
    _, _, draft, traj, _ = expected_motion(obj, scene, rtol=eng.dynamics.DRAFT_RTOL)
    assert len(traj.contacts) >= 2
    s.accuracy = 'DRAFT'
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    baked = baked_world_vertices(obj, scene, frames)
    assert np.abs(baked - draft).max() < TOL
    assert 1e-7 < np.abs(baked - final).max() < 5e-3
    s.accuracy = 'FINAL'
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert np.abs(baked_world_vertices(obj, scene, frames) - final).max() < TOL


def test_changed_settings_rebake(ext, scene):
    obj = add_icosphere(location=(0.0, 0.0, 2.0))
    bpy.ops.elastic_anim.bake()
    curves, bpy_io = fcurves_of(obj, ext)
    z_soft = bpy_io.fcurve_keys(curves[("location", 2)])[:, 1].min()
    obj.elastic_anim.kappa = 1.0e6
    bpy.ops.elastic_anim.bake()
    curves, _ = fcurves_of(obj, ext)
    z_hard = bpy_io.fcurve_keys(curves[("location", 2)])[:, 1].min()
    assert z_hard > z_soft + 0.05


def _open_icosphere():
    obj = add_icosphere(location=(0.0, 0.0, 2.0))
    import bmesh
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bm.faces.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.faces[0], bm.faces[5]], context='FACES_ONLY')
    bm.to_mesh(obj.data)
    bm.free()
    return obj


def test_open_mesh_is_refused_and_object_unchanged(ext, scene):
    obj = _open_icosphere()
    obj.elastic_anim.physics_proxy = 'MESH'     # Auto would bake it on a voxel proxy
    before = _snapshot(obj)
    with pytest.raises(RuntimeError, match="(?i)open|boundary"):
        bpy.ops.elastic_anim.bake()
    assert _snapshot(obj) == before and obj.animation_data is None
    assert not obj.elastic_anim.bake.baked and len(bpy.data.actions) == 0


def test_failed_rebake_keeps_previous_bake(ext, scene):
    obj = add_icosphere(location=(0.0, 0.0, 2.0))
    bpy.ops.elastic_anim.bake()
    before = _snapshot(obj)
    obj.elastic_anim.use_scene_range = False
    obj.elastic_anim.frame_start, obj.elastic_anim.frame_end = 10, 5
    with pytest.raises(RuntimeError, match="empty"):
        bpy.ops.elastic_anim.bake()
    assert _snapshot(obj) == before and obj.elastic_anim.bake.baked


def test_custom_frame_range(ext, scene):
    obj = add_icosphere(location=(0.0, 0.0, 2.0))
    s = obj.elastic_anim
    s.use_scene_range = False
    s.frame_start, s.frame_end = 10, 30
    bpy.ops.elastic_anim.bake()
    curves, bpy_io = fcurves_of(obj, ext)
    assert np.array_equal(bpy_io.fcurve_keys(curves[("location", 0)])[:, 0], np.arange(10, 31))


def test_tilted_plane_collider(ext, scene):
    bpy.ops.mesh.primitive_plane_add(size=20, location=(0.0, 0.0, -0.5),
                                     rotation=(0.0, math.radians(15), 0.0))
    floor = bpy.context.active_object
    obj = add_icosphere(location=(0.0, 0.0, 2.0))
    obj.elastic_anim.deform = False
    obj.elastic_anim.collider = floor
    normal = np.array(floor.matrix_world.to_3x3() @ __import__("mathutils").Vector((0, 0, 1)))
    point = np.array(floor.matrix_world.translation)
    frames, com, *_ = expected_motion(obj, scene, plane=(point, normal))
    bpy.ops.elastic_anim.bake()
    baked = baked_world_vertices(obj, scene, frames)
    baked_com = np.array([volume_com(v, triangles(obj)) for v in baked])
    assert np.abs(baked_com - com).max() < TOL
    assert obj.elastic_anim.bake.contacts >= 1
    assert baked_com[-1, 0] > 0.05  # slid/bounced downhill along +x


def test_non_flat_collider_is_a_mesh_collider(ext, scene):
    bpy.ops.mesh.primitive_cube_add(location=(0, 0, -1))
    cube = bpy.context.active_object
    obj = add_icosphere(location=(0.0, 0.0, 2.0))
    obj.elastic_anim.collider = cube
    obj.elastic_anim.deform = False
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert obj.elastic_anim.bake.contacts >= 1


def test_gravity_off_and_named_object(ext, scene):
    obj = add_icosphere(location=(0.0, 0.0, 2.0), name="Ball")
    bpy.ops.mesh.primitive_cube_add(location=(5, 0, 3))  # now the active object
    scene.use_gravity = False
    obj.elastic_anim.initial_velocity = (1.0, 0.0, 0.0)
    assert bpy.ops.elastic_anim.bake(object_name="Ball") == {'FINISHED'}
    curves, bpy_io = fcurves_of(obj, ext)
    z = bpy_io.fcurve_keys(curves[("location", 2)])[:, 1]
    x = bpy_io.fcurve_keys(curves[("location", 0)])[:, 1]
    assert np.allclose(z, 2.0) and np.isclose(x[-1], 47 / 24, atol=1e-5)
    assert bpy.context.active_object.animation_data is None


def test_body_starting_inside_the_floor_is_refused(ext, scene):
    bpy.ops.mesh.primitive_cube_add(location=(0.0, 0.0, 0.0))   # Blender's default cube
    obj = bpy.context.active_object
    with pytest.raises(RuntimeError, match="inside the floor"):
        bpy.ops.elastic_anim.bake()
    assert obj.animation_data is None and len(bpy.data.actions) == 0


def test_bake_survives_save_and_reload(ext, scene, tmp_path):
    obj = add_icosphere(location=(0.0, 0.0, 3.0), name="Ball")
    obj.keyframe_insert("location", frame=1)
    obj.animation_data.action.name = "Artist"
    before = _snapshot(obj)
    bpy.ops.elastic_anim.bake()
    path = str(tmp_path / "baked.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects["Ball"]
    assert obj.elastic_anim.bake.baked and obj.animation_data.action.name == "EA Ball"
    assert "Artist" in bpy.data.actions          # kept although unassigned while baked
    bpy.context.view_layer.objects.active = obj
    bpy.ops.elastic_anim.clear_bake()
    assert _snapshot(obj) == before


def test_panels_draw_every_setting(ext, scene):
    add_icosphere()
    log = []
    for name in ("VIEW3D_PT_elastic_anim", "VIEW3D_PT_elastic_anim_physics",
                 "VIEW3D_PT_elastic_anim_launch"):
        cls = getattr(bpy.types, name)
        assert cls.poll(bpy.context)
        fake = type("P", (), {"layout": RecordingLayout(log)})()
        cls.draw(fake, bpy.context)
    assert {"elastic_anim.bake", "elastic_anim.clear_bake", "mass", "kappa", "damping",
            "air_drag", "accuracy", "collider", "initial_velocity", "initial_angular_velocity",
            "use_scene_range", "frame_start", "frame_end"} <= set(log)


def test_rebake_from_identical_inputs_reuses_the_trajectory(ext, scene, monkeypatch):
    from importlib import import_module
    pipeline = import_module(ext.__name__ + ".operators.pipeline")
    obj = add_icosphere(location=(0.0, 0.0, 2.0))
    obj.elastic_anim.deform = False
    bpy.ops.elastic_anim.bake()
    curves, bpy_io = fcurves_of(obj, ext)
    keys = {k: bpy_io.fcurve_keys(fc).copy() for k, fc in curves.items()}
    calls = []
    real = pipeline.engine_simulate
    monkeypatch.setattr(pipeline, "engine_simulate", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert calls == []                                   # nothing the engine reads changed
    curves, _ = fcurves_of(obj, ext)
    assert all(np.array_equal(bpy_io.fcurve_keys(fc), keys[k]) for k, fc in curves.items())
    obj.elastic_anim.kappa *= 1.5
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert calls == [1]                                  # a changed constant simulates again
    curves, _ = fcurves_of(obj, ext)
    assert not np.array_equal(bpy_io.fcurve_keys(curves[("location", 2)]), keys[("location", 2)])
