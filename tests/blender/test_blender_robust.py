"""Hard to break: multi-object bakes, real scenes, bad input, cancel and Ctrl-C, rollback.

Everything runs through the installed extension (``bl_ext.user_default.elastic_anim``).
"Unchanged" is checked with ``scene_state()``: every object (transform, parent, animation,
modifiers, constraints, drivers, custom properties, Elastic settings), every mesh (vertices,
shape keys), every action (all keyframe arrays) and the counts of the data blocks.
"""

import importlib
import os
import threading

import bpy
import bmesh  # noqa: E402  (after bpy)
import numpy as np
import pytest

from blender_helpers import EXT_MODULE, add_icosphere, world_vertices_evaluated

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


# --------------------------------------------------------------------------- bad input

def _empty():
    obj = bpy.data.objects.new("Nothing", None)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = (0, 0, 2)
    select_only(obj)
    return obj, r"'Nothing' is an Empty, not a mesh.*Convert"


def _curve():
    bpy.ops.curve.primitive_bezier_circle_add(location=(0, 0, 2))
    obj = bpy.context.active_object
    return obj, r"is a Curve, not a mesh: .*Object > Convert > Mesh"


def _empty_mesh():
    obj = bpy.data.objects.new("Hollow", bpy.data.meshes.new("Hollow"))
    bpy.context.scene.collection.objects.link(obj)
    select_only(obj)
    return obj, r"'Hollow' has an empty mesh"


def _open_mesh():
    obj = open_icosphere()
    n = len(boundary_edges(obj))
    assert n >= 6
    return obj, rf"'Open': the mesh is open: {n} boundary edges.*Select Problem Edges"


def _non_manifold():
    return two_tetrahedra(), r"'Bowtie': the mesh is non-manifold: 1 edges.*Select Problem Edges"


def _flat():
    bpy.ops.mesh.primitive_cube_add(location=(0, 0, 2))
    obj = bpy.context.active_object
    obj.name = "Sheet"
    obj.data.transform(__import__("mathutils").Matrix.Diagonal((1.0, 1.0, 0.0, 1.0)))
    return obj, r"'Sheet' is flat: .*mesh.*give it thickness"


def _huge(monkeypatch):
    monkeypatch.setattr(mod("operators.pipeline"), "MAX_VERTICES", 40)
    obj = add_icosphere(name="Big")
    assert len(obj.data.vertices) == 42
    return obj, r"'Big' has 42 vertices, more than the 40 .*lower-resolution"


def _nan_location():
    obj = add_icosphere(name="Lost")
    obj.location.x = NAN
    return obj, r"'Lost' has a location or scale that is not a number"


def _nan_parent():
    obj = add_icosphere(name="Child")
    rig = bpy.data.objects.new("BadRig", None)
    bpy.context.scene.collection.objects.link(rig)
    obj.parent = rig
    rig.rotation_euler.x = NAN
    select_only(obj)
    return obj, r"'Child' has a transform that is not a number"


def _idprop(name, value, message):
    def setup():
        obj = add_icosphere(name="Ball")
        obj.elastic_anim[name] = value      # an ID property: RNA's range is not applied
        assert getattr(obj.elastic_anim, name) == value
        return obj, message
    return setup


def _floor_empty():
    floor = bpy.data.objects.new("FloorEmpty", None)
    bpy.context.scene.collection.objects.link(floor)
    obj = add_icosphere(name="Ball")
    obj.elastic_anim.collider = floor              # poll is UI-only: a script can do this
    return obj, r"Floor 'FloorEmpty' is not a mesh"


def _floor_unlinked():
    bpy.ops.mesh.primitive_plane_add(size=10)
    floor = bpy.context.active_object
    floor.name = "Gone"
    obj = add_icosphere(name="Ball")
    obj.elastic_anim.collider = floor
    for coll in list(floor.users_collection):      # Delete in the viewport, still referenced
        coll.objects.unlink(floor)
    assert floor.name in bpy.data.objects
    return obj, r"Floor 'Gone' of 'Ball' is not in the scene"


def _floor_self():
    obj = add_icosphere(name="Ball")
    obj.elastic_anim.collider = obj
    return obj, r"'Ball' is its own Floor"


