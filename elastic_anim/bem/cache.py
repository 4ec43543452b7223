"""Caches of the free-body compliance and of the BEM proxy: in-memory LRUs plus optional
.npz files on disk (``allow_pickle=False``).

Proxies: ``proxy-<key>.npz`` holds ``version``, ``key``, ``vertices`` (p, 3) and ``faces``
(q, 3), keyed by the SHA-256 of the render mesh bytes and the node budget.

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

#: 2: compliances of faceted bodies with tractions that jump across sharp edges (entries of
#: version 1 are recomputed)
FORMAT_VERSION = 2
MEMORY_ENTRIES = 4
MEMORY_BYTES = 1 << 30          # the newest entry is always kept, even if larger
_memory: "OrderedDict[str, np.ndarray]" = OrderedDict()
PROXY_MEMORY_ENTRIES = 8
_proxy_memory: "OrderedDict[str, tuple[np.ndarray, np.ndarray]]" = OrderedDict()


def compliance_key(vertices: np.ndarray, faces: np.ndarray, poisson_ratio: float) -> str:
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


def _read(path: str, key: str, names: tuple) -> dict | None:
    """The arrays ``names`` of the file at ``path`` if it is of this format and ``key``."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if int(data["version"]) != FORMAT_VERSION or str(data["key"]) != key:
                return None
            return {name: np.asarray(data[name]) for name in names}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None


def _write(path: str, key: str, **arrays) -> None:
    """Write atomically; a cache that cannot be written is skipped (the result stays valid)."""
    folder = os.path.dirname(path)
    tmp = None
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, version=np.int64(FORMAT_VERSION), key=np.str_(key), **arrays)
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
            data = _read(path, key, ("compliance_t",))
            if data is not None:
                arr = np.ascontiguousarray(data["compliance_t"], dtype=np.float64)
                if arr.shape != (size, size) or not np.all(np.isfinite(arr)):
                    arr = None
            source = "disk" if arr is not None else source
    if arr is None:
        arr = np.ascontiguousarray(compute(), dtype=np.float64)
        if path is not None:
            _write(path, key, compliance_t=arr)
    arr.flags.writeable = False
    _memory[key] = arr
    while len(_memory) > 1 and (len(_memory) > MEMORY_ENTRIES or
                                sum(a.nbytes for a in _memory.values()) > MEMORY_BYTES):
        _memory.popitem(last=False)
    return arr, source


def proxy_key(vertices: np.ndarray, faces: np.ndarray, budget: int) -> str:
    """Hex SHA-256 of (format, node budget, render vertices (n, 3) float64, faces (F, 3) int64)."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    h = hashlib.sha256(b"elastic_anim.proxy")
    for part in (np.int64(FORMAT_VERSION), np.int64(budget), np.int64(len(v)), v,
                 np.int64(len(f)), f):
        h.update(part.tobytes())
    return h.hexdigest()


def cached_proxy(vertices: np.ndarray, faces: np.ndarray, budget: int,
                 build: Callable, cache_dir: str | os.PathLike | None) -> tuple[np.ndarray, np.ndarray]:
    """``build(vertices, faces, budget)`` (the proxy (p, 3), (q, 3)), remembered in memory and
    as ``proxy-<key>.npz`` in ``cache_dir``, keyed by the exact bytes of the mesh and budget."""
    key = proxy_key(vertices, faces, budget)
    if key in _proxy_memory:
        _proxy_memory.move_to_end(key)
        return _proxy_memory[key]
    path = os.path.join(os.fspath(cache_dir), f"proxy-{key}.npz") if cache_dir else None
    proxy = None
    if path is not None and os.path.isfile(path):
        data = _read(path, key, ("vertices", "faces"))
        if data is not None:
            pv = np.asarray(data["vertices"], dtype=np.float64)
            pf = np.asarray(data["faces"], dtype=np.int64)
            if (pv.ndim == pf.ndim == 2 and pv.shape[1] == pf.shape[1] == 3 and pf.size
                    and np.all(np.isfinite(pv)) and 0 <= pf.min() and pf.max() < len(pv)):
                proxy = (pv, pf)
    if proxy is None:
        pv, pf = build(vertices, faces, budget)
        proxy = (np.asarray(pv, dtype=np.float64), np.asarray(pf, dtype=np.int64))
        if path is not None:
            _write(path, key, vertices=proxy[0], faces=proxy[1])
    _proxy_memory[key] = proxy
    while len(_proxy_memory) > PROXY_MEMORY_ENTRIES:
        _proxy_memory.popitem(last=False)
    return proxy


def clear_memory_cache() -> None:
    """Forget the in-memory entries (compliances and proxies; disk files stay)."""
    _memory.clear()
    _proxy_memory.clear()
