"""The BEM squash baked onto shape keys, through the installed extension.

A Blender icosphere dropped on the floor at Poisson's ratio 0.49: one relative ``EA ####``
key per frame in contact, keyed 1 on its own frame; the evaluated mesh never sinks into the
floor, equals the rigidly moved rest shape out of contact, keeps its volume, is flat on the
floor and bulges sideways; the user's own shape keys and their animation are left alone; the
bake survives save/reload (the exporters: test_blender_squash_export.py).
"""

import math
import shutil
from importlib import import_module

import numpy as np
import pytest

import bpy

from mathutils import Vector

from blender_helpers import baked_world_vertices, expected_motion, local_vertices, triangles
from squash_helpers import EA, FLOOR_TOL, REST_TOL, drop_ball, ea_names, key_fcurves, key_offsets


def volume(verts, tris):
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    return np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0


def heights(verts, point, normal):
    return (verts - np.asarray(point)) @ np.asarray(normal)


def tilted_floor():
    bpy.ops.mesh.primitive_plane_add(size=20, location=(0.0, 0.0, -0.5),
                                     rotation=(0.0, math.radians(15), 0.0))
    floor = bpy.context.active_object
    normal = np.array(floor.matrix_world.to_3x3() @ Vector((0, 0, 1)))
    return floor, np.array(floor.matrix_world.translation), normal / np.linalg.norm(normal)


def rigid_world_vertices(obj, scene, frames) -> np.ndarray:
    """(k, n, 3) the rest mesh moved by the object's own (keyframed) world matrix per frame."""
    local = local_vertices(obj)
    out = []
    for f in frames:
        scene.frame_set(int(f))
        m = np.array(obj.matrix_world, dtype=np.float64)
        out.append(local @ m[:3, :3].T + m[:3, 3])
    scene.frame_set(int(frames[0]))
    return np.array(out)


def check_squash(obj, scene, point=(0, 0, 0), normal=(0, 0, 1)):
    """Every invariant of the evaluated mesh over the range; returns numbers for the caller."""
    frames, com, independent, _, _ = expected_motion(obj, scene, plane=(point, normal))
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    baked = baked_world_vertices(obj, scene, frames)
    # the bake's rigid motion is the independent run's, to the integration error of two runs
    # from float32-rounded inputs (a body sliding on a slope: ~1e-5 m at the default tolerance)
    rigid = rigid_world_vertices(obj, scene, frames)
    assert np.abs(rigid - independent).max() < FLOOR_TOL
    tris = triangles(obj)
    rest_volume = volume(rigid[0], tris)
    rigid_h = np.array([heights(v, point, normal) for v in rigid])
    baked_h = np.array([heights(v, point, normal) for v in baked])
    # one key per frame the rigid rest shape touches the floor, named by its frame (frames
    # touching by less than 1 um may go either way: another float rounding of the same pose)
    depth = -rigid_h.min(axis=1)
    names = ea_names(obj)
    touching = np.isin(frames, [int(n[3:]) for n in names])
    assert names == [f"EA {f:04d}" for f in frames[touching]]
    assert np.all(touching[depth > 1e-6]) and not np.any(touching[depth < -1e-6])
    assert touching.sum() >= 2
    # nothing sinks into the floor, at any frame
    assert baked_h.min() > -FLOOR_TOL, baked_h.min()
    # out of contact: the rest shape, rigidly moved
    free = ~touching
    assert np.abs(baked[free] - rigid[free]).max() < REST_TOL
    # in contact: visibly squashed, volume kept at nu = 0.49
    moved = np.abs(baked[touching] - rigid[touching]).max(axis=(1, 2))
    assert moved.min() > 1e-4 and moved.max() > 5e-3, moved
    ratios = np.array([volume(v, tris) / rest_volume - 1.0 for v in baked[touching]])
    assert np.abs(ratios).max() < 0.01, ratios
    # deepest frame: a flat ring of vertices on the floor, a sideways bulge
    deep = int(np.argmin(rigid_h.min(axis=1)))
    assert touching[deep] and rigid_h[deep].min() < -0.02
    on_floor = np.abs(baked_h[deep]) < FLOOR_TOL
    assert on_floor.sum() >= 6, on_floor.sum()
    ring = baked[deep][on_floor]
    centred = ring - ring.mean(axis=0)
    tangent = np.cross(normal, [0.0, 1.0, 0.0] if abs(normal[1]) < 0.9 else [1.0, 0.0, 0.0])
    tangent /= np.linalg.norm(tangent)
    angles = np.arctan2(centred @ np.cross(normal, tangent), centred @ tangent)
    angles = np.sort(angles)
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * math.pi]))
    assert gaps.max() < math.pi * 0.75                  # all around the patch centre
    # below the rigid floor line the body was cut; above it it bulges past the rest diameter
    rest_width = np.ptp(rigid[deep] @ tangent)
    width = np.ptp(baked[deep] @ tangent)
    assert width - rest_width > 2e-3, (width, rest_width)
    return frames, touching, baked