def _inverted_range():
    obj = add_icosphere(name="Ball")
    obj.elastic_anim.use_scene_range = False
    obj.elastic_anim.frame_start, obj.elastic_anim.frame_end = 30, 10
    return obj, r"'Ball': frame range 30-10 is empty.*Elastic > Launch"


def _single_frame_scene():
    obj = add_icosphere(name="Ball")
    bpy.context.scene.frame_end = bpy.context.scene.frame_start
    return obj, r"frame range 1-1 is empty.*Output Properties"


BAD = {
    "empty_object": _empty, "curve": _curve, "empty_mesh": _empty_mesh,
    "open_mesh": _open_mesh, "non_manifold": _non_manifold, "flat": _flat, "huge": _huge,
    "nan_location": _nan_location, "nan_parent": _nan_parent,
    "mass": _idprop("mass", -1.0, r"'Ball': Mass must be a number greater than 0, got -1"),
    "mass_zero": _idprop("mass", 0.0, r"'Ball': Mass must be a number greater than 0, got 0"),
    "kappa": _idprop("kappa", -5.0, r"'Ball': Stiffness \(kappa\) must be a number greater"),
    "damping": _idprop("damping", -0.5, r"'Ball': Damping \(R\) must be 0 or more, got -0.5"),
    "floor_empty": _floor_empty, "floor_unlinked": _floor_unlinked, "floor_self": _floor_self,
    "inverted_range": _inverted_range, "single_frame": _single_frame_scene,
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_is_refused_and_scene_unchanged(ext, scene, case, monkeypatch):
    other = ball("Other", (10.0, 0.0, 2.0))        # a baked bystander
    assert bpy.ops.elastic_anim.bake(object_name="Other") == {'FINISHED'}
    setup = BAD[case]
    obj, message = setup(monkeypatch) if case == "huge" else setup()
    if bpy.context.view_layer.objects.active != obj:
        select_only(obj)
    before = scene_state()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.elastic_anim.bake()
    assert_same(before, scene_state())
    with pytest.raises(RuntimeError, match=message):  # by name as well
        bpy.ops.elastic_anim.bake(object_name=obj.name)
    assert_same(before, scene_state())
    assert other.elastic_anim.bake.baked


def test_rna_ranges_clamp_what_the_ui_and_scripts_set(ext, scene):
    obj = add_icosphere()
    s = obj.elastic_anim
    s.mass, s.kappa, s.damping = -1.0, -1.0, -1.0
    assert s.mass > 0 and s.kappa > 0 and s.damping == 0.0


def test_deleted_floor_warns_and_uses_world_floor(ext, scene, capfd):
    bpy.ops.mesh.primitive_plane_add(size=10, location=(0, 0, -0.5))
    floor = bpy.context.active_object
    floor.name = "Stage"
    obj = add_icosphere(name="Ball")
    obj.elastic_anim.deform = False
    obj.elastic_anim.collider = floor
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    bpy.data.objects.remove(floor)                 # Blender clears the pointer
    assert obj.elastic_anim.collider is None
    capfd.readouterr()
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert "the Floor 'Stage' of the last bake no longer exists" in capfd.readouterr().out
    capfd.readouterr()
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}          # said once
    assert "no longer exists" not in capfd.readouterr().out


def test_linked_library_object_is_refused(ext, scene, tmp_path):
    src = add_icosphere(name="LibBall")
    path = str(tmp_path / "library.blend")
    bpy.data.libraries.write(path, {src})
    bpy.data.objects.remove(src)
    with bpy.data.libraries.load(path, link=True) as (data_from, data_to):
        data_to.objects = ["LibBall"]
    linked = data_to.objects[0]
    scene.collection.objects.link(linked)
    assert linked.library is not None
    select_only(linked)
    before = scene_state()
    try:
        with pytest.raises(RuntimeError, match=r"'LibBall' is linked from the library "
                                               r"'library.blend'.*make it local first"):
            bpy.ops.elastic_anim.bake()
        assert_same(before, scene_state())
        with pytest.raises(RuntimeError, match="linked from a library"):
            bpy.ops.elastic_anim.clear_bake()
        assert_same(before, scene_state())
    finally:
        bpy.data.objects.remove(linked)
        for lib in list(bpy.data.libraries):
            bpy.data.libraries.remove(lib)


