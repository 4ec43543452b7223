# SPDX-License-Identifier: GPL-3.0-or-later
"""Every operator, panel and list idname of the extension, in one place.

The operators take their ``bl_idname`` from here and the panels call them by these strings,
so ``ui`` never imports ``operators``. These names are public (scripts and farms call
``bpy.ops.elastic_anim.bake()``): change them only with a deprecation path.
"""

import bpy

BAKE = "elastic_anim.bake"
CLEAR_BAKE = "elastic_anim.clear_bake"
REFIT = "elastic_anim.refit"
#: Internal: the auto refit after a Move-tool drag (its undo is grouped with the Move step).
REFIT_DRAG = "elastic_anim.refit_drag"
RESET_MARKERS = "elastic_anim.reset_markers"
RESET_PARAMETERS = "elastic_anim.reset_parameters"
TOGGLE_PIN = "elastic_anim.toggle_pin"
SELECT_PROBLEM_EDGES = "elastic_anim.select_problem_edges"

#: The sidebar panel the others hang under, and the bounce list.
MAIN_PANEL = "VIEW3D_PT_elastic_anim"
SEGMENTS_LIST = "ELASTIC_ANIM_UL_segments"


def operator(idname: str):
    """The ``bpy.ops`` callable of ``idname``: ``operator(BAKE)(object_name="Ball")``."""
    category, name = idname.split(".")
    return getattr(getattr(bpy.ops, category), name)
