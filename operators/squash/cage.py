# SPDX-License-Identifier: GPL-3.0-or-later
"""The storage cage of a Compact squash: geometry only (numpy, no Blender data).

The cage is the BEM proxy refined by 1-to-4 subdivision, its nodes laid onto the user's
mesh (each node moves to its closest point on it). A node then has barycentric weights on
the mesh's triangles, so the squash of the mesh (its offsets, clamp onto the floor included)
is sampled at the cage nodes exactly where they sit, and Blender's Surface Deform carries the
cage's shape back to every vertex. Why refined: the BEM proxy itself (a few hundred nodes)
misses the contact rim by ~1-2e-3 of the body size (see bench/bench_storage.py); refining
twice brings it under 1e-3 on meshes large enough to profit from a cage at all.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp

from ...elastic_anim.bem import interpolation_matrix

#: a cage larger than this share of the mesh's vertices saves too little: Frames instead
MAX_CAGE_SHARE = 0.25
#: at most this many 1-to-4 refinements of the BEM proxy (each multiplies the nodes by ~4)
MAX_LEVELS = 2
#: fewer refinements than this miss the contact rim (the unrefined proxy: ~1.5e-3 of the
#: body size): the mesh is then too small for a cage, Frames instead
MIN_LEVELS = 1


@dataclasses.dataclass
class Cage:
    """The cage of one mesh (plain arrays)."""

    faces: np.ndarray            # (f, 3) int64 triangles of the cage
    weights: sp.csr_matrix       # (c, n) barycentric weights of the cage nodes on the mesh
    levels: int                  # refinements of the BEM proxy

    def points(self, vertices: np.ndarray) -> np.ndarray:
        """(c, 3) cage nodes for the mesh's (n, 3) vertices (or offsets), same frame/units."""
        return np.asarray(self.weights @ np.asarray(vertices, dtype=np.float64))


def subdivide(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1-to-4 subdivision: (v (n, 3), f (m, 3)) -> (n + edges, 3), (4m, 3), same winding."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    pairs = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    edges, inverse = np.unique(pairs, axis=0, return_inverse=True)
    mid = len(v) + inverse.reshape(3, len(f)).T               # (m, 3) nodes of edges 01, 12, 20
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
    out = np.concatenate([np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c),
                                                   (ab, bc, ca))])
    return np.concatenate([v, 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])]), out


def cage_levels(proxy_nodes: int, proxy_faces: int, mesh_vertices: int) -> int:
    """Refinements for a cage within ``MAX_CAGE_SHARE`` of the mesh, or 0 (no cage: Frames).

    A closed triangle mesh with e edges and f faces gains e nodes and 4x faces per level
    (e = 3f / 2)."""
    nodes, faces, best = proxy_nodes, proxy_faces, 0
    for level in range(1, MAX_LEVELS + 1):
        nodes, faces = nodes + faces * 3 // 2, faces * 4
        if nodes > MAX_CAGE_SHARE * mesh_vertices:
            break
        best = level
    return best if best >= MIN_LEVELS else 0


def build_cage(proxy_vertices, proxy_faces, mesh_vertices, mesh_triangles) -> Cage | None:
    """The cage of a mesh, or None when the mesh is too small for one to pay.

    Args:
        proxy_vertices: (p, 3) BEM proxy nodes, in the frame of ``mesh_vertices`` [m].
        proxy_faces: (q, 3) its triangles.
        mesh_vertices: (n, 3) the user's mesh [m]; mesh_triangles: (t, 3) its triangulation.
    """
    pv = np.asarray(proxy_vertices, dtype=np.float64)
    pf = np.asarray(proxy_faces, dtype=np.int64)
    levels = cage_levels(len(pv), len(pf), len(mesh_vertices))
    if levels == 0:
        return None
    for _ in range(levels):
        pv, pf = subdivide(pv, pf)
    weights = interpolation_matrix(mesh_vertices, mesh_triangles, pv)
    return Cage(faces=pf, weights=sp.csr_matrix(weights), levels=levels)
