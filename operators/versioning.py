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


@bpy.app.handlers.persistent
def on_load(_filepath=None) -> None:
    for obj in bpy.data.objects:
        if obj.library is None:
            keep_made_with_defaults(obj.elastic_anim)


def register() -> None:
    """Append ``on_load`` (replacing the one of a previous install of the extension)."""
    handlers = bpy.app.handlers.load_post
    for old in list(handlers):
        if getattr(old, "__name__", "") == on_load.__name__ and \
                getattr(old, "__module__", "") == on_load.__module__:
            handlers.remove(old)
    handlers.append(on_load)


def unregister() -> None:
    if on_load in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(on_load)
