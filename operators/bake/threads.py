# SPDX-License-Identifier: GPL-3.0-or-later
"""Threads and signals of a bake: Ctrl-C held back while writing, the worker's gate."""

from __future__ import annotations

import contextlib
import signal
import threading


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


class Gate:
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
