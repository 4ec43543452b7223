"""numba, where it is installed: the engine's compiled loops (``dynamics.clip_kernels``,
``dynamics.rigid_kernel``, ``bem.far_kernel``) are compiled with ``compile_kernel``.

numba is optional. The extension bundles it where a wheel exists (Linux x64, Windows x64,
macOS arm64); a plain install can leave it out, and ``ELASTIC_ANIM_NO_JIT=1`` in the
environment turns it off. Where ``ENABLED`` is False the callers keep their numpy code.
Compiled code is cached on disk next to the source files, or in numba's user cache folder
where that is read-only, so only the first run on a machine compiles.
"""

from __future__ import annotations

import glob
import hashlib
import os
import sys

#: Set (to anything but "" or "0") to keep the numpy loops even where numba is installed.
DISABLE_ENV = "ELASTIC_ANIM_NO_JIT"


def _numba():
    """The numba module, or None (not installed, or turned off by ``DISABLE_ENV``)."""
    if os.environ.get(DISABLE_ENV, "") not in ("", "0"):
        return None
    try:
        import numba
    except ImportError:
        return None
    return numba


def compile_kernel(function, inline: bool = False):
    """``function`` compiled lazily (at its first call) with IEEE arithmetic (no fastmath)
    and numpy's error model (no Python division checks), cached on disk where numba finds
    a writable cache folder. ``inline``: a small helper written into each compiled caller
    (its arrays then stay in registers there). Only where ``ENABLED``."""
    options = {"nogil": True, "error_model": "numpy"}
    if inline:
        options["inline"] = "always"
    try:
        return _jit.njit(cache=True, **options)(function)
    except RuntimeError:        # no writable cache folder: compile in every process
        return _jit.njit(cache=False, **options)(function)


def skip_blas_probe() -> None:
    """Spare a short process numba's BLAS probe: at its first compile or cache load numba
    imports all of ``scipy.linalg`` (0.12-0.25 s here) only to learn whether ``np.dot`` can
    use BLAS inside ``np.correlate`` / ``np.convolve``. No kernel here calls a BLAS routine,
    so the probe is answered "no BLAS" once, and numba's own check is put back for any later
    caller. For the command line's own process only: in Blender other add-ons share numba.
    A no-op where numba is off, already probed, or laid out differently."""
    if not ENABLED or "numba.np.arraymath" in sys.modules:
        return
    try:
        from numba.np import linalg
        check = linalg.ensure_blas
    except (ImportError, AttributeError):
        return

    def no_blas():
        linalg.ensure_blas = check
        raise ImportError("no BLAS routine is compiled in this process")

    linalg.ensure_blas = no_blas


#: The package's folders whose modules hold compiled kernels (numba caches each module's
#: kernels in the folder's ``__pycache__``).
KERNEL_FOLDERS = ("dynamics", "bem")
#: The digest of those folders' sources the caches were compiled from (``drop_stale_caches``).
DIGEST_FILE = "kernels.digest"


def drop_stale_caches(package: str) -> bool:
    """Remove the numba caches of the kernel folders under ``package`` (a folder path) when
    any of their sources changed since the caches were written; True if it removed any.

    numba checks a cached kernel against its own source file's time stamp and size only,
    yet a kernel carries the machine code of the kernels it calls from other files: after a
    callee alone changed, the caller's old code (old callee included) would load. So one
    digest of all the folders' sources is kept beside the caches, and where it differs
    their numba files (``*.nbi``, ``*.nbc``: numba's caches of this package's modules, no
    other file) are removed before any kernel loads. Nothing happens where the folders are
    read-only (numba then caches in its user folder: a new install is a new path there)."""
    digest = hashlib.blake2b(digest_size=16)
    sources = sorted(p for folder in KERNEL_FOLDERS for p in glob.glob(os.path.join(package, folder, "*.py")))
    for path in [os.path.join(package, "jit.py"), *sources]:
        with open(path, "rb") as fh:
            digest.update(os.path.relpath(path, package).encode() + b"\0" + fh.read())
    stamp = os.path.join(package, "__pycache__", DIGEST_FILE)
    try:
        with open(stamp) as fh:
            if fh.read() == digest.hexdigest():
                return False
    except OSError:
        pass
    stale = [p for folder in KERNEL_FOLDERS for ext in ("nbi", "nbc")
             for p in glob.glob(os.path.join(package, folder, "__pycache__", f"*.{ext}"))]
    try:
        for path in stale:
            os.remove(path)
        os.makedirs(os.path.dirname(stamp), exist_ok=True)
        with open(stamp, "w") as fh:
            fh.write(digest.hexdigest())
    except OSError:
        return False
    return bool(stale)


#: [load every compiled loop at the first contact] (``loads_ahead``).
_AHEAD = [True]


def load_on_first_use() -> None:
    """For a short process without a drag (the command line): each compiled loop loads
    where it is first called, instead of all of them at the first contact
    (``rigid_kernel.warm_up``, ~10 ms a loop, some a run never calls)."""
    _AHEAD[0] = False


def loads_ahead() -> bool:
    """Whether the first contact loads every compiled loop (so that in Blender no load or
    compile lands in the middle of a drag): True unless ``load_on_first_use`` was called."""
    return _AHEAD[0]


_jit = _numba()
#: numba is importable and not turned off.
ENABLED = _jit is not None
if ENABLED:
    drop_stale_caches(os.path.dirname(os.path.abspath(__file__)))
