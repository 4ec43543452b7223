# SPDX-License-Identifier: GPL-3.0-or-later
"""``elastic_anim.toggle_pin``: pin a marker where it is (the refit keeps it there), or unpin it."""

from __future__ import annotations

import bpy
from bpy.props import IntProperty, StringProperty

from ...ui import idnames
from ..markers import guard, pins
from ..markers import objects as markers
from .base import ObjectOperator


class ELASTIC_ANIM_OT_toggle_pin(ObjectOperator, bpy.types.Operator):
    """Pin this marker where it is (the refit keeps it there), or unpin it"""

    bl_idname = idnames.TOGGLE_PIN
    bl_label = "Toggle Marker Pin"
    bl_options = {'REGISTER', 'UNDO', 'INTERNAL'}

    kind: StringProperty(name="Marker", default="end", options={'SKIP_SAVE'})
    contact: IntProperty(name="Contact", default=0, min=0, options={'SKIP_SAVE'})

    claims = False                   # pinning does not replace a pending auto refit

    def act(self, context, obj):
        if pins.unpin(obj, self.kind, self.contact):
            empty = markers.find_markers(obj).get((self.kind, self.contact))
            if empty is not None and empty.get(markers.SIM_PROP) is not None:
                with guard.writing():
                    empty.location = tuple(empty[markers.SIM_PROP])
            return {'FINISHED'}
        empty = markers.find_markers(obj).get((self.kind, self.contact))
        if empty is None:
            self.report({'ERROR'}, f"No marker {self.kind} {self.contact}: bake first")
            return {'CANCELLED'}
        pins.pin(obj, self.kind, self.contact, markers.marker_location(empty))
        return {'FINISHED'}


CLASSES = (ELASTIC_ANIM_OT_toggle_pin,)
