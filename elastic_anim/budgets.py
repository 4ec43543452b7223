"""The caller's wall-clock and memory budgets of a run (``budget``), and their defaults.

``budget`` is the CLI's ``--time-limit`` / ``--memory-limit`` (Blender's add-on preferences
give the same numbers to the bake); ``memory_limit()`` is the memory budget that
``limits``' estimates are compared with. A budget never changes what a run computes, only
whether it may run. Re-exported by ``limits``.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import threading
import time
import warnings

from .errors import SimulationError

#: Default wall-clock budget of a run (s) and memory budget (bytes) beyond what the program
#: holds when the run starts: a 2-core / 24 GB machine stays usable for others.
DEFAULT_TIME_LIMIT = 600.0
GB = 1024 ** 3
DEFAULT_MEMORY_LIMIT = 4 * GB

#: The address-space cap of ``budget`` leaves at least this much (bytes) above what the
#: process maps when the run starts: libraries loaded later (trimesh, scipy) and thread stacks
#: map memory too, and a C library denied it may crash instead of raising MemoryError.
ADDRESS_HEADROOM = GB // 2


def size_text(n_bytes: float) -> str:
    """``n_bytes`` as a short human size (MB below a GB, else GB)."""
    return f"{n_bytes / GB:.3g} GB" if n_bytes >= GB else f"{n_bytes / 1024 ** 2:.3g} MB"


class _Active:
    """The budgets in force (set by ``budget``): the memory budget (bytes) the estimates are
    compared with, and the time budget (s) with the ``time.perf_counter`` reading it ends at."""

    memory_limit = DEFAULT_MEMORY_LIMIT
    time_limit = math.inf
    ends_at = math.inf


def memory_limit() -> float:
    """The memory budget (bytes) in force: ``budget``'s, else ``DEFAULT_MEMORY_LIMIT``."""
    return _Active.memory_limit


# ---------------------------------------------------------------- budgets
def _statm_bytes() -> int:
    """Virtual memory (bytes) the process maps now (0 where /proc is missing)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as fh:
            return int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def _time_up_error(limit: float) -> SimulationError:
    return SimulationError(f"the run took longer than the {limit:.3g} s time budget "
                           f"(--time-limit): shorten the duration, lower fps or kappa, or "
                           f"raise the time limit")


def _time_up(limit: float):
    def handler(signum, frame):
        raise _time_up_error(limit)
    return handler


def check_time() -> None:
    """Raise the time budget's SimulationError once it is spent (a no-op outside ``budget``).

    The engine's loops call this between steps. The alarm alone is not enough: Python prints
    and drops an exception raised inside a finaliser (``__del__``), and numba's compiler frees
    its objects that way, so an alarm that lands there would let the run go on to the end.
    """
    if time.perf_counter() > _Active.ends_at:
        raise _time_up_error(_Active.time_limit)


@contextlib.contextmanager
def budget(time_limit: float | None = DEFAULT_TIME_LIMIT,
           memory_limit: float | None = DEFAULT_MEMORY_LIMIT):
    """Run the block within ``time_limit`` s of wall clock and ``memory_limit`` bytes of
    memory for the whole process (None or 0: no limit of that kind).

    The time limit is a SIGALRM timer (main thread, POSIX only), and the deadline that
    ``check_time`` (called by the engine's loops, in any thread) compares the clock with.
    The memory limit is the budget the estimates are checked against, and RLIMIT_AS (Linux): the address space is
    capped at the limit, but never below what the process maps now plus
    ``ADDRESS_HEADROOM``. Exceeding either raises ``SimulationError``; both are restored when
    the block ends. numpy's RuntimeWarnings (overflow, invalid value) are silenced inside: a
    command line run says one line on stderr, and every result is checked to be finite.
    """
    saved = _Active.memory_limit, _Active.time_limit, _Active.ends_at
    _Active.memory_limit = memory_limit or math.inf
    ends_at = time.perf_counter() + time_limit if time_limit else math.inf
    if ends_at < _Active.ends_at:               # a nested budget keeps the earlier deadline
        _Active.time_limit, _Active.ends_at = time_limit, ends_at
    restore = []
    main = threading.current_thread() is threading.main_thread()
    if time_limit and main and hasattr(signal, "setitimer"):
        old = signal.signal(signal.SIGALRM, _time_up(time_limit))
        signal.setitimer(signal.ITIMER_REAL, time_limit)
        restore.append(lambda: (signal.setitimer(signal.ITIMER_REAL, 0), signal.signal(signal.SIGALRM, old)))
    if memory_limit and _statm_bytes():
        import resource  # POSIX only: imported where it is used
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        cap = int(max(memory_limit, _statm_bytes() + ADDRESS_HEADROOM))
        if hard == resource.RLIM_INFINITY or cap < hard:
            resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
            restore.append(lambda: resource.setrlimit(resource.RLIMIT_AS, (soft, hard)))
    quiet = warnings.catch_warnings()
    quiet.__enter__()
    warnings.simplefilter("ignore", RuntimeWarning)
    restore.append(lambda: quiet.__exit__(None, None, None))
    try:
        yield
    except MemoryError:
        raise SimulationError(f"the run needed more than the {size_text(memory_limit or 0)} "
                              f"memory budget (--memory-limit): lower fps, the duration or "
                              f"the mesh resolution, or raise the memory limit") from None
    finally:
        for undo in reversed(restore):
            undo()
        _Active.memory_limit, _Active.time_limit, _Active.ends_at = saved


def add_budget_arguments(parser) -> None:
    """``--time-limit SECONDS`` and ``--memory-limit GB`` on an argparse (sub)parser."""
    parser.add_argument("--time-limit", type=float, default=DEFAULT_TIME_LIMIT, metavar="S",
                        help=f"wall-clock budget in seconds (default {DEFAULT_TIME_LIMIT:g}; 0: none)")
    parser.add_argument("--memory-limit", type=float, default=DEFAULT_MEMORY_LIMIT / GB, metavar="GB",
                        help=f"memory budget in GB (default {DEFAULT_MEMORY_LIMIT / GB:g}; 0: none)")


def budget_of(args):
    """``budget`` for parsed ``--time-limit`` / ``--memory-limit`` arguments."""
    return budget(args.time_limit, args.memory_limit * GB)


__all__ = ["ADDRESS_HEADROOM", "DEFAULT_MEMORY_LIMIT", "DEFAULT_TIME_LIMIT", "GB", "add_budget_arguments",
           "budget", "budget_of", "check_time", "memory_limit", "size_text"]
