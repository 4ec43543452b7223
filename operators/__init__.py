# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators and everything that reads or writes Blender data (no physics here).

Modules: ``bake`` (the operators), ``pipeline`` (gather -> simulate -> write), ``bpy_io``
(bulk mesh/action I/O across Blender versions), ``transform`` (trajectory -> channels, numpy),
``collider`` (floor plane), ``state`` (undo record), ``progress``; issue 4: ``markers``
(marker Empties and path curves), ``segments`` (per-bounce constants), ``refit`` (refit and
reset operators), ``handlers`` (the depsgraph handler noticing dragged markers, timers);
``problems`` (select the edges that keep a mesh from being closed).
"""

from . import bake, handlers, problems, refit

CLASSES = bake.CLASSES + refit.CLASSES + problems.CLASSES


def register_handlers() -> None:
    handlers.register()


def unregister_handlers() -> None:
    handlers.unregister()
