"""Meshes that are not closed solids bake on a watertight voxel proxy (Physics Body: Auto),
through the installed extension.

Suzanne (open: eyes and head holes), an icosphere with a hole, two loose icospheres and an
icosphere with one flipped face bake with the squash: the user's mesh keeps its topology, UVs,
vertex groups and own shape keys; no vertex ever ends below the floor by more than 1e-4 of the
size; the proxy is closed, one part, and its convex hull holds the mesh; no temporary datablock is left.
Physics Body Mesh refuses the open mesh as before, with its count of boundary edges; a flat
sheet is refused in every mode with why and what to do.
"""

import importlib

import numpy as np
import pytest

import bpy

import bmesh

from blender_helpers import EXT_MODULE, add_icosphere, baked_world_vertices, local_vertices
from squash_helpers import ea_names

FLOOR_FRACTION = 1e-4      # no vertex below the floor by more than this fraction of the size


def _hole(obj, faces):
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bm.faces.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.faces[i] for i in faces], context='FACES_ONLY')
    bm.to_mesh(obj.data)
    bm.free()
    return obj


def suzanne():
    bpy.ops.mesh.primitive_monkey_add(location=(0.0, 0.0, 2.0))
    return bpy.context.active_object


def holed():
    return _hole(add_icosphere(location=(0.0, 0.0, 2.0), subdivisions=3, name="Holed"), [0, 1, 2])


def two_parts():
    """Two icospheres 0.5 apart in one mesh (loose parts the voxels do not fuse)."""
    obj = add_icosphere(location=(0.0, 0.0, 2.0), radius=0.5, subdivisions=3, name="Pair")
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    copy = bmesh.ops.duplicate(bm, geom=bm.verts[:] + bm.edges[:] + bm.faces[:])
    bmesh.ops.translate(bm, vec=(1.5, 0.0, 0.0), verts=[g for g in copy["geom"]
                                                          if isinstance(g, bmesh.types.BMVert)])
    bm.to_mesh(obj.data)
    bm.free()
    return obj


def flipped():
    obj = add_icosphere(location=(0.0, 0.0, 2.0), subdivisions=3, name="Flipped")
    obj.data.polygons[5].flip()
    return obj


CASES = {"suzanne": suzanne, "holed": holed, "two_parts": two_parts, "flipped": flipped}


def _decorate(obj):
    """A UV map, a vertex group and a shape key of the user's own (mesh-space offsets)."""
    mesh = obj.data
    if not mesh.uv_layers:
        mesh.uv_layers.new(name="UVMap")
    uv = mesh.uv_layers[0]
    co = np.arange(2 * len(mesh.loops), dtype=np.float32) / len(mesh.loops)
    uv.data.foreach_set("uv", co)
    group = obj.vertex_groups.new(name="Top")
    group.add([i for i, v in enumerate(mesh.vertices) if v.co.z > 0.0], 0.75, 'REPLACE')
    obj.shape_key_add(name="Basis", from_mix=False)
    mine = obj.shape_key_add(name="Mine", from_mix=False)
    mine.value = 0.0
    shift = local_vertices(obj) * 1.01
    mine.data.foreach_set("co", shift.astype(np.float32).ravel())


def _user_data(obj):
    """Everything of the user's mesh the bake must keep, as comparable values."""
    mesh = obj.data
    loops = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", loops)
    uv = np.empty(2 * len(mesh.loops), dtype=np.float32)
    mesh.uv_layers[0].data.foreach_get("uv", uv)
    key = mesh.shape_keys
    keys = {}
    for kb in key.key_blocks:
        if not kb.name.startswith("EA "):
            kc = np.empty(3 * len(kb.data), dtype=np.float32)
            kb.data.foreach_get("co", kc)
            keys[kb.name] = kc.tobytes()
    groups = [(g.group, round(g.weight, 6)) for v in mesh.vertices for g in v.groups]
    return dict(name=mesh.name, vertices=len(mesh.vertices), edges=len(mesh.edges),
                faces=len(mesh.polygons), loops=loops.tobytes(), uv=uv.tobytes(),
                co=local_vertices(obj).tobytes(), keys=keys, groups=groups,
                vertex_groups=[g.name for g in obj.vertex_groups])


