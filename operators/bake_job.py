# SPDX-License-Identifier: GPL-3.0-or-later
"""The bake of several objects as one job, in three phases (see ``operators/bake.py``).

``BakeJob.prepare`` reads and checks every object, ``compute`` runs the engine for all of them
under one progress (in a worker thread for the modal bake, reading Blender data only while the
main thread waits at the ``_Gate``), ``commit`` writes them all with Ctrl-C held back and takes
back what was written if a write fails.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time

import bpy

from ..elastic_anim.errors import CancelledError, ElasticAnimError
from . import markers, pipeline, shape_keys, state
from .collider import BakeInputError

#: Share of the progress for reading the inputs / writing the results.
GATHER_SHARE = 0.02
WRITE_SHARE = 0.03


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
                stage = progress.stage(base + span * split, base + span, "squash")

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
