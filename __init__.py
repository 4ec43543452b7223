# SPDX-License-Identifier: GPL-3.0-or-later
"""Elastic Anim: art-directable squishy bounces (Blender extension entry point).

Only registration lives here. Blender data I/O is in ``operators/``, settings and panels in
``ui/``, and the physics in the Blender-free engine ``elastic_anim/``.
"""

import bpy

from . import operators, ui


def register() -> None:
    """Register settings first (operators and panels read them), then operators and UI."""
    for cls in ui.PROPERTY_CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.elastic_anim = bpy.props.PointerProperty(
        type=ui.properties.ElasticAnimSettings, name="Elastic Anim",
        description="Elastic Anim bake settings of this object")
    for cls in operators.CLASSES + ui.UI_CLASSES:
        bpy.utils.register_class(cls)
    operators.register_handlers()      # the handler that notices dragged markers


def unregister() -> None:
    """Undo ``register`` in reverse order."""
    operators.unregister_handlers()
    for cls in reversed(operators.CLASSES + ui.UI_CLASSES):
        bpy.utils.unregister_class(cls)
    del bpy.types.Object.elastic_anim
    for cls in reversed(ui.PROPERTY_CLASSES):
        bpy.utils.unregister_class(cls)
