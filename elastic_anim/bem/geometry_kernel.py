"""The closest point on a triangle as one compiled loop (numba), when it is installed.

``geometry.closest_point_barycentric`` classifies every (point, triangle) row by the Voronoi
regions of its triangle with about forty numpy array operations; the proxy's interpolation
matrix asks it for 12 candidate triangles of every render vertex (123k rows at 10242
vertices: 35 ms) and the BEM's near-pair search for ~50k rows, both in a first bake's
precompute. Here each row takes its region's branch alone, with the same arithmetic in the
same order (the same bits: ``tests/engine/test_bem_geometry_kernel.py``).

Shapes: p, a, b, c (m, 3) m; out (m, 3) barycentric coordinates of a, b, c.
"""

from __future__ import annotations

import math

import numpy as np

from .. import jit

#: the largest float64, what ``nan_to_num`` puts for an infinity
LARGEST = float(np.finfo(np.float64).max)


def _closest(p, a, b, c, out):
    """Fill out (m, 3) with ``geometry.closest_point_barycentric`` of every row."""
    ab = np.empty(3)
    ac = np.empty(3)
    for i in range(p.shape[0]):
        for k in range(3):
            ab[k] = b[i, k] - a[i, k]
            ac[k] = c[i, k] - a[i, k]
        ap0, ap1, ap2 = p[i, 0] - a[i, 0], p[i, 1] - a[i, 1], p[i, 2] - a[i, 2]
        bp0, bp1, bp2 = p[i, 0] - b[i, 0], p[i, 1] - b[i, 1], p[i, 2] - b[i, 2]
        cp0, cp1, cp2 = p[i, 0] - c[i, 0], p[i, 1] - c[i, 1], p[i, 2] - c[i, 2]
        d1 = ab[0] * ap0 + ab[1] * ap1 + ab[2] * ap2
        d2 = ac[0] * ap0 + ac[1] * ap1 + ac[2] * ap2
        d3 = ab[0] * bp0 + ab[1] * bp1 + ab[2] * bp2
        d4 = ac[0] * bp0 + ac[1] * bp1 + ac[2] * bp2
        d5 = ab[0] * cp0 + ab[1] * cp1 + ab[2] * cp2
        d6 = ac[0] * cp0 + ac[1] * cp1 + ac[2] * cp2
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d1 <= 0 and d2 <= 0:                           # vertex a
            bv, bw = 0.0, 0.0
        elif d3 >= 0 and d4 <= d3:                        # vertex b
            bv, bw = 1.0, 0.0
        elif vc <= 0 and d1 >= 0 and d3 <= 0:             # edge ab
            bv, bw = d1 / (d1 - d3), 0.0
        elif d6 >= 0 and d5 <= d6:                        # vertex c
            bv, bw = 0.0, 1.0
        elif vb <= 0 and d2 >= 0 and d6 <= 0:             # edge ac
            bv, bw = 0.0, d2 / (d2 - d6)
        elif va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:   # edge bc
            t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            bv, bw = 1 - t_bc, t_bc
        else:                                             # inside the face
            den = 1.0 / (va + vb + vc)
            bv, bw = vb * den, vc * den
        out[i, 0] = _finite(1.0 - bv - bw)
        out[i, 1] = _finite(bv)
        out[i, 2] = _finite(bw)


def _finite(x):
    """numpy's ``nan_to_num(x, nan=1/3)`` (a degenerate triangle's 0/0 is its centroid)."""
    if math.isnan(x):
        return 1.0 / 3.0
    if math.isinf(x):
        return LARGEST if x > 0 else -LARGEST
    return x


if jit.ENABLED:
    _finite = jit.compile_kernel(_finite, inline=True)
    closest = jit.compile_kernel(_closest)
else:
    closest = None
