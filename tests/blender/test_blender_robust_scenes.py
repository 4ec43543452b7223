"""Multi-object bakes, real scenes (user data survives), marker collections: through the
installed extension.
"""

import os

import numpy as np
import pytest

import bpy

from blender_helpers import add_icosphere, world_vertices_evaluated
from robust_helpers import assert_same, baked_keys, ball, mod, open_icosphere, progress_lines, scene_state, select_only

# --------------------------------------------------------------------------- multi-object

def test_multi_object_bake_each_on_its_own_floor(ext, scene, capfd):
    bpy.ops.mesh.primitive_plane_add(size=4, location=(6.0, 0.0, -1.0))
    floor = bpy.context.active_object
    a = ball("A", (0.0, 0.0, 5.0), deform=True)       # right above B: must not hit it
    b = ball("B", (0.0, 0.0, 2.0), initial_velocity=(1.0, 0.0, 0.0))
    c = ball("C", (6.0, 0.0, 2.0), collider=floor)
    idle = ball("Idle", (-6.0, 0.0, 2.0), enabled=False)
    single = {}
    for obj in (a, b, c):
        assert bpy.ops.elastic_anim.bake(object_name=obj.name) == {'FINISHED'}
        single[obj.name] = baked_keys(obj)
        assert bpy.ops.elastic_anim.clear_bake(object_name=obj.name) == {'FINISHED'}
    capfd.readouterr()
    before = scene_state()
    select_only(b, c, idle, a, active=a)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    out = capfd.readouterr().out
    lines = progress_lines(out)
    percents = [int(ln.split()[-1].rstrip("%")) for ln in lines]
    assert percents == sorted(percents) and percents.count(100) == 1   # one progress
    assert "Baked 3 objects" in out and "'A'" in out and "'C'" in out
    for obj in (a, b, c):
        assert obj.elastic_anim.bake.baked
        assert baked_keys(obj) == single[obj.name]     # its own floor, nobody else's
    assert idle.animation_data is None and not idle.elastic_anim.bake.baked
    assert a.data.shape_keys is not None               # the squash ran for A only
    assert b.data.shape_keys is None
    assert 'UNDO' in bpy.types.ELASTIC_ANIM_OT_bake.bl_options   # one call, one undo step
    # Clear the selection: everything back as it was.
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    after = scene_state()
    assert_same(before, after)


def test_multi_object_bad_input_writes_nothing(ext, scene):
    a = ball("A", (0.0, 0.0, 2.0))
    bad = open_icosphere("Holey")
    bad.location.x = 4.0
    bad.elastic_anim.enabled = True
    bad.elastic_anim.physics_proxy = 'MESH'     # Auto would bake it on a voxel proxy
    select_only(a, bad, active=a)
    before = scene_state()
    with pytest.raises(RuntimeError, match=r"'Holey'.*open"):
        bpy.ops.elastic_anim.bake()
    assert_same(before, scene_state())


def test_multi_object_error_in_compute_writes_nothing(ext, scene):
    """The squash refuses a shared mesh only after A was simulated: still nothing written."""
    a = ball("A", (0.0, 0.0, 2.0))
    b = ball("B", (4.0, 0.0, 2.0), deform=True)
    twin = bpy.data.objects.new("Twin", b.data)           # shares B's mesh
    twin.location = (8.0, 0.0, 2.0)
    scene.collection.objects.link(twin)
    select_only(a, b, active=a)
    before = scene_state()
    with pytest.raises(RuntimeError, match=r"'B'.*shared"):
        bpy.ops.elastic_anim.bake()
    assert_same(before, scene_state())


def test_object_name_bakes_only_that_object(ext, scene):
    a = ball("A", (0.0, 0.0, 2.0))
    b = ball("B", (4.0, 0.0, 2.0))
    select_only(a, b, active=a)
    assert bpy.ops.elastic_anim.bake(object_name="B") == {'FINISHED'}
    assert b.elastic_anim.bake.baked and not a.elastic_anim.bake.baked
    assert bpy.ops.elastic_anim.clear_bake(object_name="A") == {'FINISHED'}   # nothing there
    assert b.elastic_anim.bake.baked
    with pytest.raises(RuntimeError, match="No object named 'Nope'"):
        bpy.ops.elastic_anim.bake(object_name="Nope")


