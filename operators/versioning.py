# SPDX-License-Identifier: GPL-3.0-or-later
"""Files made with an earlier extension keep baking as they were made.

``on_load`` (a ``load_post`` handler, ``@persistent`` so it outlives file loads) runs
``ui.properties.keep_made_with_defaults`` on every local object the extension set up: the
values it left at older defaults are stored as those values, so the panel shows what the
next bake uses. Objects that reach a file another way (append, link) get the same at their
first bake (``gather.inputs.gather``).
"""

import bpy

from ..ui.properties import keep_made_with_defaults
from . import app_handlers


@bpy.app.handlers.persistent
def on_load(_filepath=None) -> None:
    for obj in bpy.data.objects:
        if obj.library is None:
            keep_made_with_defaults(obj.elastic_anim)


_HANDLERS = (("load_post", on_load),)


def register() -> None:
    app_handlers.install(_HANDLERS)


def unregister() -> None:
    app_handlers.uninstall(_HANDLERS)
