"""Caches of the free-body compliance and of the BEM proxy: in-memory LRUs plus optional
.npz files on disk (``allow_pickle=False``).

Proxies: ``proxy-<key>.npz`` holds ``version``, ``key``, ``vertices`` (p, 3) and ``faces``
(q, 3), keyed by the SHA-256 of the render mesh bytes and the node budget.

A file ``<key>.npz`` holds ``version`` (int), ``key`` (str), ``nodes`` ((k,) int64) and
``rows`` ((k, 3, 3n) float64): the row blocks of the transposed compliance (E = 1 Pa) of the
nodes computed so far (:class:`.compliance.Compliance`; the file is rewritten when more are
computed). The key is the SHA-256 of the format version, Poisson's ratio, the quadrature
settings and the bytes of the proxy vertices (float64) and faces (int64).
Files that cannot be read, are of another version, key or shape, or hold non-finite values
are ignored and rewritten. Files are written atomically (temporary file + rename).

A compliance file is written by one background thread (``_RowWriter``), so the squash that
solved new rows does not wait for ~10 MB to reach the disk (30 ms here at 800 nodes, more on
a slow disk): rows once known never change, so the writer reads them from the live
``Compliance`` while the squash goes on; a newer request for the same file replaces one not
started yet. ``flush_writes`` waits for every pending write; this module calls it before it
reads a compliance file or forgets its memory, and the interpreter's exit waits for it too.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import threading
import zipfile
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np

from . import assembly
from .compliance import Compliance
from .memory import lazy_zeros

#: 2: compliances of faceted bodies with tractions that jump across sharp edges (entries of
#: version 1 are recomputed); 3: the row blocks computed so far, not the whole matrix
FORMAT_VERSION = 3
MEMORY_ENTRIES = 4
MEMORY_BYTES = 1 << 30          # the newest entry is always kept, even if larger
_memory: "OrderedDict[str, Compliance]" = OrderedDict()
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


class _RowWriter:
    """Writes the known row blocks of compliances to their files in one worker thread
    (non-daemon: the interpreter's exit waits for it). ``submit`` takes the nodes known now
    (the rows themselves are read in the worker: known rows never change)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._pending: dict = {}        # path -> (key, compliance, nodes) not started yet
        self._futures: list = []
        self._pool = None

    def submit(self, path: str, key: str, comp: Compliance) -> None:
        nodes = np.flatnonzero(comp.known).astype(np.int64)
        with self._lock:
            queued = path in self._pending
            self._pending[path] = (key, comp, nodes)
            if queued:                  # the job queued for this file writes the newest nodes
                return
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="elastic_anim-cache")
            self._futures = [f for f in self._futures if not f.done()]
            self._futures.append(self._pool.submit(self._run, path))

    def _run(self, path: str) -> None:
        with self._lock:
            key, comp, nodes = self._pending.pop(path)
        _write(path, key, nodes=nodes, rows=comp.rows[nodes])

    def flush(self) -> None:
        """Wait until every write submitted so far is on disk."""
        with self._lock:
            futures = list(self._futures)
        for future in futures:
            future.result()


_ROW_WRITER = _RowWriter()


def flush_writes() -> None:
    """Wait for the compliance files still being written in the background."""
    _ROW_WRITER.flush()


def cached_compliance(key: str, n: int, factors: Callable,
                      cache_dir: str | os.PathLike | None, eager: bool = True
                      ) -> tuple[Compliance, str]:
    """The :class:`.compliance.Compliance` of ``n`` nodes for ``key``: from memory, from
    ``cache_dir`` (the row blocks computed before; the others from ``factors()`` when
    needed), or new (``factors()``, the assembly and LU, called at once; with ``eager``
    False at the first row needed, as for the others).

    Returns (compliance, source) with source one of "memory", "disk", "computed". New row
    blocks are written to ``cache_dir`` as they are computed.
    """
    hit = _memory.get(key)
    if hit is not None and hit.n == n:
        _memory.move_to_end(key)
        return hit, "memory"
    path = os.path.join(os.fspath(cache_dir), f"{key}.npz") if cache_dir is not None else None
    rows = known = None
    if path is not None:
        flush_writes()                  # the file as this process last wrote it
    if path is not None and os.path.exists(path):
        data = _read(path, key, ("nodes", "rows"))
        if data is not None:
            nodes, block = data["nodes"], data["rows"]
            if (nodes.ndim == 1 and nodes.dtype.kind == "i" and len(nodes) == len(np.unique(nodes))
                    and block.shape == (len(nodes), 3, 3 * n)
                    and (len(nodes) == 0 or (nodes.min() >= 0 and nodes.max() < n))
                    and np.all(np.isfinite(block))):
                rows, known = lazy_zeros((n, 3, 3 * n)), np.zeros(n, dtype=bool)
                rows[nodes], known[nodes] = block, True
    source = "disk" if rows is not None else "computed"

    def write(comp: Compliance) -> None:
        _ROW_WRITER.submit(path, key, comp)

    comp = Compliance(n, factors, rows, known, write if path is not None else None)
    if source == "computed" and eager:
        comp.factors()                # the assembly and LU belong to the precompute
    _memory[key] = comp
    _trim_memory()
    return comp, source


def _trim_memory() -> None:
    """Keep ``MEMORY_ENTRIES`` compliances within ``MEMORY_BYTES``: the factors (LU and G,
    twice the full matrix) of the older ones go first, then the oldest entries; the newest
    stays whole, however large."""
    def over() -> bool:
        return sum(c.nbytes for c in _memory.values()) > MEMORY_BYTES

    while len(_memory) > MEMORY_ENTRIES:
        _memory.popitem(last=False)
    for older in list(_memory.values())[:-1]:
        if not over():
            return
        older.drop_factors()
    while len(_memory) > 1 and over():
        _memory.popitem(last=False)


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
    """Forget the in-memory entries (compliances and proxies; disk files stay, every pending
    write finished)."""
    flush_writes()
    _memory.clear()
    _proxy_memory.clear()
