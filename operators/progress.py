# SPDX-License-Identifier: GPL-3.0-or-later
"""Progress reporting: the window manager's progress when there is a window, else the console.

``Progress`` is the engine's ``progress`` callback: it returns ``cancelled`` (True makes the
engine raise ``CancelledError``). A multi-object bake gives every object a stage
(``sub(start, end)``); the fraction shown is always that of the whole operator.

``threaded=True`` is for the modal bake (``operators.bake``): the callback is then called from
the worker thread and must not touch Blender, so it only stores the fraction; the modal
operator's timer shows it (``show()``) from the main thread.
"""

from __future__ import annotations

import bpy


def has_window(context) -> bool:
    """True with a real window (never in background mode: the bpy module has a fake one)."""
    return (not bpy.app.background and getattr(context, "window", None) is not None
            and getattr(context, "window_manager", None) is not None)


class ConsoleLines:
    """Prints ``elastic_anim: <label> N%`` each time a fraction passes another ``step`` percent
    (and once at 100 %)."""

    def __init__(self, label: str, step: int = 10, last: int | None = None):
        self.label, self.step = label, step
        self._last = -step if last is None else last

    def __call__(self, fraction: float) -> None:
        percent = int(round(100 * min(max(float(fraction), 0.0), 1.0)))
        if percent >= self._last + self.step or (percent == 100 and self._last < 100):
            self._last = percent - percent % self.step if percent < 100 else 100
            print(f"elastic_anim: {self.label} {self._last}%", flush=True)


class Progress:
    """Reports a fraction in [0, 1]; usable as the engine's ``progress`` callback.

    With a window it drives ``window_manager.progress_begin/update/end``; in background mode
    it prints ``elastic_anim: bake 40%`` lines every ``step`` percent. Calling the object
    returns ``self.cancelled`` (True asks the engine to stop); ``calls`` counts the calls.
    """

    def __init__(self, context, label: str = "bake", step: int = 10, threaded: bool = False):
        self.label = label
        self.step = step
        self.cancelled = False
        self.fraction = 0.0
        self.calls = 0
        self.threaded = threaded
        self._console = ConsoleLines(label, step, last=-1)
        self._wm = None
        if has_window(context):
            self._wm = context.window_manager
            self._wm.progress_begin(0, 100)

    def __call__(self, fraction: float) -> bool:
        self.calls += 1
        self.fraction = min(max(float(fraction), 0.0), 1.0)
        if not self.threaded:
            self.show()
        return self.cancelled

    def show(self) -> None:
        """Display the current fraction (main thread only)."""
        if self._wm is not None:
            self._wm.progress_update(int(round(100 * self.fraction)))
        else:
            self._console(self.fraction)

    def sub(self, start: float, end: float):
        """A callback mapping [0, 1] onto [start, end] of this progress."""
        return lambda f: self(start + (end - start) * float(f))

    def stage(self, start: float, end: float, label: str, step: int = 10):
        """Like :meth:`sub`, and without a window it also prints ``elastic_anim: <label> 40%``
        lines of the stage's own fraction every ``step`` percent (e.g. the squash of a bake)."""
        console = ConsoleLines(label, step) if self._wm is None else None

        def callback(fraction: float) -> bool:
            fraction = min(max(float(fraction), 0.0), 1.0)
            if console is not None:
                console(fraction)
            return bool(self(start + (end - start) * fraction))

        return callback

    def end(self) -> None:
        if self._wm is not None:
            self._wm.progress_end()
            self._wm = None