# --------------------------------------------------------------------------- problem edges

def _selected_edges(obj):
    sel = np.empty(len(obj.data.edges), dtype=bool)
    obj.data.edges.foreach_get("select", sel)
    return sorted(np.flatnonzero(sel).tolist())


def test_select_problem_edges_open_mesh(ext, scene, capfd):
    obj = open_icosphere()
    expected = boundary_edges(obj)
    capfd.readouterr()
    assert bpy.ops.elastic_anim.select_problem_edges() == {'FINISHED'}
    assert f"Selected {len(expected)} problem edges of 'Open' ({len(expected)} boundary)" \
        in capfd.readouterr().out
    assert _selected_edges(obj) == expected
    bpy.ops.object.mode_set(mode='EDIT')              # what the artist then sees
    bm = bmesh.from_edit_mesh(obj.data)
    assert sorted(e.index for e in bm.edges if e.select) == expected
    # Run again in Edit Mode after changing the selection: the same edges come back.
    for e in bm.edges:
        e.select = False
    bmesh.update_edit_mesh(obj.data)
    assert bpy.ops.elastic_anim.select_problem_edges() == {'FINISHED'}
    bm = bmesh.from_edit_mesh(obj.data)
    assert sorted(e.index for e in bm.edges if e.select) == expected
    bpy.ops.object.mode_set(mode='OBJECT')


def test_select_problem_edges_non_manifold_and_closed(ext, scene, capfd):
    obj = two_tetrahedra()
    assert bpy.ops.elastic_anim.select_problem_edges() == {'FINISHED'}
    ev = np.empty(2 * len(obj.data.edges), dtype=np.int32)
    obj.data.edges.foreach_get("vertices", ev)
    pairs = [tuple(sorted(p)) for p in ev.reshape(-1, 2)[_selected_edges(obj)]]
    assert pairs == [(0, 1)]
    closed = add_icosphere(name="Closed")
    capfd.readouterr()
    assert bpy.ops.elastic_anim.select_problem_edges() == {'FINISHED'}
    assert "'Closed' has no open, non-manifold or flipped edges" in capfd.readouterr().out
    flipped = add_icosphere(name="Flipped")
    flipped.data.polygons[3].flip()
    assert bpy.ops.elastic_anim.select_problem_edges() == {'FINISHED'}
    assert len(_selected_edges(flipped)) == 3
    assert closed is not None
    empty = bpy.data.objects.new("E", None)
    scene.collection.objects.link(empty)
    select_only(empty)
    with pytest.raises(RuntimeError, match="needs a mesh object"):
        bpy.ops.elastic_anim.select_problem_edges()


# --------------------------------------------------------------------------- markers

def test_marker_collection_renamed_or_deleted(ext, scene):
    obj = ball("Ball", (0.0, 0.0, 2.0))
    bpy.ops.elastic_anim.bake()
    markers = mod("operators.markers")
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


# --------------------------------------------------------------------------- cancel

class _StopAt:
    """A Progress that cancels (or raises) once the bake passes ``fraction``."""

    def __init__(self, base, fraction, raise_interrupt=False):
        self.base, self.fraction, self.raise_interrupt = base, fraction, raise_interrupt
        self.hit = []

    def __call__(self, context, *args, **kw):
        outer = self
        cls = type("StopAtProgress", (self.base,), {})

        def call(progress, fraction):
            result = outer.base.__call__(progress, fraction)
            if fraction > outer.fraction:
                outer.hit.append(fraction)
                if outer.raise_interrupt:
                    raise KeyboardInterrupt
                progress.cancelled = True
                return True
            return result
        cls.__call__ = call
        return cls(context, *args, **kw)


@pytest.mark.parametrize("rebake", [False, True], ids=["first", "rebake"])
@pytest.mark.parametrize("where", [0.3, 0.8], ids=["motion", "squash"])
def test_cancelled_bake_changes_nothing(ext, scene, monkeypatch, rebake, where, capfd):
    a = ball("A", (0.0, 0.0, 2.0), deform=True)
    b = ball("B", (4.0, 0.0, 2.0), deform=True)
    select_only(a, b, active=a)
    if rebake:
        assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
        a.elastic_anim.kappa = 2.0e4
    before = scene_state()
    bake_mod = mod("operators.bake")
    stop = _StopAt(bake_mod.Progress, where)
    monkeypatch.setattr(bake_mod, "Progress", stop)
    capfd.readouterr()
    assert bpy.ops.elastic_anim.bake() == {'CANCELLED'}
    assert stop.hit and len(stop.hit) == 1                     # stopped where asked
    assert "Bake cancelled; nothing was changed" in capfd.readouterr().out
    assert_same(before, scene_state())


