"""Bad input is refused with a message and changes nothing; Select Problem Edges.
"""

import numpy as np
import pytest

import bpy

import bmesh  # noqa: E402  (after bpy)

from blender_helpers import RecordingLayout, add_icosphere
from robust_helpers import (
    NAN,
    assert_same,
    ball,
    boundary_edges,
    mod,
    open_icosphere,
    scene_state,
    select_only,
    two_tetrahedra,
)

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
    obj.elastic_anim.physics_proxy = 'MESH'     # Auto would bake it on a voxel proxy
    n = len(boundary_edges(obj))
    assert n >= 6
    return obj, rf"'Open': the mesh is open: {n} boundary edges.*Select Problem Edges"


def _non_manifold():
    obj = two_tetrahedra()
    obj.elastic_anim.physics_proxy = 'MESH'     # Auto would bake it on a voxel proxy
    return obj, r"'Bowtie': the mesh is non-manifold: 1 edges.*Select Problem Edges"


def _flat():
    bpy.ops.mesh.primitive_cube_add(location=(0, 0, 2))
    obj = bpy.context.active_object
    obj.name = "Sheet"
    obj.data.transform(__import__("mathutils").Matrix.Diagonal((1.0, 1.0, 0.0, 1.0)))
    return obj, r"'Sheet' is flat: .*mesh.*give it thickness"


def _huge(monkeypatch):
    monkeypatch.setattr(mod("operators.gather.checks"), "MAX_VERTICES", 40)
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


def test_panel_has_the_problem_edges_button(ext, scene):
    add_icosphere()
    log = []
    fake = type("P", (), {"layout": RecordingLayout(log)})()
    bpy.types.VIEW3D_PT_elastic_anim.draw(fake, bpy.context)
    assert "elastic_anim.select_problem_edges" in log
