"""Shared by the robustness tests: a full snapshot of the scene and small scene builders.

"Unchanged" is checked with ``scene_state()``: every object (transform, parent, animation,
modifiers, constraints, drivers, custom properties, Elastic settings), every mesh (vertices,
shape keys), every action (all keyframe arrays) and the counts of the data blocks.
"""

import importlib

import numpy as np

import bpy

import bmesh  # noqa: E402  (after bpy)

from blender_helpers import EXT_MODULE, add_icosphere

NAN = float("nan")


def mod(name):
    return importlib.import_module(f"{EXT_MODULE}.{name}")


# --------------------------------------------------------------------------- scene state

def _floats(values):
    return tuple(repr(float(v)) for v in values)          # repr: NaN compares equal


def _matrix(m):
    return tuple(_floats(row) for row in m)


def _rna(group, depth=0):
    """Every RNA value of a PropertyGroup, recursively (independent of the extension)."""
    out = {}
    for prop in group.bl_rna.properties:
        ident = prop.identifier
        if ident == "rna_type":
            continue
        value = getattr(group, ident)
        if prop.type == 'POINTER':
            if isinstance(value, bpy.types.PropertyGroup):
                out[ident] = _rna(value, depth + 1)
            else:
                out[ident] = value.name if value is not None else None
        elif prop.type == 'COLLECTION':
            out[ident] = [_rna(v, depth + 1) for v in value]
        elif prop.type == 'FLOAT':
            out[ident] = _floats(value) if prop.array_length else repr(float(value))
        elif prop.type in ('INT', 'BOOLEAN') and prop.array_length:
            out[ident] = tuple(value)
        else:
            out[ident] = value if not isinstance(value, set) else sorted(value)
    out["__idprops__"] = sorted((k, repr(group[k])) for k in group.keys()
                                if k not in group.bl_rna.properties)
    return out


def _fcurve(fc):
    n = len(fc.keyframe_points)
    arrays = {}
    for attr, width in (("co", 2), ("handle_left", 2), ("handle_right", 2)):
        a = np.empty(n * width, dtype=np.float32)
        fc.keyframe_points.foreach_get(attr, a)
        arrays[attr] = a.tobytes()
    interp = np.empty(n, dtype=np.int32)
    fc.keyframe_points.foreach_get("interpolation", interp)
    arrays["interpolation"] = interp.tobytes()
    return (fc.data_path, fc.array_index, fc.mute, tuple(sorted(arrays.items())),
            tuple((m.type, m.mute) for m in fc.modifiers))


def action_curves(action):
    if "slots" in bpy.types.Action.bl_rna.properties:
        out = []
        for layer in action.layers:
            for strip in layer.strips:
                for bag in strip.channelbags:
                    out.extend((bag.slot.identifier,) + _fcurve(fc) for fc in bag.fcurves)
        return sorted(out, key=repr)
    return sorted((_fcurve(fc) for fc in action.fcurves), key=repr)


def _anim(idb):
    ad = idb.animation_data
    if ad is None:
        return None
    slot = getattr(ad, "action_slot", None)
    drivers = []
    for fc in ad.drivers:
        drv = fc.driver
        drivers.append((fc.data_path, fc.array_index, drv.type, drv.expression,
                        tuple((v.name, v.type, tuple((t.id.name if t.id else None, t.data_path)
                                                     for t in v.targets))
                              for v in drv.variables)))
    return (ad.action.name if ad.action else None, slot.identifier if slot else None,
            tuple(drivers), len(ad.nla_tracks))


def _mesh(mesh):
    co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    out = {"co": co.tobytes(), "edges": len(mesh.edges), "faces": len(mesh.polygons)}
    key = mesh.shape_keys
    if key is not None:
        blocks = []
        for kb in key.key_blocks:
            kc = np.empty(3 * len(kb.data), dtype=np.float32)
            kb.data.foreach_get("co", kc)
            blocks.append((kb.name, repr(kb.value), kb.mute, kb.relative_key.name,
                           repr(kb.slider_min), repr(kb.slider_max), kb.vertex_group,
                           kb.interpolation, kc.tobytes()))
        out["key"] = (key.name, key.use_relative, tuple(blocks), _anim(key))
    return out


