# SPDX-License-Identifier: GPL-3.0-or-later
"""``elastic_anim.bake`` and ``elastic_anim.clear_bake``.

A bake works on every target at once, in three phases (``BakeJob``):

1. ``prepare``: read and check every object (``pipeline.gather``); a bad input names its object
   and nothing has been written anywhere.
2. ``compute``: the engine (rigid motion, then the squash) for every object, one progress
   over all of them; cancelling (the progress returns True, Esc in the UI) or an engine
   error stops here, before anything is written.
3. ``commit``: write every object (keys, markers, shape keys). If a write fails (a bug, or
   an exception from a script handler), what was written is taken back: a first bake of an
   object exactly, a rebake by clearing that object to its pre-bake state.

Targets: ``object_name`` names one object; empty: the active object (a marker or path of
ours stands for its object) and every selected object with ``elastic_anim.enabled``. Each
body bounces on its own Floor; bodies do not collide with each other. The operator is one
undo step. From a script (or ``blender -b``) ``execute`` runs synchronously; invoked from the
UI with a window, the engine runs in a worker thread while a modal operator shows the
progress and lets Esc cancel (``invoke``/``modal``).
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time

import bpy
from bpy.props import StringProperty

from ..elastic_anim.errors import CancelledError, ElasticAnimError
from . import markers, pipeline, shape_keys, state
from .collider import BakeInputError
from .progress import Progress, has_window

#: Share of the progress for reading the inputs / writing the results.
GATHER_SHARE = 0.02
WRITE_SHARE = 0.03


def target_object(context, name: str):
    """The object named ``name``, else the active object (None if neither)."""
    if name:
        return bpy.data.objects.get(name)
    return getattr(context, "active_object", None) or context.view_layer.objects.active


def owner_of(obj):
    """A marker Empty or path curve of ours stands for the object it belongs to."""
    if obj is None:
        return None
    info = markers.marker_info(obj)
    if info is not None:
        return info[0]
    owner = obj.get(markers.OWNER_PROP) if obj.get(markers.CURVE_PROP) else None
    return owner if isinstance(owner, bpy.types.Object) else obj


def _selected(context) -> list:
    view_layer = context.view_layer
    out = []
    for o in view_layer.objects:
        try:
            if o.select_get(view_layer=view_layer):
                out.append(o)
        except RuntimeError:
            continue
    return out


def targets(context, name: str, want) -> list:
    """Objects an operator works on: the one named ``name``; else the active object and the
    selected objects for which ``want(obj)`` is true (markers stand for their owner), the
    active one first, the others by name."""
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise BakeInputError(f"No object named '{name}': check the name "
                                 "(bpy.data.objects) or leave it empty for the selection")
        return [obj]
    active = owner_of(target_object(context, ""))
    others = []
    for o in _selected(context):
        o = owner_of(o)
        if o is not None and o != active and o not in others and want(o):
            others.append(o)
    others.sort(key=lambda o: o.name)
    if active is not None and others and active.type != 'MESH' and not want(active):
        active = None                  # e.g. a camera left active: bake the selection
    return ([active] if active is not None else []) + others


# --------------------------------------------------------------------------- Ctrl-C

@contextlib.contextmanager
def sigint_deferred():
    """Hold back Ctrl-C (SIGINT) while the results are written, so a write is never half
    done; a Ctrl-C that came in is raised as KeyboardInterrupt afterwards. Does nothing off
    the main thread or when Python does not own the SIGINT handler."""
    received = []
    old = None
    if threading.current_thread() is threading.main_thread():
        try:
            current = signal.getsignal(signal.SIGINT)
            if current is not None:
                old = signal.signal(signal.SIGINT, lambda *_: received.append(True))
        except (ValueError, OSError, TypeError):
            old = None
    try:
        yield received
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)
    if received:
        raise KeyboardInterrupt


# --------------------------------------------------------------------------- the job

class _Gate:
    """Lets the worker thread read Blender data only while the main thread waits for it."""

    def __init__(self, threaded: bool):
        self.threaded = threaded
        self._request = threading.Event()
        self._granted = threading.Event()
        self._released = threading.Event()
        self._inside = False

    @contextlib.contextmanager
    def open(self):
        """Worker side: wait for the main thread, read Blender data, ``leave`` (or exit)."""
        if self.threaded:
            self._released.clear()
            self._granted.clear()
            self._request.set()
            self._granted.wait()
            self._inside = True
        try:
            yield self
        finally:
            self.leave()

    def leave(self) -> None:
        if self._inside:
            self._inside = False
            self._request.clear()
            self._released.set()

    def serve(self) -> None:
        """Main-thread side: if the worker asks, let it in and wait until it leaves."""
        if self._request.is_set():
            self._granted.set()
            self._released.wait()


def _named(name: str, err: Exception) -> BakeInputError:
    """The error as a BakeInputError whose message names the object."""
    text = str(err)
    return BakeInputError(text if f"'{name}'" in text else f"'{name}': {text}")


class _Item:
    def __init__(self, obj, inputs):
        self.name = obj.name
        self.was_baked = bool(obj.elastic_anim.bake.baked)
        self.inputs = inputs
        self.result = None
        self.squash = None


class BakeJob:
    """Bake of several objects: ``prepare`` (main thread), ``compute``, ``commit`` (main)."""

    def __init__(self, names: list[str]):
        self.names = list(names)
        self.items: list[_Item] = []
        self.warnings: list[str] = []
        self.gate = _Gate(threaded=False)
        self.seconds = 0.0
        self._started = time.perf_counter()

    def prepare(self, context) -> None:
        """Read and check every object. Raises BakeInputError / ElasticAnimError naming it."""
        for name in self.names:
            obj = bpy.data.objects.get(name)
            try:
                inputs = pipeline.gather(context, obj, self.warnings)
            except pipeline.MeshInputError:
                raise
            except (ElasticAnimError, BakeInputError) as err:
                raise _named(name, err) from None
            self.items.append(_Item(obj, inputs))

    def compute(self, progress) -> None:
        """The engine for every object (nothing is written; CancelledError stops it)."""
        progress(GATHER_SHARE)
        n = max(len(self.items), 1)
        span = (1.0 - GATHER_SHARE - WRITE_SHARE) / n
        for i, item in enumerate(self.items):
            base = GATHER_SHARE + i * span
            with self.gate.open():
                obj = bpy.data.objects.get(item.name)
                split = shape_keys.progress_split(obj)
            try:
                item.result = pipeline.simulate(item.inputs,
                                                progress.sub(base, base + span * split))
            except ElasticAnimError as err:
                if isinstance(err, CancelledError):
                    raise
                raise _named(item.name, err) from None
            if progress.cancelled:     # asked during the engine's last step
                raise CancelledError("bake cancelled")
            with self.gate.open() as gate:
                obj = bpy.data.objects.get(item.name)
                stage = shape_keys.stage(progress, base + span * split, base + span)

                def squash_progress(fraction, _stage=stage, _gate=gate):
                    _gate.leave()          # the squash reads Blender data before its first call
                    return _stage(fraction)
                try:
                    item.squash = shape_keys.compute(obj, item.inputs, item.result,
                                                     squash_progress)
                except (ElasticAnimError, BakeInputError) as err:
                    if isinstance(err, CancelledError):
                        raise
                    raise _named(item.name, err) from None
            if progress.cancelled:
                raise CancelledError("bake cancelled")

    def commit(self) -> None:
        """Write every object; on failure take back what was written, then re-raise."""
        for item in self.items:
            obj = bpy.data.objects.get(item.name)
            if obj is None or obj.elastic_anim.bake.baked != item.was_baked:
                raise BakeInputError(f"'{item.name}' was deleted or changed while it was "
                                     "being baked; bake again")
        before = {kind: {idb.as_pointer() for idb in getattr(bpy.data, kind)}
                  for kind in ("actions", "objects", "curves", "collections")}
        snapshots = {item.name: state.ObjectSnapshot(bpy.data.objects[item.name])
                     for item in self.items}
        written = []
        interrupted = False
        try:
            with sigint_deferred() as received:
                for item in self.items:
                    obj = bpy.data.objects[item.name]
                    written.append(item.name)
                    pipeline.write(obj, item.inputs, item.result)
                    shape_keys.write(obj, item.inputs, item.squash)
                    obj.elastic_anim.bake.seconds = time.perf_counter() - self._started
                interrupted = bool(received)
                received.clear()       # complete: keep it, raise the Ctrl-C afterwards
        except BaseException:
            self.rollback(written, snapshots, before)
            raise
        self.seconds = time.perf_counter() - self._started
        if interrupted:
            raise KeyboardInterrupt

    def rollback(self, written: list, snapshots: dict, before: dict) -> None:
        """Take back a failed commit (first bakes exactly; a rebake is cleared)."""
        for name in written:
            obj = bpy.data.objects.get(name)
            if obj is None:
                continue
            try:
                clear_object(obj)
                snap = snapshots[name]
                if not snap.was_live:
                    snap.restore(obj)
            except Exception as err:      # keep taking back the others
                print(f"elastic_anim: could not take back the bake of '{name}': {err}")
        for kind, pointers in before.items():
            coll = getattr(bpy.data, kind)
            for idb in list(coll):
                if idb.as_pointer() not in pointers:
                    with contextlib.suppress(ReferenceError, RuntimeError):
                        coll.remove(idb)

    def summary(self) -> str:
        if len(self.items) == 1:
            obj = bpy.data.objects[self.items[0].name]
            return (f"Baked {len(self.items[0].inputs.frames)} frames, "
                    f"{obj.elastic_anim.bake.contacts} contacts in {self.seconds:.2f} s"
                    f"{shape_keys.summary(obj)}")
        parts = []
        for item in self.items:
            obj = bpy.data.objects[item.name]
            parts.append(f"'{item.name}' {len(item.inputs.frames)} frames, "
                         f"{obj.elastic_anim.bake.contacts} contacts{shape_keys.summary(obj)}")
        return f"Baked {len(self.items)} objects in {self.seconds:.2f} s: " + "; ".join(parts)


def clear_object(obj) -> bool:
    """Remove the bake of ``obj`` (markers, shape keys, action); True if there was one."""
    removed = markers.remove_all(obj)      # marker Empties, path curves (ours only)
    markers.forget(obj)
    removed = shape_keys.clear(obj) or removed   # EA shape keys, their action (ours only)
    live = state.restore(obj)
    state.reset_record(obj)
    return bool(live or removed)


def _bakeable(obj) -> bool:
    return bool(obj.elastic_anim.enabled)


class ELASTIC_ANIM_OT_bake(bpy.types.Operator):
    """Simulate the bounce of the active object and of every selected enabled object, and bake it onto keyframes (Esc cancels)"""

    bl_idname = "elastic_anim.bake"
    bl_label = "Bake Elastic Bounce"
    bl_options = {'REGISTER', 'UNDO'}

    object_name: StringProperty(
        name="Object", default="", options={'SKIP_SAVE'},
        description="Object to bake (empty: the active object and the selected objects with "
                    "Elastic Anim enabled)")

    # No poll: a script may name an object with no active one; execute checks and reports.

    def _job(self, context):
        objs = targets(context, self.object_name, _bakeable)
        if not objs:
            raise BakeInputError("Nothing to bake: select a closed mesh object (e.g. Add > "
                                 "Mesh > Ico Sphere) and make it active")
        job = BakeJob([o.name for o in objs])
        job.prepare(context)
        return job

    def _done(self, job) -> set:
        for w in job.warnings:
            self.report({'WARNING'}, w)
        self.report({'INFO'}, job.summary())
        return {'FINISHED'}

    def execute(self, context):
        progress = Progress(context)
        try:
            job = self._job(context)
            job.compute(progress)
            job.commit()
            progress(1.0)
        except CancelledError:
            self.report({'WARNING'}, "Bake cancelled; nothing was changed")
            return {'CANCELLED'}
        except (ElasticAnimError, BakeInputError) as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        except KeyboardInterrupt:
            print("elastic_anim: bake interrupted (Ctrl-C)", flush=True)
            raise
        finally:
            progress.end()
        return self._done(job)

    # ------------------------------------------------------------------ modal (UI, Esc)

    def invoke(self, context, event):
        if not has_window(context):
            return self.execute(context)
        try:
            job = self._job(context)
        except (ElasticAnimError, BakeInputError) as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self._job_ = job
        job.gate = _Gate(threaded=True)
        self._progress = Progress(context, threaded=True)
        self._error = None
        self._thread = threading.Thread(target=self._work, name="elastic_anim bake",
                                        daemon=True)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        self._status(context, "Elastic bake: 0% (Esc to cancel)")
        self._thread.start()
        return {'RUNNING_MODAL'}

    def _work(self):
        try:
            self._job_.compute(self._progress)
        except BaseException as err:          # handed to the main thread
            self._error = err

    @staticmethod
    def _status(context, text):
        with contextlib.suppress(AttributeError, TypeError, RuntimeError):
            context.workspace.status_text_set(text)

    def _stop(self, context):
        """Wait for the worker (serving its reads of Blender data) and tidy up."""
        while self._thread.is_alive():
            self._job_.gate.serve()
            self._thread.join(0.02)
        with contextlib.suppress(Exception):
            context.window_manager.event_timer_remove(self._timer)
        self._progress.end()
        self._status(context, None)

    def modal(self, context, event):
        if event.type == 'ESC' and event.value == 'PRESS':
            self._progress.cancelled = True
            self._status(context, "Elastic bake: cancelling...")
        if event.type == 'TIMER':
            self._job_.gate.serve()
            self._progress.show()
            if not self._progress.cancelled:
                self._status(context, f"Elastic bake: {int(100 * self._progress.fraction)}% "
                                      "(Esc to cancel)")
            if not self._thread.is_alive():
                return self._finish(context)
        return {'RUNNING_MODAL'}                # nothing else runs while the bake does

    def _finish(self, context):
        self._stop(context)
        err = self._error
        if isinstance(err, CancelledError) or (err is None and self._progress.cancelled):
            self.report({'WARNING'}, "Bake cancelled; nothing was changed")
            return {'CANCELLED'}
        if isinstance(err, (ElasticAnimError, BakeInputError)):
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        if err is not None:
            self.report({'ERROR'}, f"Bake failed, nothing was changed: {err!r}")
            return {'CANCELLED'}
        try:
            self._job_.commit()
        except (ElasticAnimError, BakeInputError) as error:
            self.report({'ERROR'}, str(error))
            return {'CANCELLED'}
        except Exception as error:           # taken back by commit; say so, do not crash
            self.report({'ERROR'}, f"Bake failed, nothing was changed: {error!r}")
            return {'CANCELLED'}
        return self._done(self._job_)

    def cancel(self, context):
        """Blender ends the modal operator (e.g. a file is loaded): stop the worker."""
        self._progress.cancelled = True
        self._stop(context)


def _clearable(obj) -> bool:
    record = obj.elastic_anim.bake
    return bool(record.baked or record.action_name or record.shape_action_name)


class ELASTIC_ANIM_OT_clear_bake(bpy.types.Operator):
    """Remove the bake of the active object and of every selected baked object, and give them back their previous action, rotation mode and transform"""

    bl_idname = "elastic_anim.clear_bake"
    bl_label = "Clear Elastic Bake"
    bl_options = {'REGISTER', 'UNDO'}

    object_name: StringProperty(
        name="Object", default="", options={'SKIP_SAVE'},
        description="Object to clear (empty: the active object and the selected baked "
                    "objects)")

    def execute(self, context):
        try:
            objs = targets(context, self.object_name, _clearable)
        except BakeInputError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        if not objs:
            self.report({'ERROR'}, "Nothing to clear: select the baked object")
            return {'CANCELLED'}
        linked = [o.name for o in objs if o.library is not None]
        if linked:
            self.report({'ERROR'}, f"'{linked[0]}' is linked from a library and cannot be "
                                   "changed here: make it local first (Object > Relations > "
                                   "Make Local)")
            return {'CANCELLED'}
        cleared = [o.name for o in objs if clear_object(o)]
        if len(objs) == 1:
            name = objs[0].name
            self.report({'INFO'}, f"Cleared the bake of '{name}'" if cleared
                        else f"'{name}' has no bake to clear")
        elif cleared:
            self.report({'INFO'}, f"Cleared the bake of {len(cleared)} objects: "
                                  + ", ".join(f"'{n}'" for n in cleared))
        else:
            self.report({'INFO'}, "None of the selected objects has a bake to clear")
        return {'FINISHED'}


CLASSES = (ELASTIC_ANIM_OT_bake, ELASTIC_ANIM_OT_clear_bake)