def test_keys_per_contact_frame_and_their_animation(ext, scene):
    obj = drop_ball()
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    key = obj.data.shape_keys
    names = ea_names(obj)
    assert len(names) >= 2 and key.key_blocks[0].name == "Basis"
    assert key.use_relative and obj.elastic_anim.bake.basis_created
    assert obj.elastic_anim.bake.squash_frames == len(names)
    frames = [int(n[3:]) for n in names]
    basis = np.empty(3 * len(obj.data.vertices), dtype=np.float32)
    key.reference_key.data.foreach_get("co", basis)
    for name in names:
        kb = key.key_blocks[name]
        assert kb.relative_key == key.reference_key
        assert (kb.slider_min, kb.slider_max) == (0.0, 1.0)
        co = np.empty_like(basis)
        kb.data.foreach_get("co", co)
        assert np.abs(co - basis).max() > 1e-4            # a real offset from the basis
    assert key.animation_data.action.name == "EA Ball Squash"
    curves = key_fcurves(obj, ext)
    assert set(curves) == {f'key_blocks["{n}"].value' for n in names}
    # weight 1 on its own frame, 0 on every other frame of the range
    grid = np.array([[curves[f'key_blocks["{n}"].value'].evaluate(f) for f in range(1, 49)]
                     for n in names])
    expected = np.zeros_like(grid)
    for i, f in enumerate(frames):
        expected[i, f - 1] = 1.0
    assert np.array_equal(grid, expected)
    # the values Blender evaluates agree
    scene.frame_set(frames[0])
    assert key.key_blocks[names[0]].value == 1.0
    assert all(key.key_blocks[n].value == 0.0 for n in names[1:])
    # rebake: same keys, no growth; clear: the Basis we made goes too
    count = len(key.key_blocks)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert len(obj.data.shape_keys.key_blocks) == count and ea_names(obj) == names
    assert len([a for a in bpy.data.actions if a.name.endswith("Squash")]) == 1
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert obj.data.shape_keys is None
    assert not any(a.name.endswith("Squash") for a in bpy.data.actions)


def test_squash_invariants_on_the_floor(ext, scene):
    check_squash(drop_ball(), scene)


def test_squash_on_a_tilted_plane(ext, scene):
    floor, point, normal = tilted_floor()
    obj = drop_ball(velocity=(0.0, 0.0, 0.0))
    obj.elastic_anim.collider = floor
    check_squash(obj, scene, point, normal)


def test_deform_off_writes_no_keys(ext, scene):
    obj = drop_ball(subdivisions=3)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert ea_names(obj)
    obj.elastic_anim.deform = False
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert obj.data.shape_keys is None
    assert [a.name for a in bpy.data.actions] == ["EA Ball"]


def _user_keys_snapshot(obj, ext):
    """Bytes of everything of the user's shape keys: data, settings, animation."""
    key = obj.data.shape_keys
    snap = {}
    for kb in key.key_blocks:
        if EA.match(kb.name):
            continue
        co = np.empty(3 * len(kb.data), dtype=np.float32)
        kb.data.foreach_get("co", co)
        snap[kb.name] = (co.tobytes(), kb.value, kb.slider_min, kb.slider_max, kb.mute,
                         kb.relative_key.name, kb.vertex_group, kb.interpolation)
    snap["order"] = tuple(kb.name for kb in key.key_blocks if not EA.match(kb.name))
    action = key.animation_data.action
    snap["action"] = action.name
    for path, fc in sorted(key_fcurves(obj, ext).items()):
        if EA.match(path[12:-8]):
            continue
        kp = fc.keyframe_points
        arr = np.empty(2 * len(kp), dtype=np.float32)
        parts = []
        for prop in ("co", "handle_left", "handle_right"):
            kp.foreach_get(prop, arr)
            parts.append(arr.tobytes())
        snap[path] = (tuple(parts), tuple(k.interpolation for k in kp), fc.extrapolation,
                      fc.group.name if fc.group else "")
    return snap


