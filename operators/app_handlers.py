# SPDX-License-Identifier: GPL-3.0-or-later
"""Adding and removing the extension's ``bpy.app.handlers`` entries.

``install`` replaces an entry of the same name and module left by a previous install of the
extension (reloading it makes new function objects), so a handler never runs twice.
"""

import bpy


def install(pairs) -> None:
    """Append every (handler list name, function) of ``pairs``, replacing older copies."""
    for list_name, fn in pairs:
        handlers = getattr(bpy.app.handlers, list_name)
        for old in list(handlers):
            if getattr(old, "__name__", "") == fn.__name__ and \
                    getattr(old, "__module__", "") == fn.__module__:
                handlers.remove(old)
        handlers.append(fn)


def uninstall(pairs) -> None:
    """Remove every (handler list name, function) of ``pairs`` that is installed."""
    for list_name, fn in pairs:
        handlers = getattr(bpy.app.handlers, list_name)
        if fn in handlers:
            handlers.remove(fn)
