"""Squash storage (``Object.elastic_anim.squash_storage``) through the installed extension.

Compact: keys on a hidden cage of ours that moves the mesh through a geometry-nodes modifier
(the binding in point attributes); Frames: a full key per contact frame on the mesh. Every
frame of a Compact bake is within 1e-3 of the body size of the Frames bake (a rolling and a
straight drop); subframes blend neighbouring shapes in both; save/reload keeps it; Clear
removes exactly what it made; rebake replaces; undo goes back; objects baked before the
setting read as Frames; small meshes are written as Frames; the user's own shape keys keep
working under a Compact squash."""

import numpy as np
import pytest

import bpy

from mathutils import Vector

from blender_helpers import add_icosphere, baked_world_vertices, world_vertices_evaluated
from squash_helpers import NU, big_ball, ea_names

SIZE_TOL = 1e-3
FRAMES = np.arange(1, 49)


def size_of(obj):
    co = np.empty(3 * len(obj.data.vertices), dtype=np.float32)
    obj.data.vertices.foreach_get("co", co)
    return float(np.linalg.norm(np.ptp(co.reshape(-1, 3), axis=0)))


ATTRIBUTES = {"ea_cage_a", "ea_cage_b", "ea_cage_c", "ea_cage_w"}


def ours(obj):
    """(cage, our modifiers on obj)."""
    cage = obj.elastic_anim.squash_cage
    return cage, [m for m in obj.modifiers if m.type == 'NODES' and m.name == "EA Squash"]


def inventory():
    return {kind: sorted(i.name for i in getattr(bpy.data, kind))
            for kind in ("objects", "meshes", "actions", "shape_keys", "node_groups")}


def contact_frames(obj):
    cage = obj.elastic_anim.squash_cage
    key = cage.data.shape_keys if cage is not None else obj.data.shape_keys
    return [int(kb.name[3:]) for kb in key.key_blocks if kb.name.startswith("EA ")]


@pytest.mark.parametrize("rolling", [True, False], ids=["rolling", "straight"])
def test_compact_matches_frames_and_blends_subframes(ext, scene, rolling):
    obj = big_ball(rolling)
    assert obj.elastic_anim.squash_storage == 'COMPACT'           # the default of new objects
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    cage, mods = ours(obj)
    assert cage is not None and len(mods) == 1 and obj.modifiers[0] == mods[0]
    assert cage.parent == obj and cage.hide_viewport and cage.hide_render and cage.hide_select
    assert ea_names(obj) == [] and obj.data.shape_keys is None      # no keys on the mesh
    assert ATTRIBUTES <= set(obj.data.attributes.keys())           # the binding
    assert len(obj.data.vertices) >= 4 * len(cage.data.vertices)
    frames = contact_frames(obj)
    assert len(frames) >= 4
    compact = baked_world_vertices(obj, scene, FRAMES)
    # a subframe between two contact frames blends the two cage keys, LINEAR
    pair = next(f for f in frames if f + 1 in frames)
    scene.frame_set(pair, subframe=0.25)
    blocks = cage.data.shape_keys.key_blocks
    assert blocks[f"EA {pair:04d}"].value == pytest.approx(0.75, abs=1e-6)
    assert blocks[f"EA {pair + 1:04d}"].value == pytest.approx(0.25, abs=1e-6)
    compact_sub = world_vertices_evaluated(obj)

    obj.elastic_anim.squash_storage = 'FRAMES'
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    cage, mods = ours(obj)
    assert cage is None and len(mods) == 0 and len(obj.modifiers) == 0
    assert not ATTRIBUTES & set(obj.data.attributes.keys())
    assert [int(n[3:]) for n in ea_names(obj)] == frames
    full = baked_world_vertices(obj, scene, FRAMES)
    moved = np.abs(full - full[:1] - (full[:, :1] - full[:1, :1])).max()
    assert moved > 1e-3                                            # the squash is there
    err = np.linalg.norm(compact - full, axis=2).max() / size_of(obj)
    assert err < SIZE_TOL, err
    scene.frame_set(pair, subframe=0.25)
    key = obj.data.shape_keys.key_blocks
    assert key[f"EA {pair:04d}"].value == pytest.approx(0.75, abs=1e-6)
    assert key[f"EA {pair + 1:04d}"].value == pytest.approx(0.25, abs=1e-6)
    sub_err = np.linalg.norm(world_vertices_evaluated(obj) - compact_sub, axis=1).max()
    assert sub_err / size_of(obj) < SIZE_TOL, sub_err
    scene.frame_set(frames[-1], subframe=0.5)                     # the last one: to the basis
    assert key[f"EA {frames[-1]:04d}"].value == pytest.approx(0.5, abs=1e-6)


