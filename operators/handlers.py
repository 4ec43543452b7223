# SPDX-License-Identifier: GPL-3.0-or-later
"""Noticing dragged markers, and the deferred refit / rebake they trigger.

* ``on_depsgraph_update`` (a ``depsgraph_update_post`` handler, ``@persistent`` so it
  survives loading a file) looks at ``depsgraph.updates`` for transformed marker Empties.
  A marker whose place differs from where the last bake put it (``elastic_anim_simulated``)
  is pinned at its new place (``Object.elastic_anim.pins``); with ``auto_refit`` on, a refit
  of its object is scheduled.
* Scheduled work runs from a ``bpy.app.timers`` callback, debounced (``DEBOUNCE`` s after the
  last change) and never while a transform (the Move tool) is still running, so a drag
  gives one refit when it ends. The refit and rebake are then one undo step.
* In background mode (``blender -b``, the ``bpy`` module) timers do not run by themselves:
  scripts call ``bpy.ops.elastic_anim.refit()`` themselves, or ``run_pending()`` here.

Only object *names* are kept between calls (undo and reload invalidate Python references).
"""

from __future__ import annotations

import contextlib
import time

import bpy

#: Seconds of calm after the last change before the scheduled refit/rebake runs.
DEBOUNCE = 0.3
#: A marker counts as moved when it is farther than this from where the bake put it (m).
MOVE_TOLERANCE = 1e-6

_writing = [0]            # > 0 while our own code writes markers/segments (ignore updates)
_in_handler = [False]     # re-entry guard of the depsgraph handler
_pending_refit: dict = {}  # object name -> monotonic deadline
_pending_bake: dict = {}   # object name -> monotonic deadline


@contextlib.contextmanager
def writing():
    """Marks writes done by the extension itself (the handler and update callbacks skip them)."""
    _writing[0] += 1
    try:
        yield
    finally:
        _writing[0] -= 1


def is_writing() -> bool:
    return _writing[0] > 0


def pending() -> dict:
    """{"refit": [names], "rebake": [names]} scheduled and not yet run (for scripts/tests)."""
    return {"refit": sorted(_pending_refit), "rebake": sorted(_pending_bake)}


# --------------------------------------------------------------------------- the handler

def _differs(a, b, tol: float = MOVE_TOLERANCE) -> bool:
    return any(abs(float(x) - float(y)) > tol for x, y in zip(a, b))


def note_moved_marker(marker: bpy.types.Object) -> str | None:
    """Pin ``marker`` at its current place if the artist moved it; returns its owner's name.

    Returns None when the marker is where the bake (or its pin) already has it.
    """
    from . import markers
    from ..ui.segments import find_pin
    info = markers.marker_info(marker)
    if info is None:
        return None
    owner, kind, j = info
    if kind == "launch":
        return None            # locked: the launch is the object's own start
    here = markers.marker_location(marker)
    simulated = marker.get(markers.SIM_PROP)
    if simulated is not None and not _differs(here, simulated):
        return None            # our own write, or put back exactly
    settings = owner.elastic_anim
    pin = find_pin(settings, kind, j)
    if pin is not None and not _differs(here, pin.position, 0.0):
        return None            # already pinned here (undo, redo, reload)
    with writing():
        if pin is None:
            pin = settings.pins.add()
            pin.kind, pin.contact = kind, j
        pin.position = here
    return owner.name


@bpy.app.handlers.persistent
def on_depsgraph_update(scene, depsgraph):
    """``depsgraph_update_post``: pin dragged markers and schedule the auto refit."""
    if _in_handler[0] or is_writing():
        return
    _in_handler[0] = True
    try:
        owners = set()
        for update in depsgraph.updates:
            if not update.is_updated_transform:
                continue
            idb = update.id
            if not isinstance(idb, bpy.types.Object):
                continue
            obj = bpy.data.objects.get(idb.name)       # the original, looked up by name
            if obj is None or obj.get("elastic_anim_marker") is None:
                continue
            name = note_moved_marker(obj)
            if name is not None:
                owners.add(name)
        for name in owners:
            owner = bpy.data.objects.get(name)
            if owner is not None and owner.elastic_anim.auto_refit:
                schedule_refit(name)
    except ReferenceError:
        pass                                            # data went away under us (undo)
    finally:
        _in_handler[0] = False


