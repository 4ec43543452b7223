# SPDX-License-Identifier: GPL-3.0-or-later
"""``Object.elastic_anim.segments`` -> the engine's per-contact constants."""

from __future__ import annotations

from ..elastic_anim.dynamics import ContactParams


def engine_segments(settings) -> list:
    """ContactParams per contact for the bake, or [] when no bounce has its own constants.

    A bounce that was never refit or edited (``custom`` off) uses the object's Stiffness and
    Damping, so changing those and rebaking behaves as before any refit. The engine applies
    entry j from contact j on (the last entry to any later contact).
    """
    segs = settings.segments
    if not any(s.custom for s in segs):
        return []
    base = ContactParams(kappa=float(settings.kappa), damping=float(settings.damping))
    return [ContactParams(kappa=float(s.kappa), damping=float(s.damping),
                          tilt=(float(s.tilt[0]), float(s.tilt[1]))) if s.custom else base
            for s in segs]
