# SPDX-License-Identifier: GPL-3.0-or-later
"""The bake record: what a bake changes on an object, and how to put it back (Clear).

The record lives in ``Object.elastic_anim.bake`` (see ``ui.properties.ElasticAnimBakeState``)
so it survives save/reload and undo. Objects are always looked up again by name; no Python
reference to Blender data is kept between operator calls.
"""

from __future__ import annotations

import numpy as np

import bpy

from mathutils import Euler, Matrix, Quaternion

from .. import bpy_io
from ..markers import guard


def is_live(obj: bpy.types.Object) -> bool:
    """True when the object carries a bake of ours (our action is the assigned one)."""
    state = obj.elastic_anim.bake
    if not state.baked or not state.action_name:
        return False
    action = bpy_io.object_action(obj)
    return action is not None and action.name == state.action_name


def save(obj: bpy.types.Object) -> None:
    """Record the object's current action, rotation mode and transform (before a first bake)."""
    state = obj.elastic_anim.bake
    ad = obj.animation_data
    prev = bpy_io.object_action(obj)
    state.had_animation_data = ad is not None
    state.prev_action_name = prev.name if prev is not None else ""
    state.prev_action_slot = bpy_io.slot_identifier(obj)
    state.prev_action_fake_user = bool(prev.use_fake_user) if prev is not None else False
    state.prev_rotation_mode = obj.rotation_mode
    state.prev_location = obj.location
    state.prev_rotation_quaternion = obj.rotation_quaternion
    state.prev_rotation_euler = obj.rotation_euler
    state.prev_rotation_axis_angle = obj.rotation_axis_angle
    state.prev_matrix_basis = [v for row in obj.matrix_basis for v in row]
    state.prev_scale = obj.scale


def original_basis(obj: bpy.types.Object) -> np.ndarray:
    """(4, 4) ``matrix_basis`` of the recorded pre-bake transform (with the current scale).

    The recorded matrix itself is returned when the scale is unchanged, so a rebake starts
    from bit-identical inputs.
    """
    state = obj.elastic_anim.bake
    if tuple(state.prev_scale) == tuple(obj.scale):
        return np.array(state.prev_matrix_basis, dtype=np.float64).reshape(4, 4)
    mode = state.prev_rotation_mode
    if mode == 'QUATERNION':
        rot = Quaternion(state.prev_rotation_quaternion).normalized().to_matrix()
    elif mode == 'AXIS_ANGLE':
        angle, *axis = state.prev_rotation_axis_angle
        rot = Quaternion(axis, angle).to_matrix()
    else:
        rot = Euler(state.prev_rotation_euler, mode).to_matrix()
    basis = Matrix.LocRotScale(state.prev_location, rot, obj.scale)
    return bpy_io.matrix_to_numpy(basis)


def apply(obj: bpy.types.Object, writer: bpy_io.ActionWriter, first_location, first_quat) -> None:
    """Put a freshly written bake on the object (the record must already be saved).

    The previous action gets a fake user while it is unassigned, so saving the file does not
    drop it; ``restore`` gives it back its own setting.
    """
    state = obj.elastic_anim.bake
    old = bpy.data.actions.get(state.action_name) if state.action_name else None
    if state.prev_action_name:
        prev = bpy.data.actions.get(state.prev_action_name)
        if prev is not None:
            prev.use_fake_user = True
    writer.assign(obj)
    obj.rotation_mode = 'QUATERNION'
    obj.location = tuple(map(float, first_location))
    obj.rotation_quaternion = tuple(map(float, first_quat))
    if old is not None and old != writer.action and old.users == 0:
        bpy.data.actions.remove(old)
    state.action_name = writer.action.name
    state.baked = True


def restore(obj: bpy.types.Object) -> bool:
    """Undo a bake: previous action/slot, rotation mode and transform; remove our action.

    Returns False (and only forgets the record) when the object carries no bake of ours.
    """
    state = obj.elastic_anim.bake
    live = is_live(obj)
    ours = bpy.data.actions.get(state.action_name) if state.action_name else None
    if live:
        prev = bpy.data.actions.get(state.prev_action_name) if state.prev_action_name else None
        bpy_io.assign_action(obj, prev, state.prev_action_slot)
        if prev is not None:
            prev.use_fake_user = state.prev_action_fake_user
        ad = obj.animation_data
        if (ad is not None and not state.had_animation_data and ad.action is None
                and len(ad.drivers) == 0 and len(ad.nla_tracks) == 0):
            obj.animation_data_clear()
        obj.rotation_mode = state.prev_rotation_mode
        obj.location = state.prev_location
        obj.rotation_quaternion = state.prev_rotation_quaternion
        obj.rotation_euler = state.prev_rotation_euler
        obj.rotation_axis_angle = state.prev_rotation_axis_angle
    if ours is not None and ours.users == 0:
        bpy.data.actions.remove(ours)
    state.baked = False
    state.action_name = ""
    return live


#: ID properties of ours on ``Object.elastic_anim.bake`` (besides the RNA record).
PREV_ENABLED = "prev_enabled"
PREV_DEFAULTS = "prev_defaults_version"
PREV_STORAGE = "prev_squash_storage_code"


def note_enabled(obj) -> None:
    """Before a first bake: remember ``enabled``, ``defaults_version`` and
    ``squash_storage_code`` (the bake turns the first on and stamps the others; Clear gives
    them back)."""
    settings = obj.elastic_anim
    settings.bake[PREV_ENABLED] = int(bool(settings.enabled))
    settings.bake[PREV_DEFAULTS] = int(settings.defaults_version)
    settings.bake[PREV_STORAGE] = int(settings.squash_storage_code)


def reset_record(obj) -> None:
    """After Clear: the bake record back to its defaults, ``enabled`` as before the first
    bake, and the per-bounce list dropped unless a bounce has constants of its own."""
    settings = obj.elastic_anim
    record = settings.bake
    prev = record.get(PREV_ENABLED)
    prev_defaults = record.get(PREV_DEFAULTS)
    prev_storage = record.get(PREV_STORAGE)
    with guard.writing():
        if prev is not None and bool(prev) != settings.enabled:
            settings.enabled = bool(prev)
        if prev_defaults is not None and not settings.enabled:
            settings.defaults_version = int(prev_defaults)
        if prev_storage is not None:
            settings.squash_storage_code = int(prev_storage)
        names = set()
        for prop in record.bl_rna.properties:
            names.add(prop.identifier)
            if prop.identifier != "rna_type" and not prop.is_readonly:
                record.property_unset(prop.identifier)
        for key in [k for k in record.keys() if k not in names]:
            del record[key]
        if not any(seg.custom for seg in settings.segments):
            settings.segments.clear()
            settings.active_segment = 0
