# SPDX-License-Identifier: GPL-3.0-or-later
"""The live preview: while a marker moves, the path curve shows the motion the refit aims at.

Each time the depsgraph handler sees a marker of an object move (``handler``), ``refresh``
bends the object's path curve ``<object>.path`` from the path as baked (kept on the curve,
``objects.BASE_PROP`` / ``TIMES_PROP``) to the predicted one; the full refit and rebake on
release writes the real motion over it (``objects.write``), and ``restore`` puts the baked
path back when no refit follows (cancelled, failed, marker put back).

The prediction is the refit's goal, in closed form: the unmoved markers are relocated as the
refit relocates them (``elastic_anim.refit.redistribute`` on the baked path's length, the same
pins), and every point of the path moves by the displacement of the markers before and after
it, blended linearly in time. A flight is a parabola under gravity, and a parabola plus a
displacement linear in time is the parabola with the same gravity through the moved ends:
each flight of the preview is the ballistic arc between its relocated markers with its baked
flight time (the contacts, a few frames each, are shifted alike). It costs a few numpy passes
over the path's points (about 250 per second of animation): no integration, so it keeps up
with every update of a drag.
"""

from __future__ import annotations

import numpy as np

from ...elastic_anim.refit import Marker, marker_order, redistribute
from . import guard, objects, pins


def _baked_path(obj):
    """(curve object, times (k,) s, baked points (k, 3) m) of ``obj``'s path, or None when
    the curve or what the bake stored on it is missing (a file from before the preview)."""
    curve = objects.find_curve(obj, "path")
    if curve is None or objects.BASE_PROP not in curve or objects.TIMES_PROP not in curve:
        return None
    times = np.asarray(curve[objects.TIMES_PROP], dtype=np.float64)
    base = np.asarray(curve[objects.BASE_PROP], dtype=np.float64).reshape(-1, 3)
    if len(times) < 2 or len(base) != len(times):
        return None
    return curve, times, base


def _markers(obj):
    """(path-ordered ``Marker`` list at their baked places, {key: current (3,) m}) or None
    when a marker lacks its baked place or time."""
    found = objects.find_markers(obj)
    marks, here = [], {}
    for key in sorted(found, key=lambda k: (k[0] != "launch", marker_order(k))):
        empty = found[key]
        if empty.get(objects.UNREACHABLE_PROP):
            continue                # a pin kept for a contact the bake no longer has
        sim, t = empty.get(objects.SIM_PROP), empty.get(objects.TIME_PROP)
        if sim is None or t is None:
            return None
        marks.append(Marker(key[0], key[1], np.array(sim, dtype=np.float64), float(t)))
        here[key] = np.array(objects.marker_location(empty), dtype=np.float64)
    if not marks or marks[0].kind != "launch":
        return None
    return marks, here


def predicted_path(obj) -> np.ndarray | None:
    """(k, 3) m: the preview of ``obj``'s path for where its markers are now (the baked path
    when none is away from where the bake put it; else the moved ones and the pins as the
    refit's targets), or None when there is nothing to preview from."""
    path, found = _baked_path(obj), _markers(obj)
    if path is None or found is None:
        return None
    _, times, base = path
    marks, here = found
    keys = {m.key for m in marks}
    moved = {m.key: here[m.key] for m in marks
             if m.kind != "launch" and objects.differs(here[m.key], m.position)}
    if not moved:
        # Nothing is away from where the bake put it (no drag going on): the baked path,
        # even where a pin the last refit could not quite reach says otherwise.
        return base
    for key, pos in pins.pins_of(obj).items():
        if key in keys:
            moved.setdefault(key, pos)
    # As the refit: without a fitted launch velocity nothing moves the first landing.
    pinned = set() if obj.elastic_anim.fit_launch_velocity else {("start", 0)} & keys
    mtimes = np.array([m.time for m in marks])
    arc_base = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(base, axis=0), axis=1))])
    arc = np.interp(mtimes, times, arc_base)
    disp = redistribute(marks, arc, moved, pinned) - np.array([m.position for m in marks])
    # np.interp holds the last marker's displacement after it (the refit's rule too).
    shift = np.column_stack([np.interp(times, mtimes, disp[:, i]) for i in range(3)])
    return base + shift


def refresh(obj) -> bool:
    """Write the preview of ``obj``'s path into its path curve; True if it was written."""
    points = predicted_path(obj)
    if points is None:
        return False
    curve = objects.find_curve(obj, "path")
    with guard.writing():
        objects.set_curve_points(curve, points)
    return True


def restore(obj) -> bool:
    """Put the baked path back into ``obj``'s path curve (no refit followed the preview)."""
    path = _baked_path(obj)
    if path is None:
        return False
    with guard.writing():
        objects.set_curve_points(path[0], path[2])
    return True
