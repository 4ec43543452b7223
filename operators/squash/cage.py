# SPDX-License-Identifier: GPL-3.0-or-later
"""The storage cage of a Compact squash: geometry only (numpy, no Blender data).

The cage is the BEM proxy refined by 1-to-4 subdivision, its nodes laid onto the user's mesh
(each node moves to its closest point on it): a few thousand nodes. Every vertex of the
mesh is bound to the cage triangle closest to it (three node indices and barycentric
weights): the Compact squash of a vertex is the weighted sum of its three nodes' offsets,
which are fitted per frame to the mesh's squash (its offsets, the clamp onto the floor
included) by least squares.
``build_cage`` measures that against the Frames offsets at every frame and refines once more
(or gives up: Frames) until it is within ``STORAGE_TOL`` of the body size. Measured on a
41k-vertex icosphere (800-node proxy, five poses; sampled offsets / least squares): the
unrefined proxy misses by 1.2e-3 / 7.5e-4 of the body size, refined once by 4.7e-4 / 4.1e-4,
twice by 2.6e-4 / 1.7e-4. The deep, soft squash of bench/bench_storage.py (97k-vertex UV
sphere) came within 9.1e-4 with one refinement and least squares; with sampled offsets it
needed two refinements or failed.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import factorized

from ...elastic_anim.bem import interpolation_matrix

#: every frame of a Compact squash within this fraction of the body size of the Frames one
STORAGE_TOL = 1e-3
#: a cage larger than this share of the mesh's vertices saves too little: Frames instead
MAX_CAGE_SHARE = 0.25
#: refinements of the BEM proxy tried, in this order (each multiplies the nodes by ~4; the
#: unrefined proxy misses the contact rim: see the module docstring)
LEVELS = (1, 2)
#: weight of the sampled node offsets against the fit through the binding (a vertex's row
#: of the binding has squared weights summing to 1/3..1; several vertices per node)
FIT_HOLD = 1e-2


@dataclasses.dataclass
class Cage:
    """The cage of one mesh and the binding of the mesh to it (plain arrays)."""

    points: np.ndarray           # (c, 3) float64 cage nodes, mesh space [m]
    faces: np.ndarray            # (f, 3) int64 cage triangles
    offsets: np.ndarray          # (k, c, 3) float32 the squash at the nodes, mesh space [m]
    index: np.ndarray            # (n, 3) int32 the three nodes each mesh vertex follows
    weight: np.ndarray           # (n, 3) float32 their barycentric weights (rows sum to 1)
    error: float                 # largest miss of the Frames offsets / body size, all frames
    levels: int                  # refinements of the BEM proxy


def subdivide(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1-to-4 subdivision: (v (n, 3), f (m, 3)) -> (n + edges, 3), (4m, 3), same winding."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    pairs = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    # one int64 key per edge (a n + b, a < b < n): sorted as the pairs are, and a 1-D unique
    # is ~8x faster than unique rows
    n = max(len(v), 1)
    keys, inverse = np.unique(pairs[:, 0] * n + pairs[:, 1], return_inverse=True)
    edges = np.stack([keys // n, keys % n], axis=1)
    mid = len(v) + inverse.reshape(3, len(f)).T               # (m, 3) nodes of edges 01, 12, 20
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
    out = np.concatenate([np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c),
                                                   (ab, bc, ca))])
    return np.concatenate([v, 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])]), out


def _binding(weights) -> tuple[np.ndarray, np.ndarray]:
    """(n, c) barycentric csr (<= 3 entries a row) -> (n, 3) indices, (n, 3) weights."""
    w = weights.tocsr()
    w.sort_indices()
    n = w.shape[0]
    index = np.zeros((n, 3), dtype=np.int32)
    weight = np.zeros((n, 3), dtype=np.float32)
    counts = np.diff(w.indptr)
    for slot in range(3):
        has = counts > slot
        pos = w.indptr[:-1][has] + slot
        index[has, slot] = w.indices[pos]
        weight[has, slot] = w.data[pos]
    return index, weight


def _fitted(sample, bind, offsets, size: float) -> tuple[np.ndarray, float]:
    """Node offsets (k, c, 3) float32 and their largest miss / ``size`` over all frames.

    Per frame, the least-squares fit of the mesh's offsets through the binding, held near the
    offsets sampled at the nodes (``FIT_HOLD``: nodes no vertex follows keep those): the
    sampled offsets alone miss the kink at the contact rim ~1.5 times more.
    """
    normal = (bind.T @ bind + FIT_HOLD * sp.identity(bind.shape[1], format="csc")).tocsc()
    solve = factorized(normal)
    out = np.empty((len(offsets), bind.shape[1], 3), dtype=np.float32)
    error = 0.0
    for i, frame in enumerate(offsets):
        frame = frame.astype(np.float64)
        rhs = bind.T @ frame + FIT_HOLD * (sample @ frame)
        out[i] = np.column_stack([solve(np.ascontiguousarray(rhs[:, j])) for j in range(3)])
        miss = np.asarray(bind @ out[i].astype(np.float64)) - frame
        error = max(error, float(np.sqrt(np.einsum("ij,ij->i", miss, miss).max())) / size)
    return out, error


def build_cage(proxy_vertices, proxy_faces, body_vertices, mesh_vertices, mesh_triangles,
               offsets) -> tuple[Cage | None, str]:
    """The cage of a mesh and its error, or (None, why not).

    Args:
        proxy_vertices: (p, 3) BEM proxy nodes, in the frame of ``body_vertices`` [m].
        proxy_faces: (q, 3) its triangles.
        body_vertices: (n, 3) the mesh's vertices in that frame (a rigid motion of the next).
        mesh_vertices: (n, 3) the mesh's vertices in its own space [m].
        mesh_triangles: (t, 3) the mesh's triangulation.
        offsets: (k, n, 3) the Frames squash, mesh space [m].
    """
    pv = np.asarray(proxy_vertices, dtype=np.float64)
    pf = np.asarray(proxy_faces, dtype=np.int64)
    rest = np.asarray(mesh_vertices, dtype=np.float64)
    size = float(np.linalg.norm(np.ptp(rest, axis=0))) or 1.0
    level, why = 0, "the mesh is too small for a cage to save space"
    for wanted in LEVELS:
        while level < wanted:
            pv, pf = subdivide(pv, pf)
            level += 1
        if len(pv) > MAX_CAGE_SHARE * len(rest):
            break
        # nodes onto the mesh (closest points; barycentric, so the same in either space)
        sample = interpolation_matrix(body_vertices, mesh_triangles, pv).tocsr()
        points = np.asarray(sample @ rest)
        bind = interpolation_matrix(points, pf, rest).tocsr()
        cage_offsets, error = _fitted(sample, bind, offsets, size)
        if error <= STORAGE_TOL:
            index, weight = _binding(bind)
            return Cage(points=points, faces=pf, offsets=cage_offsets, index=index,
                        weight=weight, error=error, levels=level), ""
        why = f"the cage misses the squash by {error:.2g} of the body size"
    return None, why
