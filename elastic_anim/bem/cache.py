"""Cache of the free-body compliance: in-memory LRU plus optional .npz files on disk.

A file ``<key>.npz`` holds ``version`` (int), ``key`` (str) and ``compliance_t`` ((3n, 3n)
float64, the transposed compliance for E = 1 Pa). The key is the SHA-256 of the format
version, Poisson's ratio, the quadrature settings and the bytes of the proxy vertices
(float64) and faces (int64).
Files that cannot be read, are of another version, key or shape, or hold non-finite values
are ignored and rewritten. Files are written atomically (temporary file + rename).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from collections import OrderedDict
from typing import Callable

import numpy as np

from . import assembly

FORMAT_VERSION = 1
MEMORY_ENTRIES = 4
MEMORY_BYTES = 1 << 30          # the newest entry is always kept, even if larger
_memory: "OrderedDict[str, np.ndarray]" = OrderedDict()


def cache_key(vertices: np.ndarray, faces: np.ndarray, poisson_ratio: float) -> str:
    """Hex SHA-256 of (format version, nu, quadrature settings, vertices (n, 3) float64,
    faces (F, 3) int64)."""
    h = hashlib.sha256()
    h.update(b"elastic_anim.bem.compliance")
    h.update(np.int64(FORMAT_VERSION).tobytes())
    h.update(np.float64(poisson_ratio).tobytes())
    h.update(repr(assembly.settings()).encode())
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    h.update(np.int64(v.shape[0]).tobytes())
    h.update(v.tobytes())
    h.update(np.int64(f.shape[0]).tobytes())
    h.update(f.tobytes())
    return h.hexdigest()


def _read(path: str, key: str, size: int) -> np.ndarray | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            if int(data["version"]) != FORMAT_VERSION or str(data["key"]) != key:
                return None
            arr = np.ascontiguousarray(data["compliance_t"], dtype=np.float64)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    if arr.shape != (size, size) or not np.all(np.isfinite(arr)):
        return None
    return arr


def _write(path: str, key: str, arr: np.ndarray) -> None:
    """Write atomically; a cache that cannot be written is skipped (the result stays valid)."""
    folder = os.path.dirname(path)
    tmp = None
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, version=np.int64(FORMAT_VERSION), key=np.str_(key), compliance_t=arr)
        os.replace(tmp, path)
    except OSError:
        if tmp is not None and os.path.exists(tmp):
            os.remove(tmp)


def cached_compliance(key: str, size: int, compute: Callable[[], np.ndarray],
                      cache_dir: str | os.PathLike | None) -> tuple[np.ndarray, str]:
    """The (size, size) array for ``key``: from memory, from ``cache_dir``, or ``compute()``.

    Returns (read-only array, source) with source one of "memory", "disk", "computed".
    """
    if key in _memory and _memory[key].shape == (size, size):
        _memory.move_to_end(key)
        return _memory[key], "memory"
    arr, source = None, "computed"
    path = None
    if cache_dir is not None:
        path = os.path.join(os.fspath(cache_dir), f"{key}.npz")
        if os.path.exists(path):
            arr = _read(path, key, size)
            source = "disk" if arr is not None else source
    if arr is None:
        arr = np.ascontiguousarray(compute(), dtype=np.float64)
        if path is not None:
            _write(path, key, arr)
    arr.flags.writeable = False
    _memory[key] = arr
    while len(_memory) > 1 and (len(_memory) > MEMORY_ENTRIES or
                                sum(a.nbytes for a in _memory.values()) > MEMORY_BYTES):
        _memory.popitem(last=False)
    return arr, source


def clear_memory_cache() -> None:
    """Forget the in-memory entries (disk files stay)."""
    _memory.clear()