def _datablocks():
    return {kind: sorted(x.name for x in getattr(bpy.data, kind))
            for kind in ("meshes", "objects", "shape_keys", "node_groups")}


def _inputs(obj):
    return importlib.import_module(EXT_MODULE + ".operators.gather.inputs").gather(bpy.context, obj)


@pytest.mark.parametrize("case", sorted(CASES))
def test_mesh_that_is_not_a_closed_solid_bakes_with_squash_on_a_proxy(ext, engine, scene, case):
    obj = CASES[case]()
    s = obj.elastic_anim
    assert s.physics_proxy == 'AUTO'
    s.initial_velocity = (0.6, 0.0, 0.0)
    s.poisson_ratio = 0.45
    _decorate(obj)
    before, blocks = _user_data(obj), _datablocks()
    n = len(obj.data.vertices)

    inputs = _inputs(obj)                # what the engine gets: the proxy, the mesh following
    body = inputs.body
    assert inputs.render_vertices is not None and len(inputs.render_vertices) == n
    engine.mesh.validate_mesh(body.vertices, body.faces, orient="reject")
    labels = engine.physics_proxy.parts(body.faces, len(body.vertices))
    assert len(np.unique(labels)) == 1
    size = float(np.ptp(inputs.render_vertices, axis=0).max())
    # the proxy's convex hull holds the mesh: the mesh can touch a plane only if the proxy does
    assert engine.physics_proxy.hull_excess(body.vertices, inputs.render_vertices).max() <= 1e-4 * size
    assert _datablocks() == blocks

    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    names = ea_names(obj)
    assert len(names) >= 2, names
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    baked = baked_world_vertices(obj, scene, frames)
    assert baked[:, :, 2].min() >= -FLOOR_FRACTION * size, baked[:, :, 2].min()
    squashed = [int(name[3:]) - scene.frame_start for name in names]
    rest = baked[0] - baked[0].mean(axis=0)
    shape = baked[squashed] - baked[squashed].mean(axis=1, keepdims=True)
    assert np.abs(np.linalg.norm(shape, axis=2) - np.linalg.norm(rest, axis=1)).max() > 1e-3 * size
    after = _user_data(obj)
    assert after == before
    now = _datablocks()
    assert now["meshes"] == blocks["meshes"] and now["shape_keys"] == blocks["shape_keys"]
    assert not [x for kind in now.values() for x in kind if "proxy" in x.lower()]


def test_closed_mesh_is_its_own_body_and_voxel_mode_always_proxies(ext, scene):
    obj = add_icosphere(subdivisions=3, name="Ball")
    inputs = _inputs(obj)
    assert inputs.render_vertices is None and len(inputs.body.vertices) == len(obj.data.vertices)
    obj.elastic_anim.physics_proxy = 'VOXEL'
    inputs = _inputs(obj)
    assert inputs.render_vertices is not None and len(inputs.body.vertices) != len(obj.data.vertices)
    volume = 4.0 / 3.0 * np.pi          # the proxy of a unit sphere has about its volume
    assert inputs.body.volume == pytest.approx(volume, rel=0.05)


def test_mesh_mode_refuses_the_open_mesh_with_its_boundary_edges(ext, scene):
    obj = suzanne()
    obj.elastic_anim.physics_proxy = 'MESH'
    before = _user_data_plain(obj)
    with pytest.raises(RuntimeError, match=r"the mesh is open: 42 boundary edges.*Physics Body"):
        bpy.ops.elastic_anim.bake()
    assert _user_data_plain(obj) == before and obj.animation_data is None
    assert not obj.elastic_anim.bake.baked


@pytest.mark.parametrize("mode", ["AUTO", "VOXEL"])
def test_flat_sheet_is_refused_with_why_and_what_to_do(ext, scene, mode):
    bpy.ops.mesh.primitive_grid_add(location=(0.0, 0.0, 2.0))
    obj = bpy.context.active_object
    obj.elastic_anim.physics_proxy = mode
    blocks = _datablocks()
    with pytest.raises(RuntimeError, match=r"is flat.*(zero volume).*Solidify"):
        bpy.ops.elastic_anim.bake()
    assert _datablocks() == blocks and not obj.elastic_anim.bake.baked


def _user_data_plain(obj):
    return local_vertices(obj).tobytes(), len(obj.data.polygons), obj.data.shape_keys is None
