# SPDX-License-Identifier: GPL-3.0-or-later
"""The Compact squash: shape keys on a hidden cage of ours that deforms the user's mesh.

``write`` makes the cage (``squash.cage``: the BEM proxy refined and laid onto the mesh) as
an object ``EA <name> Cage`` parented to the body with an identity parent inverse (its
space is the mesh's own), hidden and unselectable, binds the mesh to it with a Surface
Deform modifier ``EA Squash`` first in the stack, and puts one key ``EA <frame>`` per contact
frame on the cage (the mesh's squash sampled at the cage nodes), keyed by LINEAR hats
(``hats``) in an action of ours. Before the curves exist it checks the result: the evaluated
mesh at the most squashed frames must be within ``STORAGE_TOL`` of the body size of the
Frames result, else everything is taken out again and the caller writes Frames.

``clear`` removes exactly that: the modifier (only a Surface Deform targeting our cage), the
cage object, its mesh (with its Key) and the action of ours on it. The cage is found by
``Object.elastic_anim.squash_cage`` (a pointer: renames, save/reload and undo keep it).
"""

from __future__ import annotations

import contextlib

import numpy as np

import bpy

from .. import bpy_io
from .hats import GROUP_NAME, KEY_PREFIX, key_name, write_hats

MODIFIER_NAME = "EA Squash"
BASIS_NAME = "Basis"
#: every frame of a Compact squash within this fraction of the body size of the Frames one
STORAGE_TOL = 1e-3
#: the most squashed frames checked in Blender before a Compact squash is kept
VERIFY_FRAMES = 4


def cage_name(obj) -> str:
    return f"{KEY_PREFIX}{obj.name} Cage"


def cage_of(obj):
    """Our cage object of ``obj`` (None without a Compact squash). A copy of the body (Shift
    D) points at the original's cage, parented to the original: not its own, never removed
    through it."""
    cage = obj.elastic_anim.squash_cage
    return cage if cage is not None and cage.type == 'MESH' and cage.parent == obj else None


def _is_a_cage(target) -> bool:
    """``target`` is the cage of some body (of this one or, copied with it, of another)."""
    parent = target.parent if target is not None else None
    return parent is not None and parent.elastic_anim.squash_cage == target


def _our_modifiers(obj, cage) -> list:
    """Surface Deform modifiers on ``obj`` targeting our cage, or named ours and targeting
    another body's cage (copied with the body) or nothing (the cage deleted by hand)."""
    return [m for m in obj.modifiers if m.type == 'SURFACE_DEFORM' and (
        (cage is not None and m.target == cage) or (m.name.startswith(MODIFIER_NAME) and (
            m.target is None or _is_a_cage(m.target))))]


def clear(obj) -> bool:
    """Remove our modifier, cage, its mesh and action. True if anything was removed."""
    cage = cage_of(obj)
    orphans = _our_modifiers(obj, cage)
    for mod in orphans:
        obj.modifiers.remove(mod)
    if cage is None:
        return bool(orphans)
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


def _new_cage(obj, points: np.ndarray, faces: np.ndarray):
    """The cage object: (c, 3) mesh-space nodes, (f, 3) triangles; hidden, parented."""
    mesh = bpy.data.meshes.new(cage_name(obj))
    mesh.from_pydata(points.tolist(), [], faces.tolist())
    mesh.update()
    cage = bpy.data.objects.new(cage_name(obj), mesh)
    for collection in obj.users_collection:
        collection.objects.link(cage)
    cage.parent = obj
    cage.matrix_parent_inverse.identity()          # its space is the mesh's own
    cage.matrix_world = obj.matrix_world           # already there for the bind
    cage.hide_viewport = cage.hide_render = cage.hide_select = True
    cage.display_type = 'WIRE'
    return cage