# --------------------------------------------------------------------------- scheduling

def _ensure_timer() -> None:
    if bpy.app.background:
        return                  # no event loop: run_pending() is the explicit path
    if not bpy.app.timers.is_registered(_timer):
        bpy.app.timers.register(_timer, first_interval=DEBOUNCE)


def schedule_refit(name: str) -> None:
    """Refit and rebake object ``name`` once things are calm (drag ended + ``DEBOUNCE``)."""
    _pending_refit[name] = time.monotonic() + DEBOUNCE
    _pending_bake.pop(name, None)
    _ensure_timer()


def schedule_rebake(name: str) -> None:
    """Rebake object ``name`` soon (after an edit of a bounce's constants)."""
    if name in _pending_refit:
        return                  # the refit rebakes anyway
    _pending_bake[name] = time.monotonic() + DEBOUNCE
    _ensure_timer()


def transform_running() -> bool:
    """True while a modal transform (Move/Rotate/Scale tool, G/R/S) runs in some window."""
    wm = getattr(bpy.context, "window_manager", None)
    if wm is None:
        return False
    for window in wm.windows:
        for op in getattr(window, "modal_operators", ()):
            if op.bl_idname.startswith("TRANSFORM_OT"):
                return True
    return False


def _timer():
    if transform_running():
        return 0.1
    now = time.monotonic()
    waiting = [t for t in list(_pending_refit.values()) + list(_pending_bake.values()) if t > now]
    run_pending(now)
    if _pending_refit or _pending_bake:
        return max(0.05, min(waiting, default=now + DEBOUNCE) - now)
    return None


def _window_override():
    wm = bpy.context.window_manager
    window = wm.windows[0] if wm is not None and len(wm.windows) else None
    if window is None:
        return contextlib.nullcontext()
    return bpy.context.temp_override(window=window, screen=window.screen)


def _undo_push(message: str) -> None:
    """One undo step for the work a timer did (no undo stack in some background setups)."""
    try:
        bpy.ops.ed.undo_push(message=message)
    except (RuntimeError, AttributeError):
        pass


def run_pending(now: float | None = None) -> list:
    """Run the scheduled refits/rebakes that are due (all of them when ``now`` is None).

    Each one runs through its operator and is pushed as one undo step. Returns
    [(kind, object name, operator result)].
    """
    done = []
    for queue, kind in ((_pending_refit, "refit"), (_pending_bake, "rebake")):
        for name in sorted(queue):
            if now is not None and queue[name] > now:
                continue
            del queue[name]
            obj = bpy.data.objects.get(name)
            if obj is None or not obj.elastic_anim.bake.baked:
                continue
            with _window_override():
                try:
                    if kind == "refit":
                        result = bpy.ops.elastic_anim.refit(object_name=name)
                    else:
                        result = bpy.ops.elastic_anim.bake(object_name=name)
                except RuntimeError as err:       # reported as an error by the operator
                    print(f"elastic_anim: {kind} of '{name}' failed: {err}")
                    result = {'CANCELLED'}
                if 'FINISHED' in result:
                    _undo_push("Elastic Refit" if kind == "refit" else "Elastic Rebake")
            done.append((kind, name, result))
    return done


def clear_pending() -> None:
    _pending_refit.clear()
    _pending_bake.clear()


@bpy.app.handlers.persistent
def on_undo_or_load(*_args):
    """Undo, redo or a new file: what was scheduled belongs to a state that is gone."""
    clear_pending()


# --------------------------------------------------------------------------- (un)register

_HANDLERS = (("depsgraph_update_post", on_depsgraph_update), ("undo_post", on_undo_or_load),
             ("redo_post", on_undo_or_load), ("load_post", on_undo_or_load))


def register() -> None:
    for list_name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, list_name)
        for old in list(handlers):     # left by a previous install of the extension
            if getattr(old, "__name__", "") == fn.__name__ and \
                    getattr(old, "__module__", "") == fn.__module__:
                handlers.remove(old)
        handlers.append(fn)


def unregister() -> None:
    for list_name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, list_name)
        if fn in handlers:
            handlers.remove(fn)
    if bpy.app.timers.is_registered(_timer):
        bpy.app.timers.unregister(_timer)
    clear_pending()
