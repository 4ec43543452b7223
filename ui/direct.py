# SPDX-License-Identifier: GPL-3.0-or-later
"""The "Direct" panel: refit buttons, the bounce list (kappa, R, pins, residual), options."""

import bpy

from . import idnames
from .panels import ElasticPanel
from .segments import find_pin


class ELASTIC_ANIM_UL_segments(bpy.types.UIList):
    """Bounces: kappa, R, pins of the start/end markers and the residual."""

    bl_idname = idnames.SEGMENTS_LIST

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname,
                  index=0, flt_flag=0):
        row = layout.row(align=True)
        row.label(text=f"{index}", icon='FORCE_FORCE' if item.custom else 'DOT')
        row.prop(item, "kappa", text="", emboss=True)
        row.prop(item, "damping", text="", emboss=True)
        for kind in ("start", "end"):
            pinned = find_pin(data, kind, index) is not None
            op = row.operator(idnames.TOGGLE_PIN, text="",
                              icon='PINNED' if pinned else 'UNPINNED', emboss=False)
            op.kind, op.contact = kind, index
        res = item.residual
        row.label(text="-" if res < 0 else f"{res * 1000:.1f} mm")


class VIEW3D_PT_elastic_anim_direct(ElasticPanel, bpy.types.Panel):
    """Markers, refit and the bounce list."""

    bl_label = "Direct"
    bl_parent_id = idnames.MAIN_PANEL

    def draw(self, context):
        layout = self.layout
        settings = context.object.elastic_anim
        row = layout.row(align=True)
        row.operator(idnames.REFIT, text="Refit", icon='CON_FOLLOWPATH')
        row.operator(idnames.RESET_MARKERS, text="Reset Markers", icon='LOOP_BACK')
        row.operator(idnames.RESET_PARAMETERS, text="Reset Parameters", icon='FILE_REFRESH')
        layout.prop(settings, "auto_refit")
        col = layout.column(align=True)
        col.label(text="Bounce   kappa   R   start/end pin   residual")
        col.template_list(idnames.SEGMENTS_LIST, "", settings, "segments", settings,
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


#: Registered after the operators and the parent panel.
CLASSES = (ELASTIC_ANIM_UL_segments, VIEW3D_PT_elastic_anim_direct)
