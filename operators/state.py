# SPDX-License-Identifier: GPL-3.0-or-later
"""What a bake changes on an object, and how to put it back.

The record lives in ``Object.elastic_anim.bake`` (see ``ui.properties.ElasticAnimBakeState``)
so it survives save/reload and undo. Objects are always looked up again by name; no Python
reference to Blender data is kept between operator calls.
"""

from __future__ import annotations

import bpy
import numpy as np

from . import bpy_io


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
    from mathutils import Euler, Matrix, Quaternion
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


# --------------------------------------------------------------------------- rollback

def dump_group(group) -> dict:
    """Every RNA value of a PropertyGroup (nested groups and collections too), plus its ID
    properties that RNA does not define; ``load_group`` puts them back."""
    out = {}
    names = set()
    for prop in group.bl_rna.properties:
        ident = prop.identifier
        names.add(ident)
        if ident == "rna_type":
            continue
        value = getattr(group, ident)
        if prop.type == 'POINTER':
            if isinstance(value, bpy.types.PropertyGroup):
                out[ident] = ("group", dump_group(value))
            elif not prop.is_readonly:
                out[ident] = ("id", value)
        elif prop.type == 'COLLECTION':
            out[ident] = ("collection", [dump_group(item) for item in value])
        elif not prop.is_readonly:
            if prop.type in ('FLOAT', 'INT', 'BOOLEAN') and prop.array_length > 0:
                value = tuple(value)
            elif prop.type == 'ENUM' and getattr(prop, "is_enum_flag", False):
                value = set(value)
            out[ident] = ("value", value)
    extra = {}
    for key in group.keys():
        if key not in names:
            val = group[key]
            if isinstance(val, (int, float, str)):
                extra[key] = val
    out["__idprops__"] = ("idprops", extra)
    return out


def load_group(group, data: dict) -> None:
    for ident, (kind, value) in data.items():
        if kind == "group":
            load_group(getattr(group, ident), value)
        elif kind == "collection":
            coll = getattr(group, ident)
            coll.clear()
            for item in value:
                load_group(coll.add(), item)
        elif kind == "idprops":
            names = {p.identifier for p in group.bl_rna.properties}
            for key in [k for k in group.keys() if k not in names and k not in value]:
                del group[key]
            for key, val in value.items():
                group[key] = val
        else:
            try:
                setattr(group, ident, value)
            except (AttributeError, TypeError, ValueError, ReferenceError):
                pass


def _animation(idb) -> tuple:
    ad = idb.animation_data if idb is not None else None
    if ad is None:
        return (False, None, "", False)
    action = ad.action
    return (True, action, bpy_io.slot_identifier(idb),
            bool(action.use_fake_user) if action is not None else False)


class ObjectSnapshot:
    """What a bake may change on one object, taken before the write: ``restore()`` puts it
    back after a failed or interrupted write of a *first* bake (used by ``operators.bake``).
    Python references are held only for the duration of one operator call."""

    def __init__(self, obj: bpy.types.Object):
        self.name = obj.name
        self.was_live = is_live(obj)
        self.settings = dump_group(obj.elastic_anim)
        self.transform = dict(
            rotation_mode=obj.rotation_mode, location=tuple(obj.location),
            rotation_quaternion=tuple(obj.rotation_quaternion),
            rotation_euler=tuple(obj.rotation_euler),
            rotation_axis_angle=tuple(obj.rotation_axis_angle), scale=tuple(obj.scale))
        self.animation = _animation(obj)
        key = obj.data.shape_keys if obj.type == 'MESH' else None
        self.key_animation = _animation(key)
        self.active_shape_key_index = obj.active_shape_key_index
        self.fake_users = {a.name: bool(a.use_fake_user) for a in bpy.data.actions}

    def restore(self, obj: bpy.types.Object) -> None:
        from . import handlers
        with handlers.writing():
            load_group(obj.elastic_anim, self.settings)
        _put_animation(obj, self.animation)
        for name, value in self.transform.items():
            if name == "rotation_mode":
                continue
            setattr(obj, name, value)
        obj.rotation_mode = self.transform["rotation_mode"]
        key = obj.data.shape_keys if obj.type == 'MESH' else None
        if key is not None:
            _put_animation(key, self.key_animation)
        if obj.active_shape_key_index != self.active_shape_key_index:
            obj.active_shape_key_index = self.active_shape_key_index
        for name, fake in self.fake_users.items():
            action = bpy.data.actions.get(name)
            if action is not None and action.use_fake_user != fake:
                action.use_fake_user = fake


def _put_animation(idb, record: tuple) -> None:
    had, action, slot, fake = record
    ad = idb.animation_data
    if not had:
        if ad is not None and ad.action is not None:
            ad.action = None
        if ad is not None and len(ad.drivers) == 0 and len(ad.nla_tracks) == 0:
            idb.animation_data_clear()
        return
    try:
        action_ok = action is None or action.name in bpy.data.actions
    except ReferenceError:
        action_ok = False
    bpy_io.assign_action(idb, action if action_ok else None, slot)


#: ID properties of ours on ``Object.elastic_anim.bake`` (besides the RNA record).
PREV_ENABLED = "prev_enabled"


def note_enabled(obj) -> None:
    """Before a first bake: remember ``enabled`` (the bake turns it on; Clear gives it back)."""
    obj.elastic_anim.bake[PREV_ENABLED] = int(bool(obj.elastic_anim.enabled))


def reset_record(obj) -> None:
    """After Clear: the bake record back to its defaults, ``enabled`` as before the first
    bake, and the per-bounce list dropped unless a bounce has constants of its own."""
    from . import handlers
    settings = obj.elastic_anim
    record = settings.bake
    prev = record.get(PREV_ENABLED)
    with handlers.writing():
        if prev is not None and bool(prev) != settings.enabled:
            settings.enabled = bool(prev)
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
