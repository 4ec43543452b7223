"""Mesh colliders in Blender: a collider collection (a ramp and stairs) through the installed
zip; the squash never puts a vertex inside one; bad input refused, naming the object; a flat
Floor object is still the plane it always was.

The ramp and the stairs are open surfaces extruded along y from an x-z profile (normals up
and forward: their solid lies below the profile). The checks measure against that profile in
closed form (height field and distance to its segments), not with the extension's code.
"""

import importlib
import math

import numpy as np
import pytest

import bpy

from blender_helpers import EXT_MODULE, add_icosphere, world_vertices_evaluated
from squash_helpers import ea_names

RADIUS = 0.25
SIZE = 2 * RADIUS
RISE, TREAD, STEPS = 0.25, 1.0, 3
TOP = RISE * STEPS
RAMP = [(-2.0, TOP + 0.4), (0.0, TOP)]
STAIRS = [p for k in range(STEPS) for p in ((TREAD * k, TOP - RISE * k), (TREAD * (k + 1), TOP - RISE * k))]
STAIRS += [(TREAD * STEPS, 0.0), (TREAD * STEPS + 3.0, 0.0)]
PROFILE = RAMP + STAIRS[1:]                 # one polyline: ramp, treads and risers, ground
HALF_WIDTH = 1.0


def strip_object(name, profile, collection):
    """An open mesh extruded from an x-z profile along y in [-1, 1], linked to ``collection``."""
    verts, faces = [], []
    for x, z in profile:
        verts += [(x, -HALF_WIDTH, z), (x, HALF_WIDTH, z)]
    for i in range(len(profile) - 1):
        faces.append((2 * i, 2 * i + 2, 2 * i + 3, 2 * i + 1))       # normal up / forward
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj


def course(scene):
    """A 'Colliders' collection holding the ramp and (in a child collection) the stairs."""
    group = bpy.data.collections.new("Colliders")
    scene.collection.children.link(group)
    steps = bpy.data.collections.new("Steps")
    group.children.link(steps)
    strip_object("Ramp", RAMP, group)
    strip_object("Stairs", STAIRS, steps)
    return group


def segment_distance(points_xz, profile=PROFILE):
    """(n,) distance in the x-z plane to the polyline and (n,) index of its nearest segment."""
    p = np.asarray(profile, dtype=np.float64)
    a, b = p[:-1], p[1:]
    ab = b - a
    rel = points_xz[:, None, :] - a[None]
    t = np.clip(np.einsum("nsd,sd->ns", rel, ab) / np.einsum("sd,sd->s", ab, ab), 0.0, 1.0)
    d = np.linalg.norm(rel - t[..., None] * ab[None], axis=2)
    return d.min(axis=1), d.argmin(axis=1)


def height(x):
    """The profile's height z at x (the higher side at a riser)."""
    p = np.asarray(PROFILE)
    return np.interp(x, p[:, 0] + np.arange(len(p)) * 1e-12, p[:, 1])


def inside_depth(world):
    """Deepest of (n, 3) points below the profile (0 if none): distance to its segments."""
    x, y, z = world[:, 0], world[:, 1], world[:, 2]
    inside = (x > PROFILE[0][0]) & (x < PROFILE[-1][0]) & (np.abs(y) < HALF_WIDTH) & (z < height(x))
    if not inside.any():
        return 0.0
    return float(segment_distance(world[inside][:, [0, 2]])[0].max())


def baked_locations(obj, ext):
    """(k, 3) location keys of the bake and their frames (the icosphere's origin is its centre)."""
    bpy_io = importlib.import_module(ext.__name__ + ".operators.bpy_io")
    curves = {(fc.data_path, fc.array_index): fc
              for fc in bpy_io.action_fcurves(obj.animation_data.action, obj)}
    keys = [bpy_io.fcurve_keys(curves[("location", i)]) for i in range(3)]
    return keys[0][:, 0], np.stack([k[:, 1] for k in keys], axis=1)


def label(segment: int) -> str:
    """Name of a profile segment: the ramp, tread k, a riser or the ground."""
    if segment == 0:
        return "ramp"
    k, rest = divmod(segment - 1, 2)
    if k >= STEPS:
        return "ground"
    return f"step{k}" if rest == 0 else f"riser{k}"


