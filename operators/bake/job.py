# SPDX-License-Identifier: GPL-3.0-or-later
"""The bake of several objects as one job, in three phases (see ``bake.operator``).

``BakeJob.prepare`` reads and checks every object, ``compute`` runs the engine for all of them
under one progress (in a worker thread for the modal bake, reading Blender data only while the
main thread waits at the ``threads.Gate``), ``commit`` writes them all with Ctrl-C held back
and takes back what was written if a write fails (``rollback``). ``run`` (the synchronous
bake) interleaves the two: an object baked for the first time is written as soon as it is
computed and its results dropped, so a bake of many objects holds one object's results at a
time; a later failure, cancel or Ctrl-C takes back every object already written (rebakes are
computed last and held, see ``run``).
"""

from __future__ import annotations

import contextlib
import time

import bpy

from ...elastic_anim.errors import CancelledError, ElasticAnimError, ParameterError, SimulationError
from ...elastic_anim.limits import BYTES_PER_STEP, check_bounces
from ...ui.preferences import budgets
from .. import pipeline
from ..gather import checks
from ..gather import inputs as gather_inputs
from ..gather.errors import BakeInputError, MeshInputError
from ..markers import objects as markers
from ..markers import segments as marker_segments
from ..squash import ahead as squash_ahead
from ..squash import compute as squash
from ..squash import keys as shape_keys
from . import record
from .rollback import ObjectSnapshot
from .threads import Gate, sigint_deferred
from .watchdog import Watchdog, budget_message

#: Share of the progress for reading the inputs / writing the results.
GATHER_SHARE = 0.02
WRITE_SHARE = 0.03


# --------------------------------------------------------------------------- the job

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


def within(callback, started: float, limit: float):
    """The progress ``callback`` that first raises SimulationError once ``limit`` s (0: no
    limit) of wall clock have passed since ``started`` (a ``time.perf_counter()``)."""
    def timed(fraction):
        if limit and time.perf_counter() - started > limit:
            raise SimulationError(budget_message(limit))
        return callback(fraction)
    return timed


def bounce_steps(obj, inputs) -> float:
    """The estimated steps of the bounces of ``obj`` (``limits.check_bounces``: more contacts
    or steps than the limits raise BakeInputError, with the command line's message)."""
    try:
        return check_bounces(inputs.body.mass, inputs.body.bounding_radius,
                             [inputs.contact, *inputs.segments], inputs.air_drag, inputs.duration,
                             (inputs.gravity, inputs.body.center_of_mass, inputs.velocity),
                             [(inputs.plane_point, inputs.plane_normal)],
                             names={"duration": "Frame range"})
    except ParameterError as err:
        raise BakeInputError(f"'{obj.name}': {err}: set it under Elastic in the sidebar") from None


