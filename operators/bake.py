# SPDX-License-Identifier: GPL-3.0-or-later
"""``elastic_anim.bake`` and ``elastic_anim.clear_bake``."""

from __future__ import annotations

import time

import bpy
from bpy.props import StringProperty

from ..elastic_anim.errors import CancelledError, ElasticAnimError
from . import markers, pipeline, shape_keys, state
from .collider import BakeInputError
from .progress import Progress


def target_object(context, name: str):
    """The object named ``name``, else the active object (None if neither)."""
    if name:
        return bpy.data.objects.get(name)
    return getattr(context, "active_object", None) or context.view_layer.objects.active


class ELASTIC_ANIM_OT_bake(bpy.types.Operator):
    """Simulate the bounce of the object and bake it onto location/rotation keyframes"""

    bl_idname = "elastic_anim.bake"
    bl_label = "Bake Elastic Bounce"
    bl_options = {'REGISTER', 'UNDO'}

    object_name: StringProperty(
        name="Object", default="", options={'SKIP_SAVE'},
        description="Object to bake (empty: the active object)")

    # No poll: a script may name an object with no active one; execute checks and reports.

    def execute(self, context):
        obj = target_object(context, self.object_name)
        if obj is None:
            self.report({'ERROR'}, f"No object named '{self.object_name}'" if self.object_name
                        else "Select a mesh object to bake")
            return {'CANCELLED'}
        started = time.perf_counter()
        progress = Progress(context)
        try:
            inputs = pipeline.gather(context, obj)
            progress(0.02)
            split = shape_keys.progress_split(obj)
            result = pipeline.simulate(inputs, progress.sub(0.02, split))
            # The squash is computed before anything is written (a failure changes nothing).
            squash = shape_keys.compute(obj, inputs, result,
                                        shape_keys.stage(progress, split, 0.95))
            pipeline.write(obj, inputs, result)
            shape_keys.write(obj, inputs, squash)     # EA <frame> shape keys + their action
            progress(1.0)
        except CancelledError:
            self.report({'WARNING'}, "Bake cancelled; the object is unchanged")
            return {'CANCELLED'}
        except (ElasticAnimError, BakeInputError) as err:
            self.report({'ERROR'}, f"{obj.name}: {err}")
            return {'CANCELLED'}
        finally:
            progress.end()
        seconds = time.perf_counter() - started
        obj.elastic_anim.bake.seconds = seconds
        contacts = obj.elastic_anim.bake.contacts
        self.report({'INFO'}, f"Baked {len(inputs.frames)} frames, {contacts} contacts "
                              f"in {seconds:.2f} s{shape_keys.summary(obj)}")
        return {'FINISHED'}


class ELASTIC_ANIM_OT_clear_bake(bpy.types.Operator):
    """Remove the bake and give the object back its previous action, rotation mode and transform"""

    bl_idname = "elastic_anim.clear_bake"
    bl_label = "Clear Elastic Bake"
    bl_options = {'REGISTER', 'UNDO'}

    object_name: StringProperty(
        name="Object", default="", options={'SKIP_SAVE'},
        description="Object to clear (empty: the active object)")

    def execute(self, context):
        obj = target_object(context, self.object_name)
        if obj is None:
            self.report({'ERROR'}, f"No object named '{self.object_name}'")
            return {'CANCELLED'}
        removed = markers.remove_all(obj)      # marker Empties, path curves (ours only)
        markers.forget(obj)
        removed = shape_keys.clear(obj) or removed   # EA shape keys, their action (ours only)
        if state.restore(obj) or removed:
            self.report({'INFO'}, f"Cleared the bake of '{obj.name}'")
        else:
            self.report({'INFO'}, f"'{obj.name}' has no bake to clear")
        return {'FINISHED'}


CLASSES = (ELASTIC_ANIM_OT_bake, ELASTIC_ANIM_OT_clear_bake)
