# SPDX-License-Identifier: GPL-3.0-or-later
"""Progress reporting: the window manager's progress when there is a window, else the console."""

from __future__ import annotations

import bpy


class Progress:
    """Reports a fraction in [0, 1]; usable as the engine's ``progress`` callback.

    With a window it drives ``window_manager.progress_begin/update/end``; in background mode
    it prints ``elastic_anim: bake 40%`` lines every ``step`` percent. Calling the object
    returns ``self.cancelled`` (True asks the engine to stop).
    """

    def __init__(self, context, label: str = "bake", step: int = 10):
        self.label = label
        self.step = step
        self.cancelled = False
        self._last = -1
        self._wm = None
        if context.window is not None and not bpy.app.background:
            self._wm = context.window_manager
            self._wm.progress_begin(0, 100)

    def __call__(self, fraction: float) -> bool:
        percent = int(round(100 * min(max(float(fraction), 0.0), 1.0)))
        if self._wm is not None:
            self._wm.progress_update(percent)
        elif percent >= self._last + self.step or (percent == 100 and self._last < 100):
            self._last = percent - percent % self.step if percent < 100 else 100
            print(f"elastic_anim: {self.label} {self._last}%", flush=True)
        return self.cancelled

    def sub(self, start: float, end: float):
        """A callback mapping [0, 1] onto [start, end] of this progress."""
        return lambda f: self(start + (end - start) * float(f))

    def end(self) -> None:
        if self._wm is not None:
            self._wm.progress_end()
            self._wm = None
