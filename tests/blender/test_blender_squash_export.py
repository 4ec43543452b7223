"""The squash survives the FBX, glTF and Alembic exporters (installed extension).

Frames storage: FBX and glTF carry one blend shape / morph target per contact frame and its
weights; Alembic the evaluated (squashed) mesh. Compact storage: Alembic still gets the
squashed mesh; FBX and glTF get no squash (it lives on our hidden cage, not exported with
the selected body) and no stray shape keys.
"""

import json
import os

import numpy as np
import pytest

import bpy

from blender_helpers import baked_world_vertices
from squash_helpers import FLOOR_TOL, big_ball, drop_ball, ea_names, key_fcurves, key_offsets, rigid_residual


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


@pytest.fixture
def compact_ball(ext, scene):
    """A ball baked in Compact storage: (obj, frames, baked world vertices)."""
    for module in ("io_scene_fbx", "io_scene_gltf2"):
        bpy.ops.preferences.addon_enable(module=module)
    obj = big_ball(False)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert obj.elastic_anim.squash_cage is not None
    frames = np.arange(1, 49)
    baked = baked_world_vertices(obj, scene, frames)
    bpy.ops.object.select_all(action='DESELECT')
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    return obj, frames, baked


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


def test_alembic_export_of_compact_is_squashed(compact_ball, scene, tmp_path):
    obj, frames, baked = compact_ball
    path = str(tmp_path / "compact.abc")
    assert bpy.ops.wm.alembic_export(filepath=path, start=int(frames[0]), end=int(frames[-1]),
                                     selected=True, as_background_job=False) == {'FINISHED'}
    before = {o.name for o in bpy.data.objects}
    assert bpy.ops.wm.alembic_import(filepath=path, as_background_job=False) == {'FINISHED'}
    (imported,) = [o for o in new_objects(before) if o.type == 'MESH']   # the body, no cage
    obj.hide_viewport = True
    read = baked_world_vertices(imported, scene, frames)
    assert np.abs(read - baked).max() < 1e-5
    assert max(rigid_residual(read[0], read[i]) for i in range(len(frames))) > 5e-3


def test_fbx_and_gltf_of_compact_carry_no_squash(compact_ball, tmp_path):
    obj, _, _ = compact_ball
    fbx = str(tmp_path / "compact.fbx")
    assert bpy.ops.export_scene.fbx(filepath=fbx, use_selection=True, object_types={'MESH'},
                                    use_mesh_modifiers=False, bake_anim=True) == {'FINISHED'}
    with open(fbx, "rb") as fh:
        data = fh.read()
    assert b"EA 0" not in data and obj.elastic_anim.squash_cage.name.encode() not in data
    gltf = str(tmp_path / "compact.gltf")
    assert bpy.ops.export_scene.gltf(
        filepath=gltf, export_format='GLTF_SEPARATE', use_selection=True, export_morph=True,
        export_animations=True) == {'FINISHED'}
    with open(gltf) as fh:
        meshes = json.load(fh)["meshes"]
    assert len(meshes) == 1 and all("targets" not in p for p in meshes[0]["primitives"])
