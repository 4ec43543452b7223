# SPDX-License-Identifier: GPL-3.0-or-later
"""What both squash storages share: the key names ``EA <frame>`` and their LINEAR hat curves.

A key's value is 0 on the frames before and after its own and 1 on it, LINEAR in between: a
subframe (motion blur) between two contact frames blends their two shapes, and a subframe
next to the first or last one blends it with the rest shape.
"""

from __future__ import annotations

import re

import numpy as np

from .. import bpy_io

KEY_PREFIX = "EA "
GROUP_NAME = "Elastic Squash"
#: ``EA 0012``: our keys (a user key called e.g. ``EA smile`` is not ours).
KEY_PATTERN = re.compile(r"^EA -?\d{4,}$")


def key_name(frame: int) -> str:
    return f"{KEY_PREFIX}{int(frame):04d}"


def value_path(frame: int) -> str:
    return f'key_blocks["{key_name(frame)}"].value'


def write_hats(new_fcurve, frames) -> None:
    """One hat curve per frame; ``new_fcurve(data_path)`` makes an empty F-curve."""
    for frame in frames:
        frame = int(frame)
        bpy_io.write_keys(new_fcurve(value_path(frame)), np.array([frame - 1, frame, frame + 1]),
                          np.array([0.0, 1.0, 0.0]), interpolation='LINEAR')