def test_a_ball_bakes_on_a_ramp_and_stairs_without_sinking_in(ext, scene):
    course(scene)
    scene.frame_end = 43                                      # 1.75 s at 24 fps
    obj = add_icosphere(location=(-1.5, 0.0, TOP + 0.9), radius=RADIUS, subdivisions=2, name="Ball")
    s = obj.elastic_anim
    s.collider_collection = bpy.data.collections["Colliders"]
    s.initial_velocity = (1.2, 0.0, 0.0)
    s.kappa, s.damping = 1e5, 1.0
    inputs = importlib.import_module(EXT_MODULE + ".operators.gather.inputs").gather(bpy.context, obj)
    dynamics = importlib.import_module(EXT_MODULE + ".elastic_anim.dynamics")
    assert [type(c) for c in inputs.colliders] == [dynamics.MeshCollider] * 2   # no world floor
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    frames, com = baked_locations(obj, ext)
    assert len(frames) == 43
    dist, seg = segment_distance(com[:, [0, 2]])
    touching = dist < RADIUS
    groups, previous = [], False
    for f, t, sg in zip(frames, touching, seg):
        if t and not previous:
            groups.append((int(f), label(int(sg)), float(com[frames == f][0, 0])))
        previous = t
    print("contacts (frame, where, x):", groups)
    where = [g[1] for g in groups]
    assert where[0] == "ramp"
    assert "step0" in where and "step1" in where and where.index("step0") < where.index("step1")
    assert all(b[2] > a[2] for a, b in zip(groups, groups[1:]))         # always forward
    assert dist.min() > 0.5 * RADIUS                                     # never sinks through
    # the squash: every contact frame's evaluated mesh, against the profile
    names = ea_names(obj)
    assert len(names) >= 3
    deepest, moved = 0.0, 0.0
    rest = None
    for name in names:
        f = int(name.split()[1])
        scene.frame_set(f)
        world = world_vertices_evaluated(obj)
        deepest = max(deepest, inside_depth(world))
        if rest is None:
            rest = obj.data.shape_keys.reference_key
        key = obj.data.shape_keys.key_blocks[name]
        co = np.empty(3 * len(key.data), dtype=np.float32)
        key.data.foreach_get("co", co)
        base = np.empty_like(co)
        rest.data.foreach_get("co", base)
        moved = max(moved, float(np.abs(co - base).max()))
    scene.frame_set(1)
    print(f"deepest vertex inside a collider: {deepest:.3g} m ({deepest / SIZE:.2g} of the size); "
          f"largest squash offset {moved:.3g} m")
    assert moved > 1e-3                                       # it squashes
    assert deepest <= 1e-4 * SIZE


def test_a_flat_floor_object_is_still_its_plane(ext, scene):
    bpy.ops.mesh.primitive_plane_add(size=20, location=(0.0, 0.0, -0.5),
                                     rotation=(0.0, math.radians(15), 0.0))
    floor = bpy.context.active_object
    obj = add_icosphere(location=(0.0, 0.0, 2.0))
    obj.elastic_anim.collider = floor
    collider = importlib.import_module(EXT_MODULE + ".operators.gather.collider")
    inputs = importlib.import_module(EXT_MODULE + ".operators.gather.inputs").gather(bpy.context, obj)
    point, normal = collider.plane_from_object(floor, inputs.body.center_of_mass)
    (plane,) = inputs.colliders
    assert type(plane).__name__ == "PlaneCollider"
    assert np.array_equal(plane.point, point) and np.array_equal(plane.normal, normal)
    assert np.array_equal(inputs.plane_point, point) and np.array_equal(inputs.plane_normal, normal)


def test_a_non_flat_floor_and_the_collection_together(ext, scene):
    course(scene)
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(6.0, 0.0, 0.5))
    cube = bpy.context.active_object
    obj = add_icosphere(location=(-1.5, 0.0, TOP + 0.9), radius=RADIUS, name="Ball")
    obj.elastic_anim.collider = cube
    obj.elastic_anim.collider_collection = bpy.data.collections["Colliders"]
    inputs = importlib.import_module(EXT_MODULE + ".operators.gather.inputs").gather(bpy.context, obj)
    meshes = inputs.colliders
    assert len(meshes) == 3 and all(hasattr(c, "faces") for c in meshes)
    assert np.allclose(meshes[0].vertices.min(axis=0), [5.5, -0.5, 0.0])   # the Floor first


def test_an_animated_collider_is_taken_at_the_first_frame(ext, scene):
    group = course(scene)
    ramp = bpy.data.objects["Ramp"]
    ramp.location = (0.0, 0.0, 0.0)
    ramp.keyframe_insert("location", frame=1)
    ramp.location = (0.0, 0.0, -5.0)
    ramp.keyframe_insert("location", frame=20)
    scene.frame_set(20)
    obj = add_icosphere(location=(-1.5, 0.0, TOP + 0.9), radius=RADIUS, name="Ball")
    obj.elastic_anim.collider_collection = group
    inputs = importlib.import_module(EXT_MODULE + ".operators.gather.inputs").gather(bpy.context, obj)
    ramp_collider = inputs.colliders[0]
    assert ramp_collider.vertices[:, 2].max() == pytest.approx(TOP + 0.4)
    assert scene.frame_current == 20 and ramp.location.z == pytest.approx(-5.0)


def _empty_collection(scene, obj):
    group = bpy.data.collections.new("Nothing")
    scene.collection.children.link(group)
    obj.elastic_anim.collider_collection = group
    return r"collider collection 'Nothing' of 'Ball' is empty"


