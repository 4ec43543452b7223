# SPDX-License-Identifier: GPL-3.0-or-later
"""What the refit-side operators share: the object they work on."""

from __future__ import annotations

from ..markers import scheduler
from ..selection import object_name_property, owner_of, target_object


class ObjectOperator:
    """The ``object_name`` property and the target lookup of the refit-side operators."""


    object_name: object_name_property(
        "Baked object (empty: the active object)")

    def target(self, context):
        """The named (or active) mesh object; a marker stands for its object. Reports if none."""
        obj = owner_of(target_object(context, self.object_name))   # a marker: its object
        if obj is None or obj.type != 'MESH':
            self.report({'ERROR'}, f"No mesh object named '{self.object_name}'"
                        if self.object_name else "Select the baked mesh object")
        return obj if obj is not None and obj.type == 'MESH' else None

    def claim(self, context):
        """The target object, its scheduled auto refit dropped (this operator does the work)."""
        obj = self.target(context)
        if obj is not None:
            scheduler.drop_refit(obj.name)
        return obj

    #: Whether ``execute`` drops the object's scheduled auto refit (it does the work itself).
    claims = True

    def execute(self, context):
        obj = self.claim(context) if self.claims else self.target(context)
        if obj is None:
            return {'CANCELLED'}
        return self.act(context, obj)

    def act(self, context, obj) -> set:
        """The operator's work on its target mesh object; returns the operator result."""
        raise NotImplementedError
