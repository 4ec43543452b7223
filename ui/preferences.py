# SPDX-License-Identifier: GPL-3.0-or-later
"""Add-on preferences: the wall-clock and memory budgets of a bake.

The same budgets as the command line's ``--time-limit`` / ``--memory-limit`` (defaults from
``elastic_anim.limits``). ``budgets()`` reads them (the defaults when the preferences are not
registered, e.g. while the extension is being enabled).
"""

from __future__ import annotations

import bpy

from ..elastic_anim.limits import DEFAULT_MEMORY_LIMIT, DEFAULT_TIME_LIMIT, GB

#: The add-on's module name (Blender keys the preferences by it): the package above ``ui``.
ADDON_PACKAGE = __package__.rpartition(".")[0]
#: Largest budgets the fields accept: a day of wall clock (s), a terabyte of memory (GB).
MAX_TIME_LIMIT = 86_400.0
MAX_MEMORY_LIMIT_GB = 1024.0


class ElasticAnimPreferences(bpy.types.AddonPreferences):
    """Budgets of a bake: a bake estimated (or found) to exceed one reports an error and
    changes nothing."""

    bl_idname = ADDON_PACKAGE

    time_limit: bpy.props.FloatProperty(
        name="Time Limit", default=DEFAULT_TIME_LIMIT, min=0.0, max=MAX_TIME_LIMIT,
        subtype='TIME_ABSOLUTE', unit='TIME_ABSOLUTE',
        description="Wall-clock seconds one bake may take (0: no limit)")
    memory_limit: bpy.props.FloatProperty(
        name="Memory Limit (GB)", default=DEFAULT_MEMORY_LIMIT / GB, min=0.0,
        max=MAX_MEMORY_LIMIT_GB,
        description="Memory one bake may need for keyframes, shape keys and the simulation, "
                    "in GB (0: no limit)")

    def draw(self, context):
        col = self.layout.column()
        col.prop(self, "time_limit")
        col.prop(self, "memory_limit")


def budgets() -> tuple[float, float]:
    """(time limit s, memory limit bytes) of a bake; 0 means no limit. The preferences are
    global, so they are read from ``bpy.context`` whatever context an operator was given."""
    addon = bpy.context.preferences.addons.get(ADDON_PACKAGE)
    prefs = getattr(addon, "preferences", None)
    if prefs is None:
        return DEFAULT_TIME_LIMIT, float(DEFAULT_MEMORY_LIMIT)
    return float(prefs.time_limit), float(prefs.memory_limit) * GB


CLASSES = (ElasticAnimPreferences,)
