# SPDX-License-Identifier: GPL-3.0-or-later
"""Pinned markers (``Object.elastic_anim.pins``): the places the refit aims at."""

from __future__ import annotations

import numpy as np

from ...ui.segments import find_pin
from . import guard


def pins_of(obj) -> dict:
    """{(kind, contact): (3,) pinned position}."""
    return {(p.kind, int(p.contact)): np.array(p.position, dtype=np.float64)
            for p in obj.elastic_anim.pins}


def pin(obj, kind: str, contact: int, position) -> None:
    settings = obj.elastic_anim
    with guard.writing():
        p = find_pin(settings, kind, contact)
        if p is None:
            p = settings.pins.add()
            p.kind, p.contact = kind, int(contact)
        p.position = tuple(map(float, position))


def unpin(obj, kind: str, contact: int) -> bool:
    settings = obj.elastic_anim
    with guard.writing():
        for i, p in enumerate(settings.pins):
            if p.kind == kind and p.contact == contact:
                settings.pins.remove(i)
                return True
    return False
