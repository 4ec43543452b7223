"""The squash of a frame taken from the BEM nodes to every render vertex, as compiled loops
(numba), when it is installed.

``Squash.displacement`` against planes does, per render vertex, a few multiply-adds: its
height over each plane, the interpolation (three barycentric weights of proxy node
displacements), the clamp onto the planes it ended below and the map to mesh space. As
numpy calls these make four passes over (n, 3) arrays with a temporary each, the last with a
slow float64 -> float32 cast (about 1.4 ms a frame at 10k vertices, 0.9 ms of it the map and
cast); here they are one pass with the vertex's three numbers in registers. The same arithmetic in the same order as the
numpy path (``tests/engine/test_squash.py`` holds them equal). Without numba
(``jit.ENABLED`` false) the numpy path runs.

Shapes: local (n, 3) m render vertices in the body frame; indptr (n + 1,), indices (w,),
weights (w,): the CSR interpolation matrix (render vertex <- proxy nodes); du (p, 3) m proxy
displacements in the body frame; h0 (k, n) m rest heights over the k touching planes; nbs
(k, 3) their unit normals in the body frame; transform (3, 3); out (n, 3) float32 or float64.
"""

from __future__ import annotations

import numpy as np

from .. import jit


def _heights(local, nb, offset, out):
    """Heights out (n,) m of the vertices over a plane: local . nb + offset; returns the lowest."""
    low = np.inf
    for i in range(local.shape[0]):
        h = local[i, 0] * nb[0] + local[i, 1] * nb[1] + local[i, 2] * nb[2]
        h += offset
        out[i] = h
        if h < low:
            low = h
    return low


def _spread(indptr, indices, weights, du, h0, nbs, transform, out):
    """out[i] = d_i @ transform, d_i the interpolated displacement of vertex i moved onto
    each touching plane in turn that it ends below (d_i -= h nb where h = h0 + d_i . nb < 0).

    A vertex above every plane by more than the largest proxy displacement cannot end below
    one (d_i is a convex combination of the proxy's), so clamping every vertex equals the
    numpy path's clamp of the candidates only."""
    for i in range(out.shape[0]):
        d0 = 0.0
        d1 = 0.0
        d2 = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            w = weights[k]
            d0 += w * du[j, 0]
            d1 += w * du[j, 1]
            d2 += w * du[j, 2]
        for c in range(nbs.shape[0]):
            h = h0[c, i] + (d0 * nbs[c, 0] + d1 * nbs[c, 1] + d2 * nbs[c, 2])
            if h < 0.0:
                d0 -= h * nbs[c, 0]
                d1 -= h * nbs[c, 1]
                d2 -= h * nbs[c, 2]
        out[i, 0] = d0 * transform[0, 0] + d1 * transform[1, 0] + d2 * transform[2, 0]
        out[i, 1] = d0 * transform[0, 1] + d1 * transform[1, 1] + d2 * transform[2, 1]
        out[i, 2] = d0 * transform[0, 2] + d1 * transform[1, 2] + d2 * transform[2, 2]


ENABLED = jit.ENABLED
if ENABLED:
    heights = jit.compile_kernel(_heights)
    spread = jit.compile_kernel(_spread)
else:
    heights = spread = None
