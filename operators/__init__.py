# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators and everything that reads or writes Blender data (no physics here).

One object's bake reads top-down: ``gather/`` (inputs and checks) -> ``pipeline`` (simulate,
write the keys) -> ``squash/`` (shape keys) -> ``markers/`` (marker Empties, path); the
``bake/`` job runs them for every target, ``refit/`` fits the bounces to dragged markers and
rebakes through the bake operator. Shared: ``bpy_io`` (bulk mesh/action I/O across Blender
versions), ``transform`` (trajectory -> channels, numpy), ``progress``, ``selection`` (which
objects an operator works on).
"""

from ..elastic_anim.bem import flush_cache_writes
from ..elastic_anim.dynamics import clear_prepared_meshes
from . import versioning
from .bake import clear, operator
from .gather import problem_edges
from .markers import handler
from .refit import operator as refit_operator
from .refit import pin, reset
from .squash import ahead

CLASSES = (operator.CLASSES + clear.CLASSES + refit_operator.CLASSES + reset.CLASSES
           + pin.CLASSES + problem_edges.CLASSES)


def register_handlers() -> None:
    """The depsgraph/undo/load handlers and the ui hooks (after the classes)."""
    handler.register()
    versioning.register()


def unregister_handlers() -> None:
    versioning.unregister()
    handler.unregister()
    clear_prepared_meshes()       # the prepared clip data of the last bodies (tens of MB at 10^5 faces)
    ahead.shutdown()              # the squash precompute's worker thread
    flush_cache_writes()          # the compliance files still being written