def _smile_values(key, scene, frames):
    out = []
    for f in frames:
        scene.frame_set(f)
        out.append((key.key_blocks["Smile"].value, key.key_blocks["Frown"].value))
    scene.frame_set(1)
    return out


def test_user_shape_keys_untouched(ext, scene):
    obj = drop_ball(subdivisions=3)
    obj.keyframe_insert("location", frame=1)   # 5.0 then keys Smile into this action too
    obj.shape_key_add(name="Basis", from_mix=False)
    smile = obj.shape_key_add(name="Smile", from_mix=False)
    co = np.empty(3 * len(smile.data), dtype=np.float32)
    smile.data.foreach_get("co", co)
    co = co.reshape(-1, 3)
    co[co[:, 2] > 0.5, 0] *= 1.2                          # the top widens
    smile.data.foreach_set("co", co.ravel())
    smile.slider_max = 2.0
    frown = obj.shape_key_add(name="Frown", from_mix=False)
    frown.value = 0.25                                   # static, not animated
    frown.mute = True
    key = obj.data.shape_keys
    for frame, value in ((1, 0.0), (20, 1.5), (40, 0.3)):
        smile.value = value
        key.keyframe_insert('key_blocks["Smile"].value', frame=frame)
    key.animation_data.action.name = "Faces"
    object_action = obj.animation_data.action.name  # "Faces" too on 5.0 (one action, two slots)
    obj.active_shape_key_index = 1
    frames = list(range(1, 49))
    values = _smile_values(key, scene, frames)          # ends on frame 1
    before = _user_keys_snapshot(obj, ext)
    assert len({v for v, _ in values}) > 10               # Smile really is animated

    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    names = ea_names(obj)
    assert names and not obj.elastic_anim.bake.basis_created
    assert _user_keys_snapshot(obj, ext) == before
    assert obj.data.shape_keys.animation_data.action.name == "Faces"
    assert _smile_values(obj.data.shape_keys, scene, frames) == values   # Smile still plays
    count = len(obj.data.shape_keys.key_blocks)
    assert count == 3 + len(names) and obj.active_shape_key.name == "Smile"

    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert len(obj.data.shape_keys.key_blocks) == count and ea_names(obj) == names
    assert _user_keys_snapshot(obj, ext) == before
    assert _smile_values(obj.data.shape_keys, scene, frames) == values

    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert obj.animation_data.action.name == object_action
    key = obj.data.shape_keys
    assert [kb.name for kb in key.key_blocks] == ["Basis", "Smile", "Frown"]
    assert _user_keys_snapshot(obj, ext) == before
    assert set(key_fcurves(obj, ext)) == {'key_blocks["Smile"].value'}
    assert _smile_values(key, scene, frames) == values
    assert [a.name for a in bpy.data.actions if "Squash" in a.name] == []


def test_user_key_added_after_bake_keeps_basis(ext, scene):
    obj = drop_ball(subdivisions=3)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    obj.shape_key_add(name="Later", from_mix=False)
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert [kb.name for kb in obj.data.shape_keys.key_blocks] == ["Basis", "Later"]


