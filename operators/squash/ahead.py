# SPDX-License-Identifier: GPL-3.0-or-later
"""The squash's precompute, started in a thread as the bake begins.

A first bake's squash needs the proxy (decimation), its interpolation matrix and the BEM
assembly before any contact frame can be solved, and none of them depend on the motion.
``start`` (main thread, reading Blender data) hands them to one worker thread before the rigid
simulation starts, and ``compute`` takes them (``SquashAhead.result``) once it has ended: on
two cores the rigid simulation runs while the proxy is built, instead of before it.

The LU factorisation stays with the bake's own thread, after the rigid phase: OpenBLAS's
thread count is one setting for the whole process, the rigid phase holds it at one
(``elastic_anim.blas``), and a factorisation run with another count sums in another order
(other bits). The assembly here does no large BLAS work.

The worker touches no Blender data. A bake that fails or is cancelled calls ``cancel``: the
worker stops after its current stage and its result is dropped. Results are the same bit for
bit as a squash built in the bake's thread (the same calls on the same inputs).
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout

from ...elastic_anim.errors import CancelledError, ElasticAnimError
from ..gather.errors import BakeInputError
from . import compute, disk_cache

#: Seconds between checks for a cancel (and the time budget) while the bake waits for it.
POLL_SECONDS = 0.02

_pool: dict = {"executor": None}


def _executor() -> ThreadPoolExecutor:
    """The one worker thread (created at first use; precomputes run one after another)."""
    if _pool["executor"] is None:
        _pool["executor"] = ThreadPoolExecutor(max_workers=1, thread_name_prefix="elastic_anim_squash")
    return _pool["executor"]


def shutdown() -> None:
    """Drop the worker (the extension is unregistered); a precompute under way finishes its
    current stage on its own."""
    executor, _pool["executor"] = _pool["executor"], None
    if executor is not None:
        executor.shutdown(wait=False, cancel_futures=True)


class SquashAhead:
    """A squash precompute under way for one ``compute`` key (``compute._memo``)."""

    def __init__(self, memo: tuple, future: Future, stop: threading.Event):
        self.memo = memo
        self._future = future
        self._stop = stop

    def cancel(self) -> None:
        """Stop the worker after its current stage; its result will not be used."""
        self._stop.set()
        self._future.cancel()

    def result(self, memo: tuple, poll=None):
        """(``Squash``, proxy-ready ``perf_counter`` time, seconds waited) when ``memo`` is
        the key this was started for, else None (and it is cancelled). Re-raises what the
        precompute raised (the error the bake's own thread would have raised). ``poll``:
        called every ``POLL_SECONDS`` while waiting; True cancels (CancelledError)."""
        if memo != self.memo:
            self.cancel()
            return None
        waited = time.perf_counter()
        while True:
            try:
                squash, proxy_ready = self._future.result(timeout=POLL_SECONDS)
                if squash is None:          # stopped by ``cancel`` before it began
                    return None
                return squash, proxy_ready, time.perf_counter() - waited
            except FutureTimeout:
                # a short wait, not one long one: the bake's time budget is raised in this
                # thread between bytecodes, and Esc is seen through ``poll``
                if poll is not None and poll():
                    self.cancel()
                    raise CancelledError("squash cancelled") from None


def _build(body, youngs: float, nu: float, budget: int, folder, render, stop: threading.Event):
    """Worker: the ``Squash`` (proxy, interpolation matrix) and its BEM assembly."""
    if stop.is_set():
        return None, 0.0
    squash, proxy_ready = compute.new_squash(body, youngs, nu, budget, folder, render,
                                             defer_factors=True)
    if not stop.is_set():
        squash.deformer.assemble()
    return squash, proxy_ready


def start(obj, inputs) -> SquashAhead | None:
    """Start the squash precompute of ``obj`` for a bake of ``inputs`` (main thread: reads the
    mesh and settings). None when there is nothing to precompute: Deform off, the squash in
    memory already, or an input ``compute`` will refuse (it raises the error then, in its
    place in the bake)."""
    if not obj.elastic_anim.deform:
        return None
    try:
        body, youngs, nu, budget, render = compute.squash_inputs(obj, inputs)
    except (BakeInputError, ElasticAnimError):
        return None
    memo = compute.squash_memo(body, youngs, nu, budget, render)
    if compute.in_memory(memo):
        return None
    stop = threading.Event()
    future = _executor().submit(_build, body, youngs, nu, budget, disk_cache.cache_folder(),
                                render, stop)
    return SquashAhead(memo, future, stop)
