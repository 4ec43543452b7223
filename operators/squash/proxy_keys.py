# SPDX-License-Identifier: GPL-3.0-or-later
"""The Compact squash: shape keys on a hidden cage of ours that moves the user's mesh.

``write`` makes the cage (``squash.cage``: the BEM proxy refined and laid onto the mesh, with
the binding of every vertex to three of its nodes) as an object ``EA <name> Cage`` parented to
the body with an identity parent inverse (its space is the mesh's own), hidden and
unselectable; puts one key ``EA <frame>`` per contact frame on it (the mesh's squash sampled
at the nodes), keyed by LINEAR hats (``hats``) in an action of ours; writes the binding as
point attributes of the mesh (``nodes.INDEX_ATTRIBUTES``, ``WEIGHT_ATTRIBUTE``) and adds a
geometry-nodes modifier ``EA Squash`` (first in the stack, group ``nodes.build_group``).
The binding's error was measured on every frame by ``cage.build_cage``; before the curves
exist, the evaluated mesh at the most squashed frames is compared with the Frames result
(this Blender's nodes do what the arrays say), else everything is taken out again and the
caller writes Frames.

Why not Blender's Surface Deform: its bind data costs ~1.1 kB a vertex in the .blend (107 MB
for 97k vertices, more than the keys of 300 Frames) and it overrides the user's shape keys.

``clear`` removes exactly what ``write`` made: the modifier (only a nodes modifier running
our group), the group, our attributes on the mesh, the cage object, its mesh (with its Key)
and the action on it. The cage is found by ``Object.elastic_anim.squash_cage`` (a pointer:
renames, save/reload and undo keep it).
"""

from __future__ import annotations

import contextlib

import numpy as np

import bpy

from .. import bpy_io
from . import nodes
from .cage import STORAGE_TOL
from .hats import GROUP_NAME, KEY_PREFIX, key_name, write_hats

MODIFIER_NAME = "EA Squash"
BASIS_NAME = "Basis"
#: the most squashed frames checked in Blender before a Compact squash is kept
VERIFY_FRAMES = 2


def cage_name(obj) -> str:
    return f"{KEY_PREFIX}{obj.name} Cage"


def cage_of(obj):
    """Our cage object of ``obj`` (None without a Compact squash). A copy of the body (Shift
    D) points at the original's cage, parented to the original: not its own."""
    cage = obj.elastic_anim.squash_cage
    return cage if cage is not None and cage.type == 'MESH' and cage.parent == obj else None


def _our_group(tree) -> bool:
    """``tree`` is a squash group of ours (reads a cage of some body)."""
    if tree is None or not tree.name.startswith(KEY_PREFIX):
        return False
    infos = [n for n in tree.nodes if n.bl_idname == "GeometryNodeObjectInfo"]
    target = infos[0].inputs[0].default_value if len(infos) == 1 else None
    return target is None or (target.parent is not None
                              and target.parent.elastic_anim.squash_cage == target)


def _our_modifiers(obj) -> list:
    return [m for m in obj.modifiers if m.type == 'NODES' and m.name.startswith(MODIFIER_NAME)
            and _our_group(m.node_group)]


def _attribute_names() -> tuple:
    return (*nodes.INDEX_ATTRIBUTES, nodes.WEIGHT_ATTRIBUTE)


def clear(obj) -> bool:
    """Remove our modifier, group, attributes, cage, its mesh and action. True if anything
    was removed."""
    cage = cage_of(obj)
    mods = _our_modifiers(obj)
    for mod in mods:
        group = mod.node_group
        obj.modifiers.remove(mod)
        if group is not None and group.users == 0:
            bpy.data.node_groups.remove(group)
    if cage is None:
        return bool(mods)
    attributes = obj.data.attributes
    for name in _attribute_names():               # ours: made with the cage, gone with it
        if attributes.get(name) is not None:
            attributes.remove(attributes[name])
    mesh = cage.data
    key = mesh.shape_keys
    action = key.animation_data.action if key is not None and key.animation_data else None
    obj.elastic_anim.squash_cage = None
    bpy.data.objects.remove(cage)
    if mesh.users == 0:
        bpy.data.meshes.remove(mesh)              # its Key goes with it
    if action is not None and action.users == 0:
        bpy.data.actions.remove(action)
    return True


def taken_attributes(obj) -> list:
    """Names of our attributes the mesh already has without a cage of ours (the user's:
    a Compact squash would overwrite them)."""
    if cage_of(obj) is not None:
        return []
    return [n for n in _attribute_names() if obj.data.attributes.get(n) is not None]


