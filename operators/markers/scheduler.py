# SPDX-License-Identifier: GPL-3.0-or-later
"""The pending-refit scheduler: refits and rebakes deferred until a drag or an edit is over.

Scheduled work runs from a ``bpy.app.timers`` callback (``on_timer``), debounced (``DEBOUNCE``
s after the last change) and never while a transform (the Move tool) is still running, so a
drag gives one refit when it ends. Each one runs through its operator (by idname) and is one
undo step. A refit that follows a drag with the Move tool joins the drag's own undo step: it
runs through ``idnames.REFIT_DRAG``, an operator whose undo is grouped with the Move tool's step
(``bl_undo_group``; Blender replaces the active step of that name with one holding the drag and
the refit), so one Ctrl+Z takes back both and Ctrl+Shift+Z redoes both. In background mode
(``blender -b``, the ``bpy`` module) timers do not run by themselves: scripts call
``bpy.ops.elastic_anim.refit()`` themselves, or ``run_pending()``.

Only object *names* are kept between calls (undo and reload invalidate Python references).
"""

from __future__ import annotations

import contextlib
import time

import bpy

from ...ui import idnames

#: Seconds of calm after the last change before the scheduled refit/rebake runs.
DEBOUNCE = 0.3
#: Seconds between looks while a transform is still running, and the shortest timer wait.
TRANSFORM_POLL = 0.1
MIN_WAIT = 0.05

#: Blender's Move tool (the modal G / the Move gizmo) and the name of the undo step it pushes.
TRANSLATE = "TRANSFORM_OT_translate"
MOVE_UNDO_NAME = "Move"

_pending_refit: dict = {}  # object name -> monotonic deadline
_after_move: set = set()   # names whose pending refit follows a marker moved by the Move tool
_joined_moves: set = set()  # last_move() keys of the Move steps a refit joined
_pending_bake: dict = {}   # object name -> monotonic deadline


def pending() -> dict:
    """{"refit": [names], "rebake": [names]} scheduled and not yet run (for scripts/tests)."""
    return {"refit": sorted(_pending_refit), "rebake": sorted(_pending_bake)}


def _ensure_timer() -> None:
    if bpy.app.background:
        return                  # no event loop: run_pending() is the explicit path
    if not bpy.app.timers.is_registered(on_timer):
        bpy.app.timers.register(on_timer, first_interval=DEBOUNCE)


def schedule_refit(name: str, by_move: bool = False) -> None:
    """Refit and rebake object ``name`` once things are calm (drag ended + ``DEBOUNCE``).

    ``by_move``: a marker of ``name`` moved while the Move tool ran (the refit may then join
    the Move tool's undo step, see ``joins_move``)."""
    _pending_refit[name] = time.monotonic() + DEBOUNCE
    if by_move:
        _after_move.add(name)
    _pending_bake.pop(name, None)
    _ensure_timer()


def schedule_rebake(name: str) -> None:
    """Rebake object ``name`` soon (after an edit of a bounce's constants)."""
    if name in _pending_refit:
        return                  # the refit rebakes anyway
    _pending_bake[name] = time.monotonic() + DEBOUNCE
    _ensure_timer()


def drop_refit(name: str) -> None:
    """Forget the scheduled refit of ``name`` (an operator is doing the work now)."""
    _pending_refit.pop(name, None)
    _after_move.discard(name)


def drop_rebake(name: str) -> None:
    """Forget the scheduled rebake of ``name``."""
    _pending_bake.pop(name, None)


def running_transforms() -> list:
    """``bl_idname`` of every modal transform (Move/Rotate/Scale tool, G/R/S) running in some
    window."""
    wm = getattr(bpy.context, "window_manager", None)
    if wm is None:
        return []
    return [op.bl_idname for window in wm.windows
            for op in getattr(window, "modal_operators", ()) if op.bl_idname.startswith("TRANSFORM_OT")]


def transform_running() -> bool:
    """True while a modal transform (Move/Rotate/Scale tool, G/R/S) runs in some window."""
    return bool(running_transforms())


def move_running() -> bool:
    """True while the Move tool (``TRANSLATE``, modal) runs in some window."""
    return TRANSLATE in running_transforms()


def last_move():
    """A key of the last operator Blender registered (the Info log's) when it is the Move
    tool, else None: its address and its translation (an address alone may be reused)."""
    wm = getattr(bpy.context, "window_manager", None)
    ops = getattr(wm, "operators", None)
    if not ops or ops[-1].bl_idname != TRANSLATE:
        return None
    op = ops[-1]
    return op.as_pointer(), tuple(getattr(op.properties, "value", ()))


def move_not_joined() -> bool:
    """True when the last registered operator is a Move whose undo step no refit joined yet
    (a marker moved now was moved by it: the depsgraph may see the move only once the modal
    Move has ended, on a loaded machine)."""
    key = last_move()
    return key is not None and key not in _joined_moves


def joins_move(name: str) -> bool:
    """Whether the pending refit of ``name`` should join the Move tool's undo step: a marker of
    ``name`` moved by the Move tool (``schedule_refit(by_move=True)``), the Move is still the
    last registered operator (nothing that registers itself, a selection for one, came after
    it; undo clears the list too) and no refit joined its step yet. Otherwise the refit is a
    step of its own."""
    return name in _after_move and move_not_joined()


def on_timer():
    """The ``bpy.app.timers`` callback: run what is due; returns seconds to the next call, or
    None when nothing is left (the timer ends)."""
    if transform_running():
        return TRANSFORM_POLL
    now = time.monotonic()
    waiting = [t for t in list(_pending_refit.values()) + list(_pending_bake.values()) if t > now]
    run_pending(now)
    if _pending_refit or _pending_bake:
        return max(MIN_WAIT, min(waiting, default=now + DEBOUNCE) - now)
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


#: kind -> (operator idname, undo step name).
_WORK = {"refit": (idnames.REFIT, "Elastic Refit"), "rebake": (idnames.BAKE, "Elastic Rebake")}


def _run_one(kind: str, name: str) -> set:
    idname, undo_name = _WORK[kind]
    grouped = kind == "refit" and joins_move(name)
    _after_move.discard(name)
    if grouped:
        _joined_moves.add(last_move())
    with _window_override():
        try:
            if grouped:       # undo=True: the operator's own grouped push replaces "Move"
                result = idnames.operator(idnames.REFIT_DRAG)('EXEC_DEFAULT', True, object_name=name)
            else:
                result = idnames.operator(idname)(object_name=name)
        except RuntimeError as err:       # reported as an error by the operator
            print(f"elastic_anim: {kind} of '{name}' failed: {err}")
            result = {'CANCELLED'}
        if 'FINISHED' in result and not grouped:
            _undo_push(undo_name)
    return result


def run_pending(now: float | None = None) -> list:
    """Run the scheduled refits/rebakes that are due (all of them when ``now`` is None).

    Each one runs through its operator and is one undo step (a refit after a Move joins the
    Move's step, ``joins_move``). Returns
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
            done.append((kind, name, _run_one(kind, name)))
    return done


def clear_pending() -> None:
    """Forget everything scheduled (undo, redo, load: the state it was for is gone; an undo
    also empties the registered operators, and a redo keeps none that pushes a step, so no
    Move seen so far can be the last one again)."""
    _pending_refit.clear()
    _after_move.clear()
    _joined_moves.clear()
    _pending_bake.clear()


def stop() -> None:
    """Unregister the timer and forget everything scheduled (extension unregistered)."""
    if bpy.app.timers.is_registered(on_timer):
        bpy.app.timers.unregister(on_timer)
    clear_pending()
