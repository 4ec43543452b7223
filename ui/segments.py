# SPDX-License-Identifier: GPL-3.0-or-later
"""Per-bounce constants, marker pins and the "Direct" panel (issue 4).

``Object.elastic_anim.segments[j]`` is bounce j: the constants contact j uses (segment j runs
from the start of contact j to the start of contact j+1), the targets of its two markers
after the last refit and how far the bake is from them. ``Object.elastic_anim.pins`` holds
the markers the artist dragged (kind, contact, world position). Both are plain Blender data:
they survive save/reload and undo.
"""

import bpy
from bpy.props import BoolProperty, FloatProperty, FloatVectorProperty, IntProperty, StringProperty

#: Residual value meaning "this marker has no target".
NO_RESIDUAL = -1.0


def _bounce_edited(self, context):
    """kappa/R/tilt of a bounce edited: it no longer follows the base values; rebake soon.

    The bake itself writes these values too (to keep them in sync); those writes happen inside
    ``operators.handlers.writing()`` and are ignored here.
    """
    from ..operators import handlers
    if handlers.is_writing():
        return
    self.custom = True
    handlers.schedule_rebake(self.id_data.name)


class ElasticAnimSegment(bpy.types.PropertyGroup):
    """Bounce j (``Object.elastic_anim.segments[j]``): its constants and marker targets."""

    custom: BoolProperty(
        name="Edited", default=False,
        description="The bounce has its own constants (refit or edited); off: it uses the "
                    "object's Stiffness and Damping")
    kappa: FloatProperty(
        name="Stiffness", default=1.0e4, min=1e-3, soft_min=1e2, soft_max=1e9, precision=1,
        step=1000, update=_bounce_edited,
        description="Contact stiffness kappa of this bounce (N/m^3)")
    damping: FloatProperty(
        name="Damping", default=1.0, min=0.0, soft_max=100.0, update=_bounce_edited,
        description="Contact damping R of this bounce (N s/m)")
    tilt: FloatVectorProperty(
        name="Floor Tilt", size=2, default=(0.0, 0.0), subtype='NONE', unit='ROTATION',
        min=-0.7853981633974483, max=0.7853981633974483, update=_bounce_edited,
        description="Deflection of the contact force about two floor-tangent axes (set by a "
                    "refit with Floor Tilt on; a bumpy floor)")
    frame: FloatProperty(name="Frame", options={'HIDDEN'},
                         description="Frame at which the contact starts (last bake)")
    start_target: FloatVectorProperty(size=3, subtype='TRANSLATION', unit='LENGTH',
                                      options={'HIDDEN'})
    end_target: FloatVectorProperty(size=3, subtype='TRANSLATION', unit='LENGTH',
                                    options={'HIDDEN'})
    has_start_target: BoolProperty(options={'HIDDEN'})
    has_end_target: BoolProperty(options={'HIDDEN'})
    start_relocated: BoolProperty(options={'HIDDEN'},
                                  description="The refit relocated the start marker (cone)")
    end_relocated: BoolProperty(options={'HIDDEN'},
                                description="The refit relocated the end marker (cone)")
    start_residual: FloatProperty(default=NO_RESIDUAL, unit='LENGTH', options={'HIDDEN'},
                                  description="Distance of the baked start marker from its target")
    end_residual: FloatProperty(default=NO_RESIDUAL, unit='LENGTH', options={'HIDDEN'},
                                description="Distance of the baked end marker from its target")

    @property
    def residual(self) -> float:
        """Largest distance (m) of this bounce's markers from their targets; -1 if none."""
        return max(self.start_residual, self.end_residual)


class ElasticAnimPin(bpy.types.PropertyGroup):
    """A marker the artist placed (``Object.elastic_anim.pins``): the refit aims at it."""

    kind: StringProperty(name="Marker", default="end", description="'start' or 'end'")
    contact: IntProperty(name="Contact", default=0, min=0)
    position: FloatVectorProperty(name="Position", size=3, subtype='TRANSLATION', unit='LENGTH',
                                  description="Where the marker is pinned (world, m)")


def find_pin(settings, kind: str, contact: int):
    """The pin of marker (kind, contact) or None."""
    for pin in settings.pins:
        if pin.kind == kind and pin.contact == contact:
            return pin
    return None


class ELASTIC_ANIM_UL_segments(bpy.types.UIList):
    """Bounces: kappa, R, pins of the start/end markers and the residual."""

    bl_idname = "ELASTIC_ANIM_UL_segments"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname,
                  index=0, flt_flag=0):
        row = layout.row(align=True)
        row.label(text=f"{index}", icon='FORCE_FORCE' if item.custom else 'DOT')
        row.prop(item, "kappa", text="", emboss=True)
        row.prop(item, "damping", text="", emboss=True)
        for kind in ("start", "end"):
            pinned = find_pin(data, kind, index) is not None
            op = row.operator("elastic_anim.toggle_pin", text="",
                              icon='PINNED' if pinned else 'UNPINNED', emboss=False)
            op.kind, op.contact = kind, index
        res = item.residual
        row.label(text="-" if res < 0 else f"{res * 1000:.1f} mm")


class VIEW3D_PT_elastic_anim_direct(bpy.types.Panel):
    """Markers, refit and the bounce list."""

    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Elastic"
    bl_label = "Direct"
    bl_parent_id = "VIEW3D_PT_elastic_anim"

    @classmethod
    def poll(cls, context):
        obj = context.object
        return obj is not None and obj.type == 'MESH'

    def draw(self, context):
        layout = self.layout
        settings = context.object.elastic_anim
        row = layout.row(align=True)
        row.operator("elastic_anim.refit", text="Refit", icon='CON_FOLLOWPATH')
        row.operator("elastic_anim.reset_markers", text="Reset Markers", icon='LOOP_BACK')
        row.operator("elastic_anim.reset_parameters", text="Reset Parameters", icon='FILE_REFRESH')
        layout.prop(settings, "auto_refit")
        col = layout.column(align=True)
        col.label(text="Bounce   kappa   R   start/end pin   residual")
        col.template_list("ELASTIC_ANIM_UL_segments", "", settings, "segments", settings,
                          "active_segment", rows=3)
        if 0 <= settings.active_segment < len(settings.segments):
            seg = settings.segments[settings.active_segment]
            sub = layout.column(align=True)
            sub.prop(seg, "tilt")
        box = layout.column()
        box.use_property_split = True
        box.use_property_decorate = False
        box.prop(settings, "refit_mode")
        box.prop(settings, "fit_launch_velocity")
        row = box.row(heading="Floor Tilt")
        row.prop(settings, "use_deflection", text="")
        sub = row.row()
        sub.active = settings.use_deflection
        sub.prop(settings, "max_deflection_deg", text="")
        if settings.refit_report:
            for line in settings.refit_report.splitlines():
                layout.label(text=line.lstrip("!"), icon="ERROR" if line.startswith("!") else "INFO")


#: Registered before ``ElasticAnimSettings`` (they are its member types).
PROPERTY_CLASSES = (ElasticAnimSegment, ElasticAnimPin)
#: Registered after the operators and the parent panel.
UI_CLASSES = (ELASTIC_ANIM_UL_segments, VIEW3D_PT_elastic_anim_direct)
