"""Run the command line in a child process under hard limits, and say whether it integrated.

``run_cli(argv)`` starts ``python cli_runner.py MARKER argv...`` with RLIMIT_AS (the memory
cap, bytes) set in the child and a wall-clock ``timeout`` (s) after which the child is
killed; it returns the exit code, stderr, seconds, the child's own peak resident memory
(bytes: its ``VmHWM``, written at exit; ``os.wait4``'s ru_maxrss where it wrote none, e.g.
killed: that figure also counts the parent's resident memory at the fork, which the child
shares until it execs) and whether the engine reached the integrator (a flight or
contact phase was computed: the child writes MARKER then).

As a script it installs that marker hook on ``BounceModel`` and runs ``elastic_anim.cli``.
"""

from __future__ import annotations

import atexit
import dataclasses
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
#: Hard limits of one example: wall clock (s) and address space (bytes).
HARD_SECONDS = 10.0
HARD_MEMORY = 1024 ** 3
#: The child's peak memory file, next to its marker.
HWM_SUFFIX = ".hwm"


@dataclasses.dataclass
class Outcome:
    rc: int
    stderr: str
    seconds: float
    peak_bytes: int
    reached: bool
    killed: bool


def run_cli(argv, timeout: float = HARD_SECONDS, memory: int = HARD_MEMORY) -> Outcome:
    """``python -m elastic_anim *argv`` in a child under the hard limits (see module doc)."""
    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))

    with tempfile.TemporaryDirectory() as tmp:
        marker = os.path.join(tmp, "reached")
        err_path = os.path.join(tmp, "stderr")
        env = {**os.environ, "PYTHONPATH": ROOT, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        with open(err_path, "w") as err:
            t0 = time.perf_counter()
            child = subprocess.Popen([sys.executable, __file__, marker, *argv], cwd=ROOT, env=env,
                                     stdout=subprocess.DEVNULL, stderr=err, preexec_fn=cap)
            killed = threading.Event()

            def kill():
                killed.set()
                child.kill()
            timer = threading.Timer(timeout, kill)
            timer.start()
            try:
                _, status, usage = os.wait4(child.pid, 0)
            finally:
                timer.cancel()
            child.returncode = os.waitstatus_to_exitcode(status)
            seconds = time.perf_counter() - t0
        with open(err_path) as err:
            stderr = err.read()
        peak = usage.ru_maxrss * 1024
        if os.path.exists(marker + HWM_SUFFIX):
            with open(marker + HWM_SUFFIX) as fh:
                peak = int(fh.read())
        return Outcome(child.returncode, stderr, seconds, peak, os.path.exists(marker), killed.is_set())


def _install_marker(path: str) -> None:
    """Write ``path`` the first time a BounceModel computes a flight or contact phase."""
    from elastic_anim.dynamics import BounceModel

    def wrap(name):
        inner = getattr(BounceModel, name)

        def marked(self, *args, **kwargs):
            if not os.path.exists(path):
                open(path, "w").close()
            return inner(self, *args, **kwargs)
        setattr(BounceModel, name, marked)

    for name in ("contact", "contact_batch", "next_contact", "flight"):
        wrap(name)


def _report_peak(path: str) -> None:
    """At exit, write this process's own peak resident memory (bytes, /proc's VmHWM) to
    ``path`` (Linux; elsewhere nothing, and the parent keeps ru_maxrss)."""
    def write():
        try:
            with open("/proc/self/status") as fh:
                kb = next(int(line.split()[1]) for line in fh if line.startswith("VmHWM:"))
        except (OSError, StopIteration, ValueError):
            return
        with open(path, "w") as fh:
            fh.write(str(kb * 1024))
    atexit.register(write)


if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    _report_peak(sys.argv[1] + HWM_SUFFIX)
    _install_marker(sys.argv[1])
    from elastic_anim.cli import main
    sys.exit(main(sys.argv[2:]))
