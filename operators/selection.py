# SPDX-License-Identifier: GPL-3.0-or-later
"""Which objects an operator works on: a named one, else the active one and the selection.

A marker Empty or path curve of ours stands for the object it belongs to.
"""

from __future__ import annotations

import bpy
from bpy.props import StringProperty

from .gather.errors import BakeInputError
from .markers import objects as markers


def target_object(context, name: str):
    """The object named ``name``, else the active object (None if neither)."""
    if name:
        return bpy.data.objects.get(name)
    return getattr(context, "active_object", None) or context.view_layer.objects.active


def owner_of(obj):
    """A marker Empty or path curve of ours stands for the object it belongs to."""
    if obj is None:
        return None
    info = markers.marker_info(obj)
    if info is not None:
        return info[0]
    owner = obj.get(markers.OWNER_PROP) if obj.get(markers.CURVE_PROP) else None
    return owner if isinstance(owner, bpy.types.Object) else obj


def _selected(context) -> list:
    view_layer = context.view_layer
    out = []
    for o in view_layer.objects:
        try:
            if o.select_get(view_layer=view_layer):
                out.append(o)
        except RuntimeError:
            continue
    return out


def targets(context, name: str, want) -> list:
    """Objects an operator works on: the one named ``name``; else the active object and the
    selected objects for which ``want(obj)`` is true (markers stand for their owner), the
    active one first, the others by name."""
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise BakeInputError(f"No object named '{name}': check the name "
                                 "(bpy.data.objects) or leave it empty for the selection")
        return [obj]
    active = owner_of(target_object(context, ""))
    others = []
    for o in _selected(context):
        o = owner_of(o)
        if o is not None and o != active and o not in others and want(o):
            others.append(o)
    others.sort(key=lambda o: o.name)
    if active is not None and others and active.type != 'MESH' and not want(active):
        active = None                  # e.g. a camera left active: bake the selection
    return ([active] if active is not None else []) + others


def object_name_property(description: str):
    """The ``object_name`` property of our operators (empty: the active object/selection)."""
    return StringProperty(name="Object", default="", options={'SKIP_SAVE'},
                          description=description)