class BakeJob:
    """Bake of several objects: ``prepare`` (main thread), ``compute``, ``commit`` (main)."""

    def __init__(self, names: list[str]):
        self.names = list(names)
        self.items: list[_Item] = []
        self.warnings: list[str] = []
        self.gate = Gate(threaded=False)
        self.seconds = 0.0
        self.time_limit = 0.0
        self._started = time.perf_counter()
        self._snapshots = None
        self._before = None
        self._written: list[str] = []
        self._interrupted = False

    def prepare(self, context) -> None:
        """Read and check every object, and its estimated cost against the budgets.
        Raises BakeInputError / ElasticAnimError naming it."""
        self.time_limit, memory_limit = budgets()
        need = 0.0
        for name in self.names:
            obj = bpy.data.objects.get(name)
            try:
                inputs = gather_inputs.gather(context, obj, self.warnings)
            except MeshInputError:
                raise
            except (ElasticAnimError, BakeInputError) as err:
                raise _named(name, err) from None
            need += checks.check_cost(obj, inputs, memory_limit)
            need += bounce_steps(obj, inputs) * BYTES_PER_STEP
            self.items.append(_Item(obj, inputs))
        checks.check_total_memory(len(self.items), need, memory_limit)

    def compute(self, progress, deliver=None) -> None:
        """The engine for every object; CancelledError stops it, and so does the time budget
        (``within`` between phases, the ``Watchdog`` inside one, synchronous bakes only). Each computed item is handed
        to ``deliver`` (``write_item``) at once; without it, all are held for ``commit``."""
        progress(GATHER_SHARE)
        n = max(len(self.items), 1)
        span = (1.0 - GATHER_SHARE - WRITE_SHARE) / n
        # Not in the modal bake's worker: an exception between its Gate requests and their
        # release would leave the main thread waiting (Esc and ``within`` still stop it).
        watchdog = Watchdog(0.0 if self.gate.threaded else self.time_limit, self._started)
        order = sorted(self.items, key=lambda it: it.was_baked) if deliver else self.items
        for i, item in enumerate(order):      # first bakes first (see ``run``)
            watchdog.arm()
            try:
                self._compute_item(item, progress, GATHER_SHARE + i * span, span)
            finally:
                watchdog.disarm()
            if deliver is not None:
                deliver(item)

    def _compute_item(self, item, progress, base: float, span: float) -> None:
        """Rigid motion, then the squash, of one object over progress ``base`` .. ``+ span``
        (the squash's precompute started with the rigid motion, see ``squash.ahead``)."""
        with self.gate.open():
            obj = bpy.data.objects.get(item.name)
            split = squash.progress_split(obj)
            # the squash's proxy and assembly, in a thread while the rigid motion is computed
            ahead = squash_ahead.start(obj, item.inputs)
        try:
            self._simulate_item(item, progress, base, span * split)
            self._squash_item(item, progress, base + span * split, base + span, ahead)
        finally:
            if ahead is not None:
                ahead.cancel()     # nothing if it was used; stops it if the bake failed

    def _simulate_item(self, item, progress, base: float, span: float) -> None:
        """The rigid motion of one object over progress ``base`` .. ``+ span``."""
        try:
            item.result = pipeline.simulate(item.inputs, within(
                progress.sub(base, base + span), self._started, self.time_limit))
        except ElasticAnimError as err:
            if isinstance(err, CancelledError):
                raise
            raise _named(item.name, err) from None
        if progress.cancelled:     # asked during the engine's last step
            raise CancelledError("bake cancelled")

    def _squash_item(self, item, progress, start: float, end: float, ahead) -> None:
        """The squash of one object over progress ``start`` .. ``end`` (``ahead``: its
        precompute started with the bake, or None)."""
        with self.gate.open() as gate:
            obj = bpy.data.objects.get(item.name)
            stage = progress.stage(start, end, "squash")

            def squash_progress(fraction, _stage=stage, _gate=gate):
                _gate.leave()          # the squash reads Blender data before its first call
                return within(_stage, self._started, self.time_limit)(fraction)
            try:
                item.squash = squash.compute(obj, item.inputs, item.result, squash_progress, ahead)
            except (ElasticAnimError, BakeInputError) as err:
                if isinstance(err, CancelledError):
                    raise
                raise _named(item.name, err) from None
        if progress.cancelled:
            raise CancelledError("bake cancelled")

    def run(self, progress) -> None:
        """``compute`` and write object by object (main thread). A first bake is written as
        soon as it is computed and its results dropped, so those hold one object's results
        at a time; a failure, cancel or Ctrl-C later takes them back exactly. A rebake's
        write replaces the earlier bake, which a take-back cannot restore: rebakes are
        computed last and held, and written once nothing can fail but the writes
        (as ``commit`` does)."""
        self.begin_writes()
        try:
            self.compute(progress, deliver=self.write_first_bake)
            for item in self.items:
                if item.name not in self._written:
                    self.write_item(item)
        except BaseException:
            self.take_back()
            raise
        self.finish_writes()

    def write_first_bake(self, item) -> None:
        """``write_item`` for an object baked for the first time; a rebake waits."""
        if not item.was_baked:
            self.write_item(item)

    def commit(self) -> None:
        """Write every computed object not yet written (``compute`` without ``deliver``);
        on failure take back what was written, then re-raise."""
        self.begin_writes()
        try:
            for item in self.items:
                if item.name not in self._written:
                    self.write_item(item)
        except BaseException:
            self.take_back()
            raise
        self.finish_writes()

    def begin_writes(self) -> None:
        """Check that no object was deleted or rebaked meanwhile, and take the snapshots the
        take-back needs (once, before the first write)."""
        for item in self.items:
            obj = bpy.data.objects.get(item.name)
            if obj is None or obj.elastic_anim.bake.baked != item.was_baked:
                raise BakeInputError(f"'{item.name}' was deleted or changed while it was "
                                     "being baked; bake again")
        if self._snapshots is None:
            self._before = {kind: {idb.as_pointer() for idb in getattr(bpy.data, kind)}
                            for kind in ("actions", "objects", "curves", "collections")}
            self._snapshots = {item.name: ObjectSnapshot(bpy.data.objects[item.name])
                               for item in self.items}

    def write_item(self, item) -> None:
        """Write one computed object (main thread), Ctrl-C held back, and drop its results.
        A Ctrl-C during the write of the last object keeps the bake (it is complete) and is
        raised by ``finish_writes``; during an earlier one it is raised here."""
        obj = bpy.data.objects.get(item.name)
        if obj is None:
            raise BakeInputError(f"'{item.name}' was deleted while it was being baked; bake again")
        self._written.append(item.name)
        with sigint_deferred() as received:
            pipeline.write(obj, item.inputs, item.result)
            shape_keys.write(obj, item.inputs, item.squash)
            obj.elastic_anim.bake.seconds = time.perf_counter() - self._started
            item.result = item.squash = None
            if len(self._written) == len(self.items):
                self._interrupted = bool(received)
                received.clear()       # complete: keep it, raise the Ctrl-C afterwards

    def finish_writes(self) -> None:
        self.seconds = time.perf_counter() - self._started
        if self._interrupted:
            raise KeyboardInterrupt

    def take_back(self) -> None:
        """Take back every object written so far (nothing if none was)."""
        if self._written:
            self.rollback(self._written, self._snapshots, self._before)
            self._written = []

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
    marker_segments.forget(obj)
    removed = shape_keys.clear(obj) or removed   # EA shape keys, their action (ours only)
    live = record.restore(obj)
    record.reset_record(obj)
    return bool(live or removed)
