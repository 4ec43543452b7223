# SPDX-License-Identifier: GPL-3.0-or-later
"""The "Direct" panel: refit buttons, the bounce list (kappa, R, pins, miss), options.

The bounce list is laid out in fixed-width columns (``COLUMNS``, in UI units of 20 px at a
UI scale of 1) under a header drawn with the same widths, so it stays readable at the
sidebar's default width; units are in a caption under the list, full values in the fields'
tooltips and in the active bounce's fields below it.
"""

import bpy

from . import idnames
from .panels import ElasticPanel, owner_of
from .segments import find_pin

#: (header, width in UI units) of each column of the bounce list.
COLUMNS = (("#", 1.4), ("\u03ba", 3.2), ("R", 2.0), ("Pins", 2.0), ("Miss", 1.8))
HEADER = tuple(name for name, _ in COLUMNS)
UNITS_CAPTION = "\u03ba N/m\u00b3, R N s/m, miss mm"
#: Pixels of one UI unit at a UI scale of 1 (Blender's U.widget_unit).
UNIT_PX = 20
#: Marks a bounce that has its own constants (refit or edited) in the "#" column.
CUSTOM_MARK = "*"


def column_widths(ui_scale: float = 1.0) -> list:
    """Width (px) of each column of ``COLUMNS`` at ``ui_scale``."""
    return [units * UNIT_PX * ui_scale for _, units in COLUMNS]


def miss_text(residual_m: float) -> str:
    """A residual (m; negative: none) as the list shows it, in mm."""
    if residual_m < 0:
        return "-"
    mm = residual_m * 1000.0
    return f"{mm:.3g}" if mm < 1000.0 else f"{mm / 1000.0:.3g}k"


def cell_texts(index: int, seg) -> tuple:
    """The text of each column of row ``index`` as drawn (numbers as Blender shows the
    fields: kappa with one decimal, R with three); the pins column holds icons only."""
    return (f"{index}{CUSTOM_MARK if seg.custom else ''}", f"{seg.kappa:.1f}",
            f"{seg.damping:.3f}", "", miss_text(seg.residual))


def _cells(layout):
    """One sub-row per column of ``COLUMNS``, each ``ui_units_x`` wide, in ``layout``."""
    row = layout.row(align=True)
    cells = []
    for _, units in COLUMNS:
        cell = row.row(align=True)
        cell.ui_units_x = units
        cells.append(cell)
    return cells


class ELASTIC_ANIM_UL_segments(bpy.types.UIList):
    """Bounces: number, kappa, R, pins of the start/end markers and the miss (residual)."""

    bl_idname = idnames.SEGMENTS_LIST

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname,
                  index=0, flt_flag=0):
        texts = cell_texts(index, item)
        num, kappa, damping, pins, miss = _cells(layout)
        num.label(text=texts[0])
        kappa.prop(item, "kappa", text="", emboss=True)
        damping.prop(item, "damping", text="", emboss=True)
        for kind in ("start", "end"):
            pinned = find_pin(data, kind, index) is not None
            op = pins.operator(idnames.TOGGLE_PIN, text="",
                               icon='PINNED' if pinned else 'UNPINNED', emboss=False)
            op.kind, op.contact = kind, index
        miss.label(text=texts[4])


def _draw_buttons(layout) -> None:
    row = layout.row(align=True)
    row.scale_y = 1.2
    row.operator(idnames.REFIT, text="Refit", icon='CON_FOLLOWPATH')
    row = layout.row(align=True)
    row.operator(idnames.RESET_MARKERS, text="Reset Markers", icon='LOOP_BACK')
    row.operator(idnames.RESET_PARAMETERS, text="Reset \u03ba, R", icon='FILE_REFRESH')


class VIEW3D_PT_elastic_anim_direct(ElasticPanel, bpy.types.Panel):
    """Markers, refit and the bounce list (of the baked object, or of the active marker's)."""

    bl_label = "Direct"
    bl_parent_id = idnames.MAIN_PANEL

    def draw(self, context):
        layout = self.layout
        settings = owner_of(context.object).elastic_anim
        _draw_buttons(layout)
        layout.prop(settings, "auto_refit")
        col = layout.column(align=True)
        for cell, name in zip(_cells(col), HEADER):
            cell.label(text=name)
        col.template_list(idnames.SEGMENTS_LIST, "", settings, "segments", settings,
                          "active_segment", rows=3)
        col.label(text=UNITS_CAPTION)
        if 0 <= settings.active_segment < len(settings.segments):
            seg = settings.segments[settings.active_segment]
            sub = layout.column(align=True)
            sub.use_property_split = True
            sub.use_property_decorate = False
            sub.prop(seg, "tilt")
        box = layout.column()
        box.use_property_split = True
        box.use_property_decorate = False
        box.prop(settings, "refit_mode")
        box.prop(settings, "fit_launch_velocity")
        box.prop(settings, "fit_friction")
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