def _new_cage(obj, points: np.ndarray, faces: np.ndarray):
    """The cage object: (c, 3) mesh-space nodes, (f, 3) triangles; hidden, parented."""
    mesh = bpy.data.meshes.new(cage_name(obj))
    mesh.from_pydata(points.tolist(), [], faces.tolist())
    rest = mesh.attributes.new(nodes.REST_ATTRIBUTE, 'FLOAT_VECTOR', 'POINT')
    rest.data.foreach_set("vector", points.astype(np.float32).ravel())
    mesh.update()
    cage = bpy.data.objects.new(cage_name(obj), mesh)
    for collection in obj.users_collection:
        collection.objects.link(cage)
    cage.parent = obj
    cage.matrix_parent_inverse.identity()          # its space is the mesh's own
    cage.hide_viewport = cage.hide_render = cage.hide_select = True
    cage.display_type = 'WIRE'
    return cage


def _bind(obj, cage, data) -> None:
    """The binding as point attributes of the mesh, and our modifier first in the stack."""
    attributes = obj.data.attributes
    for slot, name in enumerate(nodes.INDEX_ATTRIBUTES):
        attr = attributes.new(name, 'INT', 'POINT')
        attr.data.foreach_set("value", np.ascontiguousarray(data.index[:, slot]))
    attr = attributes.new(nodes.WEIGHT_ATTRIBUTE, 'FLOAT_VECTOR', 'POINT')
    attr.data.foreach_set("vector", data.weight.ravel())
    mod = obj.modifiers.new(MODIFIER_NAME, 'NODES')
    mod.node_group = nodes.build_group(f"{cage_name(obj)} Squash", cage)
    if len(obj.modifiers) > 1:
        obj.modifiers.move(len(obj.modifiers) - 1, 0)   # on the base mesh, before the user's


@contextlib.contextmanager
def _only_our_modifier(obj, ours):
    """The user's other modifiers off in the viewport while the check evaluates the mesh
    (their vertex counts may differ), then back as they were."""
    others = [m for m in obj.modifiers if m != ours and m.show_viewport]
    for m in others:
        m.show_viewport = False
    try:
        yield
    finally:
        for m in others:
            m.show_viewport = True


def _evaluated(obj, n: int):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    evaluated = obj.evaluated_get(depsgraph).data
    if len(evaluated.vertices) != n:
        return None
    co = np.empty(3 * n, dtype=np.float32)
    evaluated.vertices.foreach_get("co", co)
    return co.reshape(n, 3).astype(np.float64)


def _check(obj, cage, offsets, frames) -> float:
    """Largest distance, over the most squashed frames, of the evaluated mesh's squash from
    the Frames offsets, as a fraction of the body size (key values set by hand: the curves
    come after; the user's own keys stay as they are in both evaluations)."""
    n = len(obj.data.vertices)
    rest = bpy_io.mesh_vertices(obj.data)
    size = float(np.linalg.norm(np.ptp(rest, axis=0))) or 1.0
    peaks = np.abs(offsets).reshape(len(offsets), -1).max(axis=1)
    blocks = cage.data.shape_keys.key_blocks
    worst = 0.0
    (ours,) = _our_modifiers(obj)
    with _only_our_modifier(obj, ours):
        base = _evaluated(obj, n)
        for i in np.argsort(peaks)[::-1][:VERIFY_FRAMES]:
            kb = blocks[key_name(frames[i])]
            kb.value = 1.0
            cage.data.update()                   # tag the cage: the value alone may not
            co = _evaluated(obj, n)
            kb.value = 0.0
            cage.data.update()
            if base is None or co is None:
                return float("inf")
            err = np.linalg.norm(co - base - offsets[i], axis=1).max()
            worst = max(worst, float(err) / size)
    _evaluated(obj, n)
    return worst


def write(obj, bake) -> str:
    """Write ``bake`` (with its ``cage``) as a Compact squash; '' on success, else why not
    (then nothing of it is left and the caller writes Frames). Object Mode expected."""
    clear(obj)
    taken = taken_attributes(obj)
    if taken:
        return f"the mesh has attributes named {', '.join(taken)} of its own"
    data = bake.cage
    cage = _new_cage(obj, data.points, data.faces)
    obj.elastic_anim.squash_cage = cage
    basis = cage.shape_key_add(name=BASIS_NAME, from_mix=False)
    basis.value = 0.0
    for frame, offset in zip(bake.frames, data.offsets):
        kb = cage.shape_key_add(name=key_name(frame), from_mix=False)
        kb.value = 0.0                           # 5.0 starts new keys at 1.0
        kb.slider_min, kb.slider_max = 0.0, 1.0
        kb.points.foreach_set("co", (data.points + offset).astype(np.float32).ravel())
    _bind(obj, cage, data)
    error = _check(obj, cage, bake.offsets, bake.frames)
    if not error <= STORAGE_TOL:
        clear(obj)
        return (f"the cage moved the mesh {error:.2g} of the body size off the squash in "
                "Blender")
    key = cage.data.shape_keys
    writer = bpy_io.ActionWriter(key, f"{cage_name(obj)} Squash", id_type='KEY', group=GROUP_NAME)
    write_hats(lambda path: writer.fcurve(path, 0), bake.frames)
    writer.assign(key)
    return ""
