# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators and everything that reads or writes Blender data (no physics here).

Modules: ``bake`` (the operators), ``pipeline`` (gather -> simulate -> write), ``bpy_io``
(bulk mesh/action I/O across Blender versions), ``transform`` (trajectory -> channels, numpy),
``collider`` (floor plane), ``state`` (undo record), ``progress``.
"""

from . import bake

CLASSES = bake.CLASSES