def test_active_marker_stands_for_its_object(ext, scene):
    a = ball("A", (0.0, 0.0, 2.0))
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    first = baked_keys(a)
    marker = bpy.data.objects["A.end.0"]
    select_only(marker)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}         # rebakes A, not the Empty
    assert baked_keys(a) == first


# --------------------------------------------------------------------------- real scenes

def _real_scene():
    parent = bpy.data.objects.new("Rig", None)
    bpy.context.scene.collection.objects.link(parent)
    parent.location = (0.5, -1.0, 0.7)
    parent.rotation_euler = (0.2, 0.4, -0.9)
    parent.scale = (1.2, 1.2, 1.2)
    obj = add_icosphere(location=(0.0, 0.0, 3.0), name="Ball")
    bpy.context.view_layer.update()
    world = obj.matrix_world.copy()
    obj.parent = parent
    obj.matrix_parent_inverse = parent.matrix_world.inverted()
    obj.matrix_world = world
    obj.rotation_mode = 'YXZ'
    obj.rotation_euler = (0.3, -0.5, 1.1)
    obj.scale = (1.0, 0.7, 1.3)
    s = obj.elastic_anim
    s.initial_velocity = (1.0, 0.5, 0.0)
    # The artist's own animation: an action on the object ...
    obj.keyframe_insert("location", frame=1)
    obj.location.x += 1.0
    obj.keyframe_insert("location", frame=30)
    obj.keyframe_insert("rotation_euler", frame=15)
    obj.animation_data.action.name = "Artist"
    # ... a driver on a custom property ...
    obj["wobble"] = 0.0
    fc = obj.driver_add('["wobble"]')
    fc.driver.type = 'SCRIPTED'
    var = fc.driver.variables.new()
    var.name = "z"
    var.targets[0].id = obj
    var.targets[0].data_path = "location.z"
    fc.driver.expression = "z * 2"
    # ... shape keys with their own action ...
    basis = obj.shape_key_add(name="Basis", from_mix=False)
    smile = obj.shape_key_add(name="Smile", from_mix=False)
    co = np.empty(3 * len(smile.data), dtype=np.float32)
    smile.data.foreach_get("co", co)
    smile.data.foreach_set("co", co * 1.05)
    smile.value = 0.25
    smile.keyframe_insert("value", frame=1)
    smile.value = 0.5
    smile.keyframe_insert("value", frame=20)
    # (5.0 puts the Key's keys into the object's action, in a slot of its own.)
    obj.animation_data.action.name = "Artist"
    obj.active_shape_key_index = 1
    assert basis is not None
    # ... modifiers and a constraint.
    bevel = obj.modifiers.new("Bevel", 'BEVEL')
    bevel.width = 0.02
    obj.modifiers.new("Normals", 'WEIGHTED_NORMAL')
    limit = obj.constraints.new('LIMIT_SCALE')       # no limit on: no effect on the motion
    limit.name = "Keep"
    bpy.context.scene.frame_set(1)
    return obj


def _user_data(obj):
    """What the bake must never touch, even while baked."""
    state = scene_state()
    me = state["objects"][obj.name]
    key = state["meshes"][obj.data.name]["key"]
    user_blocks = tuple(b for b in key[2] if not b[0].startswith("EA "))
    return dict(modifiers=me["modifiers"], constraints=me["constraints"],
                drivers=me["anim"][2], props=me["props"], parent=me["parent"],
                scale=me["scale"], blocks=user_blocks,
                artist=[c for c in state["actions"]["Artist"][1]     # the squash may add its
                        if not any(str(x).startswith('key_blocks["EA ') for x in c[:2])],
                co=state["meshes"][obj.data.name]["co"])


