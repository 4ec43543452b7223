"""Prepared clip data of rest meshes, kept by content for the next simulation of the body.

Each simulation builds a ``penetration.ClippingMesh`` of the body; its per-face constants
(``FaceSet``), face blocks and, for a large mesh, its ``FaceTree`` depend only on the rest
vertices and faces. A rebake after a kappa, R or friction change (or a refit's runs) asks
for the same mesh again: measured 0.7-1.1 s of preparation for a 196608-face body and
44 ms for a 20480-face ball, against a digest of the arrays' bytes (22 ms and 1 ms). The
last ``CACHED_MESHES`` meshes are kept (a FaceTree of 2e5 faces holds ~40 MB); the arrays
are private read-only copies, so a caller changing its own arrays later changes nothing here.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import numpy as np

from .clip_faces import FaceBlocks, FaceSet
from .clip_tree import FaceTree

#: How many prepared meshes are kept (least recently used dropped first).
CACHED_MESHES = 2

_cache: OrderedDict = OrderedDict()


class PreparedMesh:
    """A rest mesh's clip data: ``vertices`` (n,3) m and ``faces`` (F,3) (read-only copies),
    ``tree`` (a ``FaceTree``, or None) and, for a mesh without a tree, ``face_set`` and
    ``blocks`` (both built on first use)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, tree: bool):
        self.vertices, self.faces = vertices, faces
        self._face_set = self._blocks = None
        # A tree mesh needs its face constants only to build the tree (they are ~60 MB for
        # 2e5 faces), so they are not kept.
        self.tree = FaceTree(FaceSet(vertices, faces)) if tree else None

    @property
    def face_set(self) -> FaceSet:
        if self._face_set is None:
            self._face_set = FaceSet(self.vertices, self.faces)
        return self._face_set

    @property
    def blocks(self) -> FaceBlocks:
        if self._blocks is None:
            self._blocks = FaceBlocks(self.vertices, self.faces)
        return self._blocks


def prepared(vertices: np.ndarray, faces: np.ndarray, tree: bool) -> PreparedMesh:
    """The ``PreparedMesh`` of float64 vertices (n,3) and int64 faces (F,3), with a
    ``FaceTree`` when ``tree``: built once, then found by the arrays' content."""
    digest = hashlib.blake2b(vertices.tobytes(), digest_size=16)
    digest.update(faces.tobytes())
    key = (vertices.shape, faces.shape, bool(tree), digest.digest())
    hit = _cache.get(key)
    if hit is not None:
        _cache.move_to_end(key)
        return hit
    v, f = np.array(vertices, dtype=np.float64), np.array(faces, dtype=np.int64)
    v.flags.writeable = f.flags.writeable = False
    hit = _cache[key] = PreparedMesh(v, f, tree)
    while len(_cache) > CACHED_MESHES:
        _cache.popitem(last=False)
    return hit


def clear() -> None:
    """Forget every prepared mesh (frees their memory)."""
    _cache.clear()