def _bind(obj, cage) -> bool:
    """Surface Deform on ``obj`` targeting ``cage``, first in the stack, bound at rest."""
    mod = obj.modifiers.new(MODIFIER_NAME, 'SURFACE_DEFORM')
    mod.target = cage
    if len(obj.modifiers) > 1:
        obj.modifiers.move(len(obj.modifiers) - 1, 0)   # on the base mesh, before the user's
    with bpy.context.temp_override(object=obj, active_object=obj):
        bpy.ops.object.surfacedeform_bind(modifier=mod.name)
    # the bind happens at the next evaluation: now, while the cage is at rest (no keys yet)
    bpy.context.evaluated_depsgraph_get().update()
    return bool(mod.is_bound)


@contextlib.contextmanager
def _only_our_modifier(obj, ours):
    """The user's other modifiers off in the viewport while the check evaluates the mesh
    (their vertex counts would differ), then back as they were."""
    others = [m for m in obj.modifiers if m != ours and m.show_viewport]
    for m in others:
        m.show_viewport = False
    try:
        yield
    finally:
        for m in others:
            m.show_viewport = True


def _check(obj, cage, rest, offsets, frames) -> float:
    """Largest distance, over the most squashed frames, of the evaluated mesh from the Frames
    result ``rest + offsets[i]``, as a fraction of the body size (key values set by hand:
    the curves come after)."""
    size = float(np.linalg.norm(np.ptp(rest, axis=0))) or 1.0
    peaks = np.abs(offsets).reshape(len(offsets), -1).max(axis=1)
    picked = np.argsort(peaks)[::-1][:VERIFY_FRAMES]
    blocks = cage.data.shape_keys.key_blocks
    n = len(rest)
    worst = 0.0
    (ours,) = _our_modifiers(obj, cage)
    with _only_our_modifier(obj, ours):
        for i in picked:
            kb = blocks[key_name(frames[i])]
            kb.value = 1.0
            cage.data.update()                   # tag the cage: the value alone may not
            depsgraph = bpy.context.evaluated_depsgraph_get()
            depsgraph.update()
            evaluated = obj.evaluated_get(depsgraph).data
            kb.value = 0.0
            cage.data.update()
            if len(evaluated.vertices) != n:
                return float("inf")
            co = np.empty(3 * n, dtype=np.float32)
            evaluated.vertices.foreach_get("co", co)
            err = np.linalg.norm(co.reshape(n, 3) - rest - offsets[i], axis=1).max()
            worst = max(worst, float(err) / size)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    return worst


def write(obj, bake) -> str:
    """Write ``bake`` (with its ``cage``) as a Compact squash; '' on success, else why not
    (then nothing of it is left and the caller writes Frames). Object Mode expected."""
    clear(obj)
    rest = bpy_io.mesh_vertices(obj.data)
    cage_data = bake.cage
    points = cage_data.points(rest)
    cage = _new_cage(obj, points, cage_data.faces)
    obj.elastic_anim.squash_cage = cage
    if not _bind(obj, cage):
        clear(obj)
        return "Surface Deform could not bind the mesh to the cage"
    basis = cage.shape_key_add(name=BASIS_NAME, from_mix=False)
    basis.value = 0.0
    for frame, offset in zip(bake.frames, bake.offsets):
        kb = cage.shape_key_add(name=key_name(frame), from_mix=False)
        kb.value = 0.0                           # 5.0 starts new keys at 1.0
        kb.slider_min, kb.slider_max = 0.0, 1.0
        kb.points.foreach_set("co", (points + cage_data.points(offset)).astype(np.float32).ravel())
    error = _check(obj, cage, rest, bake.offsets, bake.frames)
    if not error <= STORAGE_TOL:
        clear(obj)
        return (f"the cage misses the squash by {error:.2g} of the body size (over "
                f"{STORAGE_TOL:g})")
    key = cage.data.shape_keys
    writer = bpy_io.ActionWriter(key, f"{cage_name(obj)} Squash", id_type='KEY', group=GROUP_NAME)
    write_hats(lambda path: writer.fcurve(path, 0), bake.frames)
    writer.assign(key)
    return ""
