"""How many threads numpy's and scipy's BLAS may use for each kind of engine work.

OpenBLAS (the BLAS of numpy's and scipy's wheels, and of Blender's numpy) splits any
product above a few thousand elements over all its threads. The engine's hot loops are tens
of thousands of such mid-sized products (a clip is a handful of (F,12) matrix-vector
products, F ~ 10^3-10^4): there the threads' wake-up costs more than the work, and on a busy
machine (a render, other bakes) a product waits for a thread the scheduler has not run yet.
Measured on this project's 2-core machine shared with other jobs (1 vs 2 threads, min of
3): under load ~7 a (7400,)x(7400,12) product 14 vs 78 us and a 1874-face band clip 0.09 vs
0.84 ms; under load ~2.5 (bench/bench_blas.py) an LU solve of 300 unknowns 1.0 vs 2.5 ms,
of 2400 unknowns 221 vs 460 ms, a (2400,2400)x(2400,400) product 94 vs 78 ms. So
``SMALL_WORK_THREADS`` is 1 around the rigid phase's clips. Large dense work (the BEM
compliance) is left at the library's own count: only the product gained from 2 threads
here, and an idle many-core machine (an artist's, where the bake is the only work) was not
available to measure; bench/bench_blas.py measures both cases on the machine at hand.

The counts are set through threadpoolctl (bundled with the extension) for the duration of a
``with Threads(n):`` block and put back after it (cost about 2 us). Without threadpoolctl
nothing is changed: the engine computes the same numbers (to rounding: a split product sums
in another order), only slower on a busy machine.
"""

from __future__ import annotations

import functools
import sys

#: BLAS threads for the per-step work of the rigid phase (its clips): one (the products are
#: too small to split; see the module docstring for the measurement).
SMALL_WORK_THREADS = 1

#: The loaded libraries, the module count they were found at, whether threadpoolctl is
#: missing, and the thread cap of the innermost ``Threads`` block that set one (None: none).
_state = {"libraries": None, "count": -1, "missing": False, "cap": None}


def _libraries() -> list:
    """The loaded BLAS libraries' controllers (threadpoolctl), [] without threadpoolctl.

    Found again when the number of loaded shared libraries of BLAS kind may have grown
    (scipy brings its own OpenBLAS when scipy.linalg is first imported)."""
    if _state["missing"]:
        return []
    try:
        import threadpoolctl
    except ImportError:         # not bundled (a plain engine install): change nothing
        _state["missing"] = True
        return []
    # Rescan only when new modules were imported since the last scan (a cheap proxy for a
    # newly loaded BLAS library).
    count = len(sys.modules)
    if _state["libraries"] is None or count != _state["count"]:
        try:
            found = threadpoolctl.ThreadpoolController().select(user_api="blas").lib_controllers
        except Exception:   # noqa: BLE001 - an unknown platform's loader: change nothing
            found = []
        _state["libraries"], _state["count"] = list(found), count
    return _state["libraries"]


class Threads:
    """``with Threads(n):`` BLAS uses at most ``n`` threads inside the block (None: unchanged),
    the previous counts restored after it; ``exact``: exactly ``n``, also inside a block
    that set fewer (a factorisation's bits depend on its thread count, so dense work that
    must give the same bits wherever it is called from sets its own). A class, not a
    generator: it wraps calls of ~0.1 ms in the hot loop, so its own cost (~2 us) matters."""

    __slots__ = ("n", "exact", "changed", "outer")

    def __init__(self, n: int | None, exact: bool = False):
        self.n = n
        self.exact = exact
        self.changed = []
        self.outer = None

    def __enter__(self):
        # Inside a block that already holds BLAS to n threads or fewer there is nothing to
        # do: the hot loop's nested calls (a clip inside a capped simulation) skip asking
        # every library for its count (~2 us a call, tens of thousands of calls a refit).
        if self.n is None or (not self.exact and _state["cap"] is not None
                              and _state["cap"] <= self.n):
            return self
        for lib in _libraries():
            count = lib.get_num_threads()
            if count is not None and (count > self.n or (self.exact and count != self.n)):
                lib.set_num_threads(self.n)
                self.changed.append((lib, count))
        self.outer, _state["cap"] = _state["cap"], self.n
        self.changed.append(None)           # marks that this block set the cap
        return self

    def __exit__(self, *exc):
        if self.changed:
            for item in self.changed[:-1]:
                item[0].set_num_threads(item[1])
            _state["cap"] = self.outer
        self.changed = []
        return False


def limited(n: int | None, exact: bool = False):
    """Decorator: the function runs inside ``Threads(n, exact)``."""
    def wrap(fn):
        @functools.wraps(fn)
        def inner(*args, **kwargs):
            with Threads(n, exact):
                return fn(*args, **kwargs)
        return inner
    return wrap


def info() -> list[dict]:
    """Each loaded BLAS library's name, version and current thread count (for benchmarks)."""
    return [{"library": lib.internal_api, "version": lib.version, "threads": lib.get_num_threads()}
            for lib in _libraries()]
