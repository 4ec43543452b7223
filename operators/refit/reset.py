# SPDX-License-Identifier: GPL-3.0-or-later
"""``elastic_anim.reset_markers`` (markers back, pins forgotten) and
``elastic_anim.reset_parameters`` (every bounce back to the object's constants, rebaked)."""

from __future__ import annotations

import bpy

from ...ui import idnames
from ..bake import record
from ..markers import guard, scheduler
from ..markers import objects as markers
from ..markers import segments as marker_segments
from .base import ObjectOperator
from .run import rebake


class ELASTIC_ANIM_OT_reset_markers(ObjectOperator, bpy.types.Operator):
    """Put every marker back where the simulation has it and forget the pins"""

    bl_idname = idnames.RESET_MARKERS
    bl_label = "Reset Markers"
    bl_options = {'REGISTER', 'UNDO'}

    def act(self, context, obj):
        moved = markers.reset_positions(obj)
        n_pins = len(obj.elastic_anim.pins)
        marker_segments.forget(obj)
        markers.set_relocated_display(obj)
        self.report({'INFO'}, f"'{obj.name}': {moved} markers put back, {n_pins} pins removed")
        return {'FINISHED'}


class ELASTIC_ANIM_OT_reset_parameters(ObjectOperator, bpy.types.Operator):
    """Give every bounce the object's Stiffness and Damping again (and the launch velocity from before the refits), then rebake"""  # noqa: E501 (Blender shows the docstring as one tooltip)

    bl_idname = idnames.RESET_PARAMETERS
    bl_label = "Reset Parameters"
    bl_options = {'REGISTER', 'UNDO'}

    def act(self, context, obj):
        settings = obj.elastic_anim
        scheduler.drop_rebake(obj.name)
        with guard.writing():
            for seg in settings.segments:
                seg.custom = False
                seg.kappa, seg.damping, seg.tilt = settings.kappa, settings.damping, (0.0, 0.0)
            marker_segments.clear_targets(settings)
            if settings.launch_fitted:
                settings.initial_velocity = settings.base_velocity
                settings.launch_fitted = False
            settings.refit_report = ""
        markers.remove_ghost(obj)
        if record.is_live(obj):
            markers.reset_positions(obj)
            try:
                rebake(obj)
            except RuntimeError as err:
                self.report({'ERROR'}, f"{obj.name}: {err}")
                return {'CANCELLED'}
        self.report({'INFO'}, f"'{obj.name}': every bounce uses kappa {settings.kappa:g}, "
                              f"R {settings.damping:g} again")
        return {'FINISHED'}


CLASSES = (ELASTIC_ANIM_OT_reset_markers, ELASTIC_ANIM_OT_reset_parameters)
