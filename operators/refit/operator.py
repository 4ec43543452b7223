# SPDX-License-Identifier: GPL-3.0-or-later
"""``elastic_anim.refit``: fit every bounce to the dragged markers, then rebake (``refit.run``).

``elastic_anim.refit_drag`` is the same work for the scheduler's auto refit after a drag with
the Move tool: its undo is grouped with the Move tool's step, so the drag and its refit are one
undo step (internal; scripts and panels use ``elastic_anim.refit``)."""

from __future__ import annotations

import time

import bpy

from ...elastic_anim.errors import CancelledError, ElasticAnimError
from ...ui import idnames
from ..gather.errors import BakeInputError
from ..markers import preview, scheduler
from ..progress import Progress
from .base import ObjectOperator
from .run import refit_object


def emit(op, reports: list) -> set:
    """Report (level, message) pairs on ``op``; CANCELLED when one is an error."""
    for level, msg in reports:
        op.report({level}, msg)
    if any(level == 'ERROR' for level, _ in reports):
        return {'CANCELLED'}
    return {'FINISHED'}


class RefitAct(ObjectOperator):
    """The refit of the target object, reported on the operator (both refit operators)."""

    def act(self, context, obj):
        reports = []
        started = time.perf_counter()
        progress = Progress(context, label="refit")
        done = False
        try:
            done = refit_object(context, obj, reports, progress)
        except CancelledError:
            self.report({'WARNING'}, f"Refit of '{obj.name}' cancelled; nothing was changed")
            return {'CANCELLED'}
        except (ElasticAnimError, BakeInputError) as err:
            self.report({'ERROR'}, f"{obj.name}: {err}")
            return {'CANCELLED'}
        finally:
            progress.end()
            if not done:          # no rebake wrote the path: the live preview's goes away
                preview.restore(obj)
        result = emit(self, reports)
        if done:
            print(f"elastic_anim: refit and rebake of '{obj.name}' in "
                  f"{time.perf_counter() - started:.2f} s", flush=True)
        return result if done or 'CANCELLED' in result else {'CANCELLED'}


class ELASTIC_ANIM_OT_refit(RefitAct, bpy.types.Operator):
    """Fit the constants of every bounce so the motion passes through the dragged markers, then rebake"""

    bl_idname = idnames.REFIT
    bl_label = "Refit Bounces"
    bl_options = {'REGISTER', 'UNDO'}


class ELASTIC_ANIM_OT_refit_drag(RefitAct, bpy.types.Operator):
    """Refit after a drag with the Move tool, in the drag's own undo step"""

    bl_idname = idnames.REFIT_DRAG
    bl_label = "Refit After Drag"
    # Grouped undo: when the active undo step is the Move tool's, Blender replaces it by one
    # holding the drag and this refit (called with undo=True; without it nothing is pushed).
    bl_options = {'INTERNAL', 'UNDO_GROUPED'}
    bl_undo_group = scheduler.MOVE_UNDO_NAME


CLASSES = (ELASTIC_ANIM_OT_refit, ELASTIC_ANIM_OT_refit_drag)