def test_real_scene_user_data_survives_bake_rebake_clear(ext, scene, tmp_path):
    obj = _real_scene()
    before = scene_state()
    user = _user_data(obj)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert obj.elastic_anim.bake.squash_frames > 0
    assert_same(user, _user_data(obj))
    keys = baked_keys(obj)

    # Subdivision added after the bake: the rebake still evaluates, from the rest mesh.
    n_rest = len(obj.data.vertices)
    sub = obj.modifiers.new("Subdivision", 'SUBSURF')
    sub.levels = 2
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert baked_keys(obj) == keys
    scene.frame_set(10)
    assert len(world_vertices_evaluated(obj)) > n_rest
    scene.frame_set(1)

    counts = scene_state()["counts"]
    n_blocks = len(obj.data.shape_keys.key_blocks)
    sizes = []
    for i in range(3):
        assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
        assert scene_state()["counts"] == counts
        assert len(obj.data.shape_keys.key_blocks) == n_blocks
        path = str(tmp_path / f"rebake{i}.blend")
        bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
        sizes.append(os.path.getsize(path))
    assert max(sizes) - min(sizes) <= max(2048, 0.005 * sizes[0]), sizes
    assert baked_keys(obj) == keys

    obj.modifiers.remove(obj.modifiers["Subdivision"])
    assert_same(user, _user_data(obj))
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert_same(before, scene_state())


# --------------------------------------------------------------------------- markers

def test_marker_collection_renamed_or_deleted(ext, scene):
    obj = ball("Ball", (0.0, 0.0, 2.0))
    bpy.ops.elastic_anim.bake()
    markers = mod("operators.markers.objects")
    coll = markers.find_collection(obj)
    n_markers = len(coll.objects)
    n_collections = len(bpy.data.collections)
    coll.name = "My Markers"
    bpy.ops.elastic_anim.bake()
    assert len(bpy.data.collections) == n_collections
    assert markers.find_collection(obj).name == "My Markers"
    assert len(bpy.data.collections["My Markers"].objects) == n_markers
    bpy.data.collections.remove(bpy.data.collections["My Markers"])
    n_objects = len(bpy.data.objects)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    coll = markers.find_collection(obj)
    assert len(coll.objects) == n_markers and len(bpy.data.objects) == n_objects
    assert coll in list(scene.collection.children)
    assert all(o.users_collection == (coll,) for o in coll.objects)
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert markers.find_collection(obj) is None
    assert obj.animation_data is None


def test_markers_of_a_deleted_object_are_left_alone(ext, scene):
    gone = ball("Gone", (0.0, 0.0, 2.0))
    bpy.ops.elastic_anim.bake()
    stale = {o.name: tuple(o.location) for o in bpy.data.objects if o.name.startswith("Gone.")}
    assert "Gone.end.0" in stale
    bpy.data.objects.remove(gone)
    other = ball("Other", (5.0, 0.0, 2.0))
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    marker = bpy.data.objects["Other.end.0"]
    marker.location.x += 0.3
    bpy.context.view_layer.update()
    assert bpy.ops.elastic_anim.refit(object_name="Other") == {'FINISHED'}
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert {o.name: tuple(o.location) for o in bpy.data.objects
            if o.name.startswith("Gone.")} == stale
    assert other.animation_data is None


def test_multi_object_bake_is_one_undo_step(ext, scene):
    a = ball("A", (0.0, 0.0, 2.0), deform=True)
    b = ball("B", (4.0, 0.0, 2.0))
    c = ball("C", (8.0, 0.0, 2.0), enabled=False)
    select_only(a, b, active=a)
    bpy.ops.ed.undo_push(message="start")
    c.location.x = 9.0
    bpy.ops.ed.undo_push(message="before the bake")
    before = scene_state()
    # undo=True: the operator pushes its undo step as from a button (scripts do not).
    assert bpy.ops.elastic_anim.bake('EXEC_DEFAULT', True) == {'FINISHED'}
    baked = scene_state()
    assert bpy.data.objects["A"].elastic_anim.bake.baked
    assert bpy.data.objects["B"].elastic_anim.bake.baked
    assert bpy.ops.ed.undo() == {'FINISHED'}           # one step back: neither is baked
    assert_same(before, scene_state())
    assert bpy.ops.ed.redo() == {'FINISHED'}
    assert_same(baked, scene_state())
