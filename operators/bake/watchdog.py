# SPDX-License-Identifier: GPL-3.0-or-later
"""The bake's time budget inside one long engine call.

``job.within`` checks the budget whenever the engine reports progress, and the engine reports
once per flight or contact phase; one phase (a body resting on its floor for the whole frame
range) can run far longer than the budget. ``Watchdog`` arms a timer thread that raises the
budget's ``SimulationError`` in the thread that armed it once the budget is spent
(CPython's ``PyThreadState_SetAsyncExc``: it is raised at that thread's next bytecode, so a
numpy call under way finishes first).

``BakeJob.compute`` arms it in synchronous bakes (scripts, ``blender -b``, the farm), only
while the engine computes, never while Blender data is written: ``disarm``
(before every write) stops the timer and clears an exception that was set but not yet raised;
after it returns, none can arrive.
"""

from __future__ import annotations

import ctypes
import sys
import threading
import time

from ...elastic_anim.errors import SimulationError

#: On Python 3.13 (Blender 5.1 and later) the asynchronous exception escaped a handler that
#: caught it (seen in the Blender 5.2 and 5.3 tests), so there the budget is checked between
#: phases only, as in the modal bake.
ASYNC_RAISE_SAFE = sys.version_info < (3, 13)


def budget_message(limit: float) -> str:
    """The one message of a bake over its time budget of ``limit`` s."""
    return (f"the bake took longer than the {limit:g} s time budget (Time Limit in the "
            "add-on's preferences): shorten the frame range, lower the stiffness or raise the "
            "time limit")


def _raise_in(thread_id: int, error_type) -> None:
    """Raise ``error_type`` in thread ``thread_id`` at its next bytecode (None: clear)."""
    ctypes.pythonapi.PyThreadState_SetAsyncExc(
        ctypes.c_ulong(thread_id), ctypes.py_object(error_type) if error_type else None)


class Watchdog:
    """The budget of ``limit`` s (0: none) counted from ``started`` (``time.perf_counter()``)."""

    def __init__(self, limit: float, started: float):
        self.limit = limit
        self.started = started
        message = budget_message(limit)

        class TimeBudgetError(SimulationError):
            def __init__(self, *args):
                super().__init__(*(args or (message,)))
        self.error_type = TimeBudgetError
        self._lock = threading.Lock()
        self._armed = False
        self._thread = None
        self._timer = None

    def arm(self) -> None:
        """Start counting for the calling thread (the rest of the budget)."""
        if not self.limit or not ASYNC_RAISE_SAFE:
            return
        remaining = max(self.limit - (time.perf_counter() - self.started), 0.0)
        with self._lock:
            self._thread = threading.get_ident()
            self._armed = True
        self._timer = threading.Timer(remaining, self._fire)
        self._timer.daemon = True
        self._timer.start()

    def _fire(self) -> None:
        with self._lock:
            if self._armed:
                self._armed = False
                _raise_in(self._thread, self.error_type)

    def disarm(self) -> None:
        """Stop counting; no budget exception reaches the thread after this returns."""
        if self._timer is None:
            return
        with self._lock:
            self._armed = False
            self._timer.cancel()
            _raise_in(self._thread, None)
        self._timer = None


__all__ = ["Watchdog", "budget_message"]