def scene_state():
    bpy.context.view_layer.update()           # evaluation is not a change
    objects = {}
    for o in bpy.data.objects:
        objects[o.name] = dict(
            type=o.type, data=o.data.name if o.data else None,
            parent=o.parent.name if o.parent else None, parent_type=o.parent_type,
            matrix_world=_matrix(o.matrix_world), matrix_basis=_matrix(o.matrix_basis),
            matrix_parent_inverse=_matrix(o.matrix_parent_inverse),
            rotation_mode=o.rotation_mode, location=_floats(o.location),
            quat=_floats(o.rotation_quaternion), euler=_floats(o.rotation_euler),
            axis_angle=_floats(o.rotation_axis_angle), scale=_floats(o.scale),
            anim=_anim(o), collections=sorted(c.name for c in o.users_collection),
            modifiers=[(m.name, m.type, m.show_viewport, m.show_render,
                        getattr(m, "levels", None)) for m in o.modifiers],
            constraints=[(c.name, c.type, repr(c.influence), c.mute) for c in o.constraints],
            props=sorted((k, repr(o[k])) for k in o.keys() if k != "elastic_anim"),
            active_shape_key_index=o.active_shape_key_index,
            elastic=_rna(o.elastic_anim) if o.library is None else None)
    counts = {kind: len(getattr(bpy.data, kind)) for kind in (
        "objects", "meshes", "actions", "collections", "curves", "shape_keys", "libraries")}
    return dict(
        counts=counts, objects=objects,
        meshes={m.name: _mesh(m) for m in bpy.data.meshes},
        actions={a.name: (a.use_fake_user, action_curves(a)) for a in bpy.data.actions},
        collections={c.name: sorted(o.name for o in c.objects) for c in bpy.data.collections},
        frame=bpy.context.scene.frame_current)


def assert_same(before, after, path="scene"):
    if isinstance(before, dict) and isinstance(after, dict):
        assert set(before) == set(after), f"{path}: keys {set(before) ^ set(after)}"
        for k in before:
            assert_same(before[k], after[k], f"{path}.{k}")
    else:
        assert before == after, f"{path} changed: {str(before)[:300]} -> {str(after)[:300]}"


# --------------------------------------------------------------------------- helpers

def select_only(*objs, active=None):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    for o in objs:
        o.select_set(True)
    bpy.context.view_layer.objects.active = active if active is not None else (
        objs[0] if objs else None)


def baked_keys(obj):
    return action_curves(obj.animation_data.action)


def ball(name, location, deform=False, enabled=True, **settings):
    obj = add_icosphere(location=location, subdivisions=2, name=name)
    obj.elastic_anim.deform = deform
    obj.elastic_anim.enabled = enabled
    for k, v in settings.items():
        setattr(obj.elastic_anim, k, v)
    return obj


def open_icosphere(name="Open"):
    obj = add_icosphere(location=(0.0, 0.0, 2.0), name=name)
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bm.faces.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.faces[0], bm.faces[40]], context='FACES_ONLY')
    bm.to_mesh(obj.data)
    bm.free()
    return obj


def boundary_edges(obj):
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    out = sorted(e.index for e in bm.edges if len(e.link_faces) == 1)
    bm.free()
    return out


def two_tetrahedra(name="Bowtie"):
    """Two closed tetrahedra sharing one edge: no boundary, one non-manifold edge."""
    verts = [(0, 0, 2), (1, 0, 2), (0.5, 1, 2), (0.5, 0.4, 3), (0.5, -1, 2), (0.5, -0.4, 1)]
    faces = [(0, 2, 1), (0, 1, 3), (1, 2, 3), (2, 0, 3),
             (0, 1, 4), (0, 5, 1), (1, 5, 4), (4, 5, 0)]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    select_only(obj)
    return obj


def progress_lines(out):
    return [ln for ln in out.splitlines() if ln.startswith("elastic_anim: bake ")]
