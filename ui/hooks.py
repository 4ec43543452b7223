# SPDX-License-Identifier: GPL-3.0-or-later
"""Calls from property updates into the operators, without ``ui`` importing ``operators``.

A setting whose update needs the operators (an edited bounce must be rebaked) calls
``call(BOUNCE_EDITED, segment)``; ``operators.register()`` sets the callback with
``set_hook`` and ``operators.unregister()`` removes it. A hook that is not set does nothing.
"""

from __future__ import annotations

from typing import Callable

#: ``callback(segment)``: kappa, R or tilt of ``Object.elastic_anim.segments[j]`` was edited.
BOUNCE_EDITED = "bounce_edited"

_hooks: dict[str, Callable] = {}


def set_hook(name: str, callback: Callable) -> None:
    _hooks[name] = callback


def remove_hook(name: str) -> None:
    _hooks.pop(name, None)


def call(name: str, *args) -> None:
    """Run the callback set for ``name`` (nothing when none is set)."""
    callback = _hooks.get(name)
    if callback is not None:
        callback(*args)
