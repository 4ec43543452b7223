# SPDX-License-Identifier: GPL-3.0-or-later
"""The "we are writing" guard: writes done by the extension itself are not the artist's.

Code that writes markers, pins or per-bounce settings does it inside ``with writing():``; the
depsgraph handler and the bounce-edited hook skip what happens meanwhile (writing data in
Blender triggers them again).
"""

from __future__ import annotations

import contextlib

_depth = [0]            # > 0 while our own code writes markers/segments


@contextlib.contextmanager
def writing():
    """Marks writes done by the extension itself (the handler and update callbacks skip them)."""
    _depth[0] += 1
    try:
        yield
    finally:
        _depth[0] -= 1


def is_writing() -> bool:
    return _depth[0] > 0
