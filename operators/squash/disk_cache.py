# SPDX-License-Identifier: GPL-3.0-or-later
"""The BEM cache folder on disk (proxies and compliances as ``.npz``), kept under a budget."""

from __future__ import annotations

import os
import tempfile

import bpy

#: The on-disk cache is pruned to this many bytes (oldest files first); also the memory
#: budget of the ``Squash`` objects kept by ``squash.compute``.
CACHE_BYTES = 1 << 30


def cache_folder() -> str | None:
    """The BEM cache folder (created; None if nothing is writable): the extension's user
    folder ``<user>/extensions/.user/<repo>/elastic_anim/cache`` (under
    ``BLENDER_USER_RESOURCES`` when set), else ``<tmp>/elastic_anim``."""
    package = __package__.rsplit(".", 2)[0]     # the extension: <...>.elastic_anim
    candidates = []
    try:
        candidates.append(bpy.utils.extension_path_user(package, path="cache", create=True))
    except (ValueError, AttributeError, OSError, RuntimeError, TypeError):
        pass
    candidates.append(os.path.join(tempfile.gettempdir(), "elastic_anim"))
    for path in candidates:
        try:
            os.makedirs(path, exist_ok=True)
            if os.access(path, os.W_OK):
                return path
        except OSError:
            continue
    return None


def prune_cache(folder: str | None, budget: int = CACHE_BYTES) -> None:
    """Delete the oldest ``.npz`` files of ``folder`` beyond ``budget`` bytes (newest kept)."""
    if not folder:
        return
    try:
        entries = [e for e in os.scandir(folder) if e.is_file() and e.name.endswith(".npz")]
        entries.sort(key=lambda e: e.stat().st_mtime, reverse=True)
        total = 0
        for i, e in enumerate(entries):
            total += e.stat().st_size
            if total > budget and i > 0:
                os.remove(e.path)
    except OSError:
        pass