def _non_mesh_member(scene, obj):
    group = course(scene)
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", 'POINT'))
    group.children["Steps"].objects.link(lamp)
    obj.elastic_anim.collider_collection = group
    return r"Collider 'Lamp' \(collection 'Colliders'\) is not a mesh"


def _body_in_collection(scene, obj):
    group = course(scene)
    group.objects.link(obj)
    obj.elastic_anim.collider_collection = group
    return r"'Ball' is in its own collider collection 'Colliders'"


def _nan_transform(scene, obj):
    group = course(scene)
    bpy.data.objects["Stairs"].location = (float("nan"), 0.0, 0.0)
    obj.elastic_anim.collider_collection = group
    return r"Collider 'Stairs' \(collection 'Colliders'\) has a transform that is not a number"


def _no_faces(scene, obj):
    group = course(scene)
    mesh = bpy.data.meshes.new("Dots")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1)], [])
    group.objects.link(bpy.data.objects.new("Dots", mesh))
    obj.elastic_anim.collider_collection = group
    return r"Collider 'Dots' \(collection 'Colliders'\) has no faces"


def _starts_inside(scene, obj):
    obj.elastic_anim.collider_collection = course(scene)
    obj.location = (0.5, 0.0, TOP + RADIUS - 0.1)           # 10 cm into the top step
    return r"'Ball' starts 0.1\d* m inside"


def _self_floor(scene, obj):
    obj.elastic_anim.collider = obj
    return r"'Ball' is its own Floor"


@pytest.mark.parametrize("case", [_empty_collection, _non_mesh_member, _body_in_collection,
                                  _nan_transform, _no_faces, _starts_inside, _self_floor])
def test_bad_colliders_are_refused_naming_the_object(ext, scene, case):
    obj = add_icosphere(location=(-1.5, 0.0, TOP + 0.9), radius=RADIUS, name="Ball")
    message = case(scene, obj)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.elastic_anim.bake()
    assert obj.animation_data is None and obj.data.shape_keys is None
    assert not obj.elastic_anim.bake.baked


def test_moving_a_collider_invalidates_the_bake_cache(ext, scene, monkeypatch):
    pipeline = importlib.import_module(ext.__name__ + ".operators.pipeline")
    group = bpy.data.collections.new("Colliders")
    scene.collection.children.link(group)
    bpy.ops.mesh.primitive_cube_add(size=2.0, location=(0.0, 0.0, -1.0))
    cube = bpy.context.active_object
    for coll in list(cube.users_collection):
        coll.objects.unlink(cube)
    group.objects.link(cube)
    scene.frame_end = 24
    obj = add_icosphere(location=(0.0, 0.0, 1.5), radius=RADIUS, subdivisions=1, name="Ball")
    obj.elastic_anim.deform = False
    obj.elastic_anim.collider_collection = group
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    calls = []
    real = pipeline.engine_simulate
    monkeypatch.setattr(pipeline, "engine_simulate", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert calls == []                                      # same colliders: the cached path
    cube.location.x += 0.1                                  # (same distance below the ball)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert calls == [1]                                     # a moved collider simulates again


def test_the_refit_reaches_markers_on_a_ramp_collection(ext, scene):
    """Markers moved to where other per-bounce constants put them, down a ramp collider:
    the refit through the operator reaches them (within 1e-3 of a bounce)."""
    from marker_helpers import baked_trajectory, empties, markers_of, mod

    group = bpy.data.collections.new("Colliders")
    scene.collection.children.link(group)
    strip_object("Ramp", [(-3.0, 0.6), (3.0, 0.0)], group)
    scene.frame_end = 36
    obj = add_icosphere(location=(-2.0, 0.0, 1.4), radius=RADIUS, subdivisions=2, name="Ball")
    s = obj.elastic_anim
    s.collider_collection = group
    s.initial_velocity = (0.8, 0.0, 0.0)
    s.kappa, s.damping, s.deform, s.auto_refit = 1e5, 0.5, False, False
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    inputs, original = baked_trajectory(obj)
    assert len(original.contacts) >= 2
    eng = mod("elastic_anim")
    model, start = mod("operators.refit.run").engine_setup(inputs)
    other = eng.dynamics.run(model, start, inputs.contact,
                             [eng.dynamics.ContactParams(1.4e5, 0.3), eng.dynamics.ContactParams(0.8e5, 0.9)],
                             inputs.duration)
    goal = markers_of(other)
    m = empties(obj)
    for key, pos in goal.items():
        if key[0] != "launch" and key in m:
            m[key].location = pos
    bpy.context.view_layer.update()
    s.refit_mode = 'SEQUENTIAL'
    assert bpy.ops.elastic_anim.refit() == {'FINISHED'}
    res = mod("operators.refit.run").last_result("Ball")
    got = markers_of(res.trajectory)
    worst = max(np.linalg.norm(got[k] - p) for k, p in goal.items() if k[0] != "launch" and k in got)
    print(f"refit on a ramp collection: worst marker {worst / res.bounce_length:.1e} bounce lengths")
    assert worst < 1e-3 * res.bounce_length