def test_squash_survives_save_and_reload(ext, scene, tmp_path):
    obj = drop_ball(subdivisions=3)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    names = ea_names(obj)
    frames = np.arange(1, 49)
    before = baked_world_vertices(obj, scene, frames)
    curves = {p: [fc.evaluate(f) for f in frames] for p, fc in key_fcurves(obj, ext).items()}
    path = str(tmp_path / "squash.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    obj = bpy.data.objects["Ball"]
    assert ea_names(obj) == names
    assert {p: [fc.evaluate(f) for f in frames]
            for p, fc in key_fcurves(obj, ext).items()} == curves
    after = baked_world_vertices(obj, scene, frames)
    assert np.array_equal(after, before)
    contact = [int(n[3:]) - 1 for n in names]
    assert np.abs(after[contact] - after[0][None] - (before[contact] - before[0][None])).max() == 0
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert obj.data.shape_keys is None


def squash_module(ext):
    from importlib import import_module
    return import_module(ext.__name__ + ".operators.squash.compute")


def test_rebake_is_bit_identical_and_moving_keeps_the_caches(ext, scene):
    sk = squash_module(ext)
    obj = drop_ball(subdivisions=3)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    names = ea_names(obj)
    first = key_offsets(obj, names)
    squash = sk.last_squash()
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert ea_names(obj) == names and np.array_equal(key_offsets(obj, names), first)
    # the same ball somewhere else: same squash, nothing recomputed
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    obj.location.x += 3.7
    obj.location.y -= 2.1
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert sk.last_squash() is squash
    assert ea_names(obj) == names
    assert np.abs(key_offsets(obj, names) - first).max() < 1e-5


def test_bake_in_edit_mode_writes_the_keys(ext, scene):
    obj = drop_ball(subdivisions=3)
    bpy.ops.object.mode_set(mode='EDIT')
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert obj.mode == 'EDIT'
    bpy.ops.object.mode_set(mode='OBJECT')                # the edit mesh did not overwrite them
    names = ea_names(obj)
    assert names and np.abs(key_offsets(obj, names)).max() > 5e-3


def _cold(ext, engine):
    """No squash, compliance, proxy or motion in memory and no cache file: a first bake."""
    import_module(ext.__name__ + ".operators.squash.compute").clear_memory()
    engine.bem.clear_memory_cache()
    import_module(ext.__name__ + ".operators.bake.cache")._LAST_BAKE.clear()
    folder = import_module(ext.__name__ + ".operators.squash.disk_cache").cache_folder()
    shutil.rmtree(folder, ignore_errors=True)


def _same_as_a_bake_without_precompute(ext, engine, obj, monkeypatch):
    """The baked keys of ``obj`` equal, bit for bit, a cold bake whose squash is computed
    after the rigid motion (no precompute started ahead)."""
    names = ea_names(obj)
    first = key_offsets(obj, names)
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    _cold(ext, engine)
    monkeypatch.setattr(import_module(ext.__name__ + ".operators.squash.ahead"), "start",
                        lambda o, i: None)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert squash_module(ext).LAST_TIMINGS["ahead"] is False
    assert ea_names(obj) == names and np.array_equal(key_offsets(obj, names), first)


def test_the_squash_precomputed_during_the_rigid_motion_is_the_same_bit_for_bit(ext, engine, scene,
                                                                              monkeypatch):
    sk = squash_module(ext)
    obj = drop_ball(subdivisions=5)         # 2562 vertices: a decimated proxy
    _cold(ext, engine)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert sk.LAST_TIMINGS["ahead"] is True and sk.LAST_TIMINGS["compliance_nodes"] > 0
    _same_as_a_bake_without_precompute(ext, engine, obj, monkeypatch)


def test_a_failed_rigid_motion_stops_the_squash_precompute(ext, engine, scene, monkeypatch):
    pipeline = import_module(ext.__name__ + ".operators.pipeline")
    ahead = import_module(ext.__name__ + ".operators.squash.ahead")
    errors = import_module(ext.__name__ + ".elastic_anim.errors")
    obj = drop_ball(subdivisions=4)
    _cold(ext, engine)
    started = []
    real_start = ahead.start
    monkeypatch.setattr(ahead, "start", lambda o, i: started.append(real_start(o, i)) or started[-1])

    def failing(inputs, progress):
        raise errors.SimulationError("the rigid motion failed")
    real_simulate = pipeline.simulate
    monkeypatch.setattr(pipeline, "simulate", failing)
    with pytest.raises(RuntimeError, match="the rigid motion failed"):
        bpy.ops.elastic_anim.bake()
    assert started and started[0] is not None and started[0]._stop.is_set()
    assert not obj.elastic_anim.bake.baked and obj.data.shape_keys is None
    # the next bake is whole and equals a bake with no precompute ahead
    monkeypatch.setattr(pipeline, "simulate", real_simulate)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    _same_as_a_bake_without_precompute(ext, engine, obj, monkeypatch)
