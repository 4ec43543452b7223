# SPDX-License-Identifier: GPL-3.0-or-later
"""Noticing what the artist did: dragged markers and edited bounces.

* ``on_depsgraph_update`` (a ``depsgraph_update_post`` handler, ``@persistent`` so it
  survives loading a file) looks at ``depsgraph.updates`` for transformed marker Empties.
  A marker whose place differs from where the last bake put it (``elastic_anim_simulated``)
  is pinned at its new place (``Object.elastic_anim.pins``); with ``auto_refit`` on, the
  path curve previews the motion (``preview``) and a refit of its object is scheduled
  (``scheduler``).
* ``on_bounce_edited`` (the ``ui.hooks.BOUNCE_EDITED`` callback): kappa, R or tilt of a
  bounce edited by hand; the bounce gets its own constants and a rebake is scheduled.
* Undo, redo or loading a file drops what was scheduled, and the marker positions it restored
  are remembered as seen (``on_undo_or_load``): a restored state, even one holding a dragged
  marker whose refit never ran, is not a new drag, so it neither re-pins nor refits.

Writes of the extension itself (``guard.writing()``) are ignored by all of them.
"""

from __future__ import annotations

import bpy

from ...ui import hooks
from ...ui.segments import find_pin
from .. import app_handlers
from . import guard, objects, overlay, preview, scheduler

_in_handler = [False]     # re-entry guard of the depsgraph handler
_restored: dict = {}      # marker name -> location tuple an undo, redo or load put it at


def note_moved_marker(marker: bpy.types.Object) -> str | None:
    """Pin ``marker`` at its current place if the artist moved it; returns its owner's name.

    Returns None when the marker is where the bake (or its pin) already has it.
    """
    info = objects.marker_info(marker)
    if info is None:
        return None
    owner, kind, j = info
    if kind == "launch":
        return None            # locked: the launch is the object's own start
    here = objects.marker_location(marker)
    if _restored.get(marker.name) == here:
        return None            # where an undo, redo or load put it: not the artist's drag
    _restored.pop(marker.name, None)
    simulated = marker.get(objects.SIM_PROP)
    if simulated is not None and not objects.differs(here, simulated):
        return None            # our own write, or put back exactly
    settings = owner.elastic_anim
    pin = find_pin(settings, kind, j)
    if pin is not None and not objects.differs(here, pin.position, 0.0):
        return None            # already pinned here (undo, redo, reload)
    with guard.writing():
        if pin is None:
            pin = settings.pins.add()
            pin.kind, pin.contact = kind, j
        pin.position = here
        objects.set_look(marker, bool(marker.get(objects.RELOCATED_PROP, False)))
    return owner.name


def _moved_owners(depsgraph) -> tuple[set, set]:
    """Names of the objects whose markers were moved (pinned on the way), and of those with
    any marker transformed (put back where the bake had it too: the preview follows)."""
    owners, touched = set(), set()
    for update in depsgraph.updates:
        if not update.is_updated_transform:
            continue
        idb = update.id
        if not isinstance(idb, bpy.types.Object):
            continue
        obj = bpy.data.objects.get(idb.name)       # the original, looked up by name
        if obj is None or obj.get(objects.MARKER_PROP) is None:
            continue
        info = objects.marker_info(obj)
        if info is not None:
            touched.add(info[0].name)
        name = note_moved_marker(obj)
        if name is not None:
            owners.add(name)
    return owners, touched


@bpy.app.handlers.persistent
def on_depsgraph_update(scene, depsgraph):
    """``depsgraph_update_post``: pin dragged markers and schedule the auto refit (noting
    whether the Move tool moved them, so the refit can join its undo step)."""
    if _in_handler[0] or guard.is_writing():
        return
    _in_handler[0] = True
    try:
        by_move = scheduler.move_running() or scheduler.move_not_joined()
        moved, touched = _moved_owners(depsgraph)
        for name in sorted(touched):
            owner = bpy.data.objects.get(name)
            if owner is None or not owner.elastic_anim.auto_refit:
                continue
            preview.refresh(owner)          # the path shows where the drag is heading
            if name in moved:
                scheduler.schedule_refit(name, by_move=by_move)
    except ReferenceError:
        pass                                            # data went away under us (undo)
    finally:
        _in_handler[0] = False


def on_bounce_edited(segment) -> None:
    """kappa/R/tilt of ``Object.elastic_anim.segments[j]`` edited: it no longer follows the
    base values; rebake soon. The bake writes these values too (inside ``guard.writing()``):
    those are ignored."""
    if guard.is_writing():
        return
    segment.custom = True
    scheduler.schedule_rebake(segment.id_data.name)


@bpy.app.handlers.persistent
def on_undo_or_load(*_args):
    """Undo, redo or a new file: what was scheduled belongs to a state that is gone; the
    markers' restored positions are seen (not drags)."""
    scheduler.clear_pending()
    _restored.clear()
    try:
        for o in bpy.data.objects:
            if o.type == 'EMPTY' and o.get(objects.MARKER_PROP) in objects.KINDS:
                _restored[o.name] = objects.marker_location(o)
    except ReferenceError:
        pass                                            # data went away under us


# --------------------------------------------------------------------------- (un)register

_HANDLERS = (("depsgraph_update_post", on_depsgraph_update), ("undo_post", on_undo_or_load),
             ("redo_post", on_undo_or_load), ("load_post", on_undo_or_load))


def register() -> None:
    """Append the handlers (replacing those of a previous install), set the ui hook and add
    the markers' outline drawing (``overlay``)."""
    app_handlers.install(_HANDLERS)
    hooks.set_hook(hooks.BOUNCE_EDITED, on_bounce_edited)
    overlay.register()


def unregister() -> None:
    overlay.unregister()
    hooks.remove_hook(hooks.BOUNCE_EDITED)
    app_handlers.uninstall(_HANDLERS)
    scheduler.stop()
