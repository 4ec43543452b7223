# SPDX-License-Identifier: GPL-3.0-or-later
"""``elastic_anim.bake``: simulate, squash and write, as one undo step (Esc cancels).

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
import threading

import bpy

from ...elastic_anim.errors import CancelledError, ElasticAnimError
from ...ui import idnames
from ..gather.errors import BakeInputError
from ..progress import Progress, has_window
from ..selection import object_name_property, targets
from .job import BakeJob
from .threads import Gate


def _bakeable(obj) -> bool:
    return bool(obj.elastic_anim.enabled)


class ELASTIC_ANIM_OT_bake(bpy.types.Operator):
    """Simulate the bounce of the active object and of every selected enabled object, and bake it onto keyframes (Esc cancels)"""  # noqa: E501 (Blender shows the docstring as one tooltip)

    bl_idname = idnames.BAKE
    bl_label = "Bake Elastic Bounce"
    bl_options = {'REGISTER', 'UNDO'}

    object_name: object_name_property(
        "Object to bake (empty: the active object and the selected objects with "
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
            job.run(progress)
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
        job.gate = Gate(threaded=True)
        self._progress = Progress(context, threaded=True)
        self._error = None
        self.worker = threading.Thread(target=self._work, name="elastic_anim bake",
                                        daemon=True)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        self._status(context, "Elastic bake: 0% (Esc to cancel)")
        self.worker.start()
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
        while self.worker.is_alive():
            self._job_.gate.serve()
            self.worker.join(0.02)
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
            if not self.worker.is_alive():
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


CLASSES = (ELASTIC_ANIM_OT_bake,)