def test_compact_save_reload_clear_rebake_undo(ext, scene, tmp_path):
    bpy.ops.mesh.primitive_cube_add(location=(5.0, 0.0, 0.0))
    bystander = bpy.context.active_object
    bystander.modifiers.new("Mine", 'SURFACE_DEFORM')             # not ours: never removed
    before = inventory()
    obj = big_ball(False)
    obj.modifiers.new("User Subsurf", 'SUBSURF').levels = 0
    with_ball = inventory()
    bpy.ops.ed.undo_push(message="before the bake")
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    cage, mods = ours(obj)
    assert cage is not None and [m.name for m in obj.modifiers] == [mods[0].name, "User Subsurf"]
    baked = baked_world_vertices(obj, scene, FRAMES)
    cage_name = cage.name
    # rebake: replaced, not added
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert len([o for o in bpy.data.objects if o.name.startswith("EA ")]) == 1
    assert len(ours(obj)[1]) == 1 and len(bpy.data.node_groups) == 1
    assert np.array_equal(baked_world_vertices(obj, scene, FRAMES), baked)
    # save / reload
    path = str(tmp_path / "compact.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    obj = bpy.data.objects["Big"]
    assert obj.elastic_anim.squash_cage.name == cage_name
    assert obj.elastic_anim.squash_storage == 'COMPACT'
    assert np.abs(baked_world_vertices(obj, scene, FRAMES) - baked).max() < 1e-6
    # clear: everything of ours goes, nothing else
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert inventory() == with_ball
    assert [m.name for m in obj.modifiers] == ["User Subsurf"]
    assert not ATTRIBUTES & set(obj.data.attributes.keys())
    assert [m.name for m in bpy.data.objects["Cube"].modifiers] == ["Mine"]
    assert set(before["objects"]) < set(inventory()["objects"])


def test_undo_takes_the_compact_bake_back(ext, scene):
    obj = big_ball(False)
    bpy.ops.ed.undo_push(message="before the bake")
    state = inventory()
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    bpy.ops.ed.undo_push(message="Bake")
    assert bpy.data.objects["Big"].elastic_anim.squash_cage is not None
    assert bpy.ops.ed.undo() == {'FINISHED'}
    obj = bpy.data.objects["Big"]
    assert obj.elastic_anim.squash_cage is None and len(obj.modifiers) == 0
    assert inventory() == state


def test_old_bakes_read_as_frames_and_small_meshes_stay_frames(ext, scene):
    small = add_icosphere(subdivisions=4, name="Small")            # 642 vertices: no cage pays
    small.elastic_anim.poisson_ratio = NU
    assert small.elastic_anim.squash_storage == 'COMPACT'
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert small.elastic_anim.squash_storage == 'COMPACT'          # stamped, stays
    assert small.elastic_anim.squash_cage is None and len(ea_names(small)) >= 2
    # what a file made before the setting holds: baked, the code missing (read as 0)
    small.elastic_anim.squash_storage_code = 0
    assert small.elastic_anim.squash_storage == 'FRAMES'
    names = ea_names(small)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}             # a rebake keeps Frames
    assert small.elastic_anim.squash_storage_code != 0
    assert small.elastic_anim.squash_storage == 'FRAMES' and ea_names(small) == names
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert small.data.shape_keys is None


def test_user_shape_keys_play_under_compact(ext, scene):
    obj = big_ball(False)
    obj.shape_key_add(name="Basis", from_mix=False)
    smile = obj.shape_key_add(name="Smile", from_mix=False)
    co = np.empty(3 * len(obj.data.vertices), dtype=np.float32)
    smile.data.foreach_get("co", co)
    co[2::3] += 0.05                                            # the whole ball 5 cm up
    smile.data.foreach_set("co", co)
    smile.value = 0.0
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert obj.elastic_anim.squash_cage is not None
    assert [kb.name for kb in obj.data.shape_keys.key_blocks] == ["Basis", "Smile"]
    frame = contact_frames(obj)[0]
    scene.frame_set(frame)
    without = world_vertices_evaluated(obj)
    smile.value = 1.0
    with_smile = world_vertices_evaluated(obj)
    shift = obj.matrix_world.to_3x3() @ Vector((0.0, 0.0, 0.05))
    assert np.abs(with_smile - without - np.array(shift)).max() < 1e-5   # the key adds on top
    smile.value = 0.0
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert [kb.name for kb in obj.data.shape_keys.key_blocks] == ["Basis", "Smile"]
    assert not ATTRIBUTES & set(obj.data.attributes.keys()) and len(obj.modifiers) == 0


def test_attributes_of_the_user_are_never_overwritten(ext, scene):
    obj = big_ball(False)
    mine = obj.data.attributes.new("ea_cage_w", 'FLOAT_VECTOR', 'POINT')
    mine.data.foreach_set("vector", np.full(3 * len(obj.data.vertices), 7.0, dtype=np.float32))
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert obj.elastic_anim.squash_cage is None and len(ea_names(obj)) >= 2   # Frames instead
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    values = np.empty(3 * len(obj.data.vertices), dtype=np.float32)
    obj.data.attributes["ea_cage_w"].data.foreach_get("vector", values)
    assert np.all(values == 7.0)


def test_bad_storage_value_is_refused(ext, scene):
    obj = add_icosphere(name="Any")
    with pytest.raises(TypeError):
        obj.elastic_anim.squash_storage = 'SOMETHING'
    assert obj.elastic_anim.squash_storage == 'COMPACT'


def test_compact_bake_in_edit_mode(ext, scene):
    obj = big_ball(False)
    bpy.ops.object.mode_set(mode='EDIT')
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert obj.mode == 'EDIT'
    bpy.ops.object.mode_set(mode='OBJECT')                # the edit mesh kept our attributes
    assert obj.elastic_anim.squash_cage is not None
    assert ATTRIBUTES <= set(obj.data.attributes.keys())
    weights = np.empty(3 * len(obj.data.vertices), dtype=np.float32)
    obj.data.attributes["ea_cage_w"].data.foreach_get("vector", weights)
    assert np.allclose(weights.reshape(-1, 3).sum(axis=1), 1.0, atol=1e-5)
