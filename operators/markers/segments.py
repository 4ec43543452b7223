# SPDX-License-Identifier: GPL-3.0-or-later
"""``Object.elastic_anim.segments`` after a bake: one entry per contact, targets, residuals."""

from __future__ import annotations

import numpy as np

from ...ui.segments import NO_RESIDUAL
from . import guard


def sync_segments(obj, trajectory) -> None:
    """Make ``segments`` one entry per contact of the bake, with the constants each used."""
    settings = obj.elastic_anim
    segs = settings.segments
    contacts = trajectory.contacts
    with guard.writing():
        while len(segs) < len(contacts):
            prev = segs[len(segs) - 1] if len(segs) else None
            new = segs.add()
            if prev is not None and prev.custom:       # the engine applies the last entry on
                new.custom = True
                new.kappa, new.damping, new.tilt = prev.kappa, prev.damping, prev.tilt
                new.friction = prev.friction
        while len(segs) > len(contacts):
            segs.remove(len(segs) - 1)
        for seg in segs:
            if not seg.custom:
                if seg.kappa != settings.kappa:
                    seg.kappa = settings.kappa
                if seg.damping != settings.damping:
                    seg.damping = settings.damping
                if tuple(seg.tilt) != (0.0, 0.0):
                    seg.tilt = (0.0, 0.0)
                if seg.friction != settings.friction:
                    seg.friction = settings.friction
        settings.active_segment = min(max(settings.active_segment, 0), max(len(segs) - 1, 0))


def write_residuals(obj, trajectory) -> None:
    """Distance of every baked marker from its target (``NO_RESIDUAL`` without one)."""
    segs = obj.elastic_anim.segments
    for c, seg in zip(trajectory.contacts, segs):
        seg.start_residual = (float(np.linalg.norm(c.start_position - np.array(seg.start_target)))
                              if seg.has_start_target else NO_RESIDUAL)
        seg.end_residual = (float(np.linalg.norm(c.end_position - np.array(seg.end_target)))
                            if seg.has_end_target and c.end_time is not None else NO_RESIDUAL)


def clear_targets(settings) -> None:
    """Forget the marker targets of every bounce (the constants stay)."""
    for seg in settings.segments:
        seg.has_start_target = seg.has_end_target = False
        seg.start_relocated = seg.end_relocated = False
        seg.start_residual = seg.end_residual = NO_RESIDUAL


def forget(obj) -> None:
    """Drop the pins and marker targets of ``obj`` (after Clear; the bounce constants stay)."""
    settings = obj.elastic_anim
    with guard.writing():
        settings.pins.clear()
        settings.refit_report = ""
        clear_targets(settings)