@pytest.mark.parametrize("where", [0.1, 0.7])
def test_keyboard_interrupt_leaves_scene_and_file_untouched(ext, scene, monkeypatch, tmp_path,
                                                            where):
    a = ball("A", (0.0, 0.0, 2.0), deform=True)
    path = str(tmp_path / "farm.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
    size = os.path.getsize(path)
    before = scene_state()
    bake_mod = mod("operators.bake")
    stop = _StopAt(bake_mod.Progress, where, raise_interrupt=True)
    monkeypatch.setattr(bake_mod, "Progress", stop)
    with pytest.raises(RuntimeError, match="KeyboardInterrupt"):     # the script stops
        bpy.ops.elastic_anim.bake()
        bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
    assert stop.hit
    assert_same(before, scene_state())
    assert os.path.getsize(path) == size
    assert a.animation_data is None


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_failed_write_is_taken_back(ext, scene, monkeypatch, error):
    """A write that fails half-way (here: the squash write of the second object) leaves
    every object as it was: the first one is taken back too."""
    a = ball("A", (0.0, 0.0, 2.0), deform=True)
    b = ball("B", (4.0, 0.0, 2.0), deform=True)
    smile = b.shape_key_add(name="Basis", from_mix=False)
    assert smile is not None
    select_only(a, b, active=a)
    before = scene_state()
    sk = mod("operators.shape_keys")
    real = sk.write

    def failing(obj, inputs, squash):
        real(obj, inputs, squash)
        if obj.name == "B":
            raise error("boom")
    monkeypatch.setattr(sk, "write", failing)
    with pytest.raises(RuntimeError, match="boom|KeyboardInterrupt"):
        bpy.ops.elastic_anim.bake()
    assert_same(before, scene_state())


def test_sigint_during_write_is_held_back(ext, scene, monkeypatch):
    """A real SIGINT in the middle of the write: the write completes, then Ctrl-C stops."""
    import signal
    a = ball("A", (0.0, 0.0, 2.0))
    pipeline = mod("operators.pipeline")
    real = pipeline.write

    def write(obj, inputs, result):
        os.kill(os.getpid(), signal.SIGINT)
        real(obj, inputs, result)
    monkeypatch.setattr(pipeline, "write", write)
    with pytest.raises(RuntimeError, match="KeyboardInterrupt"):
        bpy.ops.elastic_anim.bake()
    assert a.elastic_anim.bake.baked and a.animation_data.action.name == "EA A"
    assert len(bpy.data.objects["A.end.0"].users_collection) == 1   # markers complete


def test_worker_thread_path_of_the_modal_bake(ext, scene):
    """What the modal bake does (``invoke``/``modal``), without a window: the engine in a
    worker thread, Blender reads served by the main thread's timer, Esc = cancelled."""
    bake_mod = mod("operators.bake")
    a = ball("A", (0.0, 0.0, 2.0), deform=True)
    b = ball("B", (4.0, 0.0, 2.0))

    def run(cancel_at=None):
        job = bake_mod.BakeJob(["A", "B"])
        job.prepare(bpy.context)
        job.gate = bake_mod._Gate(threaded=True)
        progress = bake_mod.Progress(bpy.context, threaded=True)
        error = []

        def work():
            try:
                job.compute(progress)
            except BaseException as err:
                error.append(err)
        thread = threading.Thread(target=work)
        thread.start()
        while thread.is_alive():                      # the modal operator's TIMER events
            job.gate.serve()
            if cancel_at is not None and progress.fraction > cancel_at:
                progress.cancelled = True             # Esc
            thread.join(0.005)
        return job, error

    job, error = run()
    assert not error
    job.commit()
    threaded = {o.name: baked_keys(o) for o in (a, b)}
    blocks = len(a.data.shape_keys.key_blocks)
    bpy.ops.elastic_anim.clear_bake(object_name="A")
    bpy.ops.elastic_anim.clear_bake(object_name="B")
    before = scene_state()
    job, error = run(cancel_at=0.5)
    assert len(error) == 1 and type(error[0]).__name__ == "CancelledError"
    assert_same(before, scene_state())
    select_only(a, b, active=a)
    assert bpy.ops.elastic_anim.bake('INVOKE_DEFAULT') == {'FINISHED'}   # no window: execute
    assert {o.name: baked_keys(o) for o in (a, b)} == threaded
    assert len(a.data.shape_keys.key_blocks) == blocks


def test_panel_has_the_problem_edges_button(ext, scene):
    add_icosphere()
    log = []

    class Layout:
        use_property_split = use_property_decorate = False
        enabled = True
        scale_y = 1.0

        def prop(self, *a, **k):
            pass

        def operator(self, idname, **k):
            log.append(idname)

        def label(self, **k):
            pass

        def row(self, **k):
            return self

        column = row

    fake = type("P", (), {"layout": Layout()})()
    bpy.types.VIEW3D_PT_elastic_anim.draw(fake, bpy.context)
    assert "elastic_anim.select_problem_edges" in log



class _FakeWindowManager:
    def __init__(self):
        self.calls = []

    def __getattr__(self, name):          # progress_begin/update/end, event_timer_*, modal_...
        def record(*args, **kw):
            self.calls.append(name)
            return object()
        return record


def _modal_operator(bake_mod, context):
    """The bake operator's own methods on a plain object (Blender never calls ``invoke``
    in background mode, so the modal path is driven by hand with fake events)."""
    cls = bake_mod.ELASTIC_ANIM_OT_bake
    methods = {k: v for k, v in vars(cls).items()
               if callable(v) or isinstance(v, staticmethod)}
    reports = []
    op = type("ModalBake", (), methods)()
    op.object_name = ""
    op.report = lambda level, msg: reports.append((set(level).pop(), msg))
    return op, reports


def _fake_context(wm):
    import types
    ctx = bpy.context
    return types.SimpleNamespace(
        window=ctx.window, window_manager=wm, workspace=None, scene=ctx.scene,
        view_layer=ctx.view_layer, active_object=ctx.view_layer.objects.active)


@pytest.mark.parametrize("esc", [False, True], ids=["runs", "esc"])
def test_modal_bake_with_a_window(ext, scene, monkeypatch, esc):
    import types
    bake_mod = mod("operators.bake")
    a = ball("A", (0.0, 0.0, 2.0), deform=True)
    b = ball("B", (4.0, 0.0, 2.0))
    select_only(a, b, active=a)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    expected = {o.name: baked_keys(o) for o in (a, b)}
    bpy.ops.elastic_anim.clear_bake()
    before = scene_state()
    monkeypatch.setattr(bake_mod, "has_window", lambda context: True)
    monkeypatch.setattr(mod("operators.progress"), "has_window", lambda context: True)
    wm = _FakeWindowManager()
    context = _fake_context(wm)
    op, reports = _modal_operator(bake_mod, context)
    assert op.invoke(context, None) == {'RUNNING_MODAL'}
    assert "modal_handler_add" in wm.calls and "event_timer_add" in wm.calls
    if esc:
        assert op.modal(context, types.SimpleNamespace(type='ESC', value='PRESS')) \
            == {'RUNNING_MODAL'}
    timer = types.SimpleNamespace(type='TIMER', value='NOTHING')
    for _ in range(3000):
        result = op.modal(context, timer)
        if result != {'RUNNING_MODAL'}:
            break
        op._thread.join(0.01)
    assert not op._thread.is_alive()
    assert "event_timer_remove" in wm.calls and "progress_end" in wm.calls
    if esc:
        assert result == {'CANCELLED'}
        assert ('WARNING', "Bake cancelled; nothing was changed") in reports
        assert_same(before, scene_state())
    else:
        assert result == {'FINISHED'}
        assert any(level == 'INFO' and msg.startswith("Baked 2 objects") for level, msg in reports)
        assert {o.name: baked_keys(o) for o in (a, b)} == expected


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
