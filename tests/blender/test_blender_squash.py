"""The BEM squash baked onto shape keys, through the installed extension.

A Blender icosphere dropped on the floor at Poisson's ratio 0.49: one relative ``EA ####``
key per frame in contact, keyed 1 on its own frame; the evaluated mesh never sinks into the
floor, equals the rigidly moved rest shape out of contact, keeps its volume, is flat on the
floor and bulges sideways; the user's own shape keys and their animation are left alone; the
bake survives save/reload and the FBX, glTF and Alembic exporters.
"""

import json
import math
import os
import re

import bpy
import numpy as np
import pytest
from mathutils import Vector

from blender_helpers import add_icosphere, baked_world_vertices, expected_motion, triangles

NU = 0.49
SIZE = 2.0                  # diameter of the unit icosphere, m
FLOOR_TOL = 1e-4 * SIZE     # no vertex deeper than this
REST_TOL = 1e-6 * SIZE      # out of contact: the rigidly moved rest shape
EA = re.compile(r"^EA \d{4}$")


def drop_ball(subdivisions=4, location=(0.0, 0.0, 2.0), name="Ball", velocity=(0.6, 0.0, 0.0)):
    obj = add_icosphere(location=location, subdivisions=subdivisions, name=name)
    obj.elastic_anim.poisson_ratio = NU
    obj.elastic_anim.initial_velocity = velocity
    return obj


def ea_names(obj):
    key = obj.data.shape_keys
    return [kb.name for kb in key.key_blocks if EA.match(kb.name)] if key is not None else []


def key_fcurves(obj, ext):
    """{data_path: F-curve} of the action on the object's Key."""
    from importlib import import_module
    bpy_io = import_module(ext.__name__ + ".operators.bpy_io")
    key = obj.data.shape_keys
    action = key.animation_data.action
    if not bpy_io.is_slotted():
        return {fc.data_path: fc for fc in action.fcurves}
    bag = action.layers[0].strips[0].channelbag(key.animation_data.action_slot)
    return {fc.data_path: fc for fc in bag.fcurves}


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


def check_squash(obj, scene, point=(0, 0, 0), normal=(0, 0, 1)):
    """Every invariant of the evaluated mesh over the range; returns numbers for the caller."""
    frames, com, rigid, _, _ = expected_motion(obj, scene, plane=(point, normal))
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    baked = baked_world_vertices(obj, scene, frames)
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


# --------------------------------------------------------------------------- exporters

@pytest.fixture
def baked_ball(ext, scene):
    """A baked ball and what it evaluates to: (obj, frames, baked world vertices, names)."""
    for module in ("io_scene_fbx", "io_scene_gltf2"):     # bundled add-ons, off in bpy-from-PyPI
        bpy.ops.preferences.addon_enable(module=module)
    obj = drop_ball()
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    frames = np.arange(1, 49)
    baked = baked_world_vertices(obj, scene, frames)
    bpy.ops.object.select_all(action='DESELECT')
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    return obj, frames, baked, ea_names(obj)


def key_offsets(obj, names):
    """(k, n, 3) offsets of the named keys from the reference key (mesh space)."""
    key = obj.data.shape_keys
    n = len(obj.data.vertices)
    base = np.empty(3 * n, dtype=np.float32)
    key.reference_key.data.foreach_get("co", base)
    out = []
    for name in names:
        co = np.empty(3 * n, dtype=np.float32)
        key.key_blocks[name].data.foreach_get("co", co)
        out.append((co - base).reshape(n, 3))
    return np.array(out, dtype=np.float64)


def weight_grid(curves, names, frames):
    return np.array([[curves[f'key_blocks["{n}"].value'].evaluate(int(f)) for f in frames]
                     for n in names])


def expected_grid(names, frames):
    return np.array([[1.0 if int(n[3:]) == f else 0.0 for f in frames] for n in names])


def new_objects(before):
    return [o for o in bpy.data.objects if o.name not in before]


def test_fbx_export_keeps_shape_keys_and_their_animation(baked_ball, ext, tmp_path):
    obj, frames, _, names = baked_ball
    path = str(tmp_path / "ball.fbx")
    assert bpy.ops.export_scene.fbx(filepath=path, use_selection=True, object_types={'MESH'},
                                    use_mesh_modifiers=False, bake_anim=True) == {'FINISHED'}
    assert os.path.getsize(path) > 10000
    with open(path, "rb") as fh:
        data = fh.read()
    assert all(n.encode() in data for n in names)       # one blend shape channel per key
    offsets = key_offsets(obj, names)
    before = {o.name for o in bpy.data.objects}
    assert bpy.ops.import_scene.fbx(filepath=path) == {'FINISHED'}
    (imported,) = [o for o in new_objects(before) if o.type == 'MESH']
    assert len(imported.data.vertices) == len(obj.data.vertices)
    key = imported.data.shape_keys
    assert [kb.name for kb in key.key_blocks][1:] == names
    assert np.abs(key_offsets(imported, names) - offsets).max() < 1e-5
    assert np.abs(offsets).max() > 5e-3
    assert np.array_equal(weight_grid(key_fcurves(imported, ext), names, frames),
                          expected_grid(names, frames))


