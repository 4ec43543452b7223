# SPDX-License-Identifier: GPL-3.0-or-later
"""``elastic_anim.clear_bake``: remove the bake of the active object and the selected baked
objects, and give them back their previous action, rotation mode and transform."""

from __future__ import annotations

import bpy

from ...ui import idnames
from ..gather.errors import BakeInputError
from ..selection import object_name_property, targets
from .job import clear_object


def _clearable(obj) -> bool:
    record = obj.elastic_anim.bake
    return bool(record.baked or record.action_name or record.shape_action_name)


class ELASTIC_ANIM_OT_clear_bake(bpy.types.Operator):
    """Remove the bake of the active object and of every selected baked object, and give them back their previous action, rotation mode and transform"""  # noqa: E501 (Blender shows the docstring as one tooltip)

    bl_idname = idnames.CLEAR_BAKE
    bl_label = "Clear Elastic Bake"
    bl_options = {'REGISTER', 'UNDO'}

    object_name: object_name_property(
        "Object to clear (empty: the active object and the selected baked "
        "objects)")

    def execute(self, context):
        try:
            objs = targets(context, self.object_name, _clearable)
        except BakeInputError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        if not objs:
            self.report({'ERROR'}, "Nothing to clear: select the baked object")
            return {'CANCELLED'}
        linked = [o.name for o in objs if o.library is not None]
        if linked:
            self.report({'ERROR'}, f"'{linked[0]}' is linked from a library and cannot be "
                                   "changed here: make it local first (Object > Relations > "
                                   "Make Local)")
            return {'CANCELLED'}
        cleared = [o.name for o in objs if clear_object(o)]
        if len(objs) == 1:
            name = objs[0].name
            self.report({'INFO'}, f"Cleared the bake of '{name}'" if cleared
                        else f"'{name}' has no bake to clear")
        elif cleared:
            self.report({'INFO'}, f"Cleared the bake of {len(cleared)} objects: "
                                  + ", ".join(f"'{n}'" for n in cleared))
        else:
            self.report({'INFO'}, "None of the selected objects has a bake to clear")
        return {'FINISHED'}


CLASSES = (ELASTIC_ANIM_OT_clear_bake,)
