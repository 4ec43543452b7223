# SPDX-License-Identifier: GPL-3.0-or-later
"""Taking back a failed bake: a snapshot of everything a bake may change on one object.

``ObjectSnapshot(obj)`` is taken before the write; ``restore(obj)`` puts the settings (every
RNA value and ID property of ``Object.elastic_anim``), the animation of the object and of its
shape keys, the transform and the fake users back.
"""

from __future__ import annotations

import bpy

from .. import bpy_io
from ..markers import guard
from . import record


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
    back after a failed or interrupted write of a *first* bake (used by ``bake.job``).
    Python references are held only for the duration of one operator call."""

    def __init__(self, obj: bpy.types.Object):
        self.name = obj.name
        self.was_live = record.is_live(obj)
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
        with guard.writing():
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