def _accessor(gltf, folder, index):
    acc = gltf["accessors"][index]
    view = gltf["bufferViews"][acc["bufferView"]]
    with open(os.path.join(folder, gltf["buffers"][view["buffer"]]["uri"]), "rb") as fh:
        fh.seek(view.get("byteOffset", 0) + acc.get("byteOffset", 0))
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
        assert acc["componentType"] == 5126                  # float32
        return np.frombuffer(fh.read(4 * width * acc["count"]), dtype="<f4").reshape(
            acc["count"], width)


def test_gltf_export_has_morph_targets_and_weights(baked_ball, tmp_path):
    obj, frames, _, names = baked_ball
    path = str(tmp_path / "ball.gltf")
    assert bpy.ops.export_scene.gltf(
        filepath=path, export_format='GLTF_SEPARATE', use_selection=True, export_morph=True,
        export_morph_animation=True, export_animations=True) == {'FINISHED'}
    with open(path) as fh:
        gltf = json.load(fh)
    (mesh,) = gltf["meshes"]
    assert mesh["extras"]["targetNames"] == names
    (prim,) = mesh["primitives"]
    assert len(prim["targets"]) == len(names)
    # the morph targets carry the squash (glTF is y-up: compare lengths)
    offsets = key_offsets(obj, names)
    for target, off in zip(prim["targets"], offsets):
        moved = np.linalg.norm(_accessor(gltf, str(tmp_path), target["POSITION"]), axis=1)
        assert abs(moved.max() - np.linalg.norm(off, axis=1).max()) < 1e-6
    channels = [(anim, ch) for anim in gltf["animations"] for ch in anim["channels"]
                if ch["target"]["path"] == "weights"]
    assert len(channels) == 1
    anim, ch = channels[0]
    sampler = anim["samplers"][ch["sampler"]]
    times = _accessor(gltf, str(tmp_path), sampler["input"])[:, 0]
    weights = _accessor(gltf, str(tmp_path), sampler["output"]).reshape(len(times), -1)
    assert weights.shape[1] == len(names)
    fps = bpy.context.scene.render.fps
    sampled_frames = np.rint(times * fps).astype(int)        # glTF time = frame / fps
    assert set(int(n[3:]) for n in names) <= set(sampled_frames)
    expected = expected_grid(names, sampled_frames).T
    assert np.abs(weights - expected).max() < 1e-6


def test_alembic_export_is_squashed(baked_ball, scene, tmp_path):
    obj, frames, baked, names = baked_ball
    path = str(tmp_path / "ball.abc")
    assert bpy.ops.wm.alembic_export(filepath=path, start=int(frames[0]), end=int(frames[-1]),
                                     selected=True, as_background_job=False) == {'FINISHED'}
    before = {o.name for o in bpy.data.objects}
    assert bpy.ops.wm.alembic_import(filepath=path, as_background_job=False) == {'FINISHED'}
    (imported,) = [o for o in new_objects(before) if o.type == 'MESH']
    obj.hide_viewport = True
    read = baked_world_vertices(imported, scene, frames)
    assert read.shape == baked.shape
    assert np.abs(read - baked).max() < 1e-5               # every frame, squash included
    contact = [int(n[3:]) - 1 for n in names]
    residual = [rigid_residual(read[0], read[i]) for i in contact]
    deep = contact[int(np.argmax(residual))]
    z = read[deep][:, 2]
    assert abs(z.min()) < FLOOR_TOL and (np.abs(z) < FLOOR_TOL).sum() >= 6
    assert max(residual) > 5e-3                           # squashed, not the rest shape moved
    assert max(rigid_residual(read[0], read[i]) for i in range(len(frames))
               if i not in contact) < 1e-5


def rigid_residual(rest, moved):
    """Largest distance of ``moved`` from the best rigid motion of ``rest`` (Kabsch)."""
    a, b = rest - rest.mean(0), moved - moved.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return float(np.linalg.norm(a @ rot.T - b, axis=1).max())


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
