"""The decimation's per-edge loops compiled (numba), when installed: the collapse targets
and the validity of the collapses.

``decimate._collapse_targets`` scores every edge of the mesh in each round (about twenty
rounds from 10242 to 800 vertices): a regularised 3x3 quadric solve by cofactors and the
quadric error at its solution, some forty numpy operations on arrays of all the edges.
Here each edge is one pass through the same arithmetic in the same order (the cost's
quadratic form summed row by row: equal to rounding, ``tests/engine/test_bem_proxy.py``).
``_valid`` checks a round's candidate collapses edge by edge over the stars of both ends
(the link condition, flipped normals, the worst triangle), where numpy built arrays of every
(edge, face) pair. Both give the numpy code's results bit for bit (the same operations in
the same order), so a decimation is the same mesh with or without numba. Without numba
(``jit.ENABLED`` false) the numpy code runs.

Shapes: v (n,3) m, q (n,4,4) the vertices' quadrics, edges (m,2); out x (m,3) m, cost (m,).
"""

from __future__ import annotations

import math

import numpy as np

from .. import jit


def _collapse_targets(v, q, edges, reg, tiny, length_weight, x, cost):
    """Fill x (m,3) with each edge's best position (the regularised quadric optimum, or the
    midpoint where the solve is singular or lands farther than the edge's length) and
    cost (m,) with its quadric error (clipped at 0) plus ``length_weight`` |edge|^2."""
    qe = np.empty((4, 4))
    for e in range(edges.shape[0]):
        a, b = edges[e, 0], edges[e, 1]
        for i in range(4):
            for j in range(4):
                qe[i, j] = q[a, i, j] + q[b, i, j]
        mid0, mid1, mid2 = 0.5 * (v[a, 0] + v[b, 0]), 0.5 * (v[a, 1] + v[b, 1]), 0.5 * (v[a, 2] + v[b, 2])
        d0, d1, d2 = v[a, 0] - v[b, 0], v[a, 1] - v[b, 1], v[a, 2] - v[b, 2]
        length2 = d0 ** 2 + d1 ** 2 + d2 ** 2
        m00, m01, m02 = qe[0, 0] + reg, qe[0, 1], qe[0, 2]
        m11, m12, m22 = qe[1, 1] + reg, qe[1, 2], qe[2, 2] + reg
        r0, r1, r2 = -qe[0, 3] + reg * mid0, -qe[1, 3] + reg * mid1, -qe[2, 3] + reg * mid2
        c00 = m11 * m22 - m12 * m12
        c01 = m02 * m12 - m01 * m22
        c02 = m01 * m12 - m02 * m11
        c11 = m00 * m22 - m02 * m02
        c12 = m01 * m02 - m00 * m12
        c22 = m00 * m11 - m01 * m01
        det = m00 * c00 + m01 * c01 + m02 * c02
        x0, x1, x2 = mid0, mid1, mid2
        if abs(det) > tiny:
            inv_det = 1.0 / det
            x0 = (c00 * r0 + c01 * r1 + c02 * r2) * inv_det
            x1 = (c01 * r0 + c11 * r1 + c12 * r2) * inv_det
            x2 = (c02 * r0 + c12 * r1 + c22 * r2) * inv_det
        if (x0 - mid0) ** 2 + (x1 - mid1) ** 2 + (x2 - mid2) ** 2 > length2:
            x0, x1, x2 = mid0, mid1, mid2                  # wild optimum: the midpoint
        x[e, 0], x[e, 1], x[e, 2] = x0, x1, x2
        total = 0.0                 # numpy's einsum order: term by term, i then j
        for i in range(4):
            xi = x[e, i] if i < 3 else 1.0
            for j in range(4):
                total += xi * qe[i, j] * (x[e, j] if j < 3 else 1.0)
        cost[e] = max(total, 0.0) + length_weight * length2


def _quality(p0, p1, p2, n0, n1, n2, tiny):
    """``decimate._quality`` of one triangle (corners p0..p2 (3,) m, cross product n)."""
    l2 = ((p1[0] - p0[0]) ** 2 + (p1[1] - p0[1]) ** 2 + (p1[2] - p0[2]) ** 2) \
        + ((p2[0] - p1[0]) ** 2 + (p2[1] - p1[1]) ** 2 + (p2[2] - p1[2]) ** 2) \
        + ((p0[0] - p2[0]) ** 2 + (p0[1] - p2[1]) ** 2 + (p0[2] - p2[2]) ** 2)
    return 2.0 * math.sqrt(3.0) * math.sqrt(n0 * n0 + n1 * n1 + n2 * n2) / max(l2, tiny)


def _cross(p0, p1, p2):
    """(p1 - p0) x (p2 - p0) as three floats (``np.cross``'s products)."""
    a0, a1, a2 = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    b0, b1, b2 = p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


def _valid(v, f, edges, x, indptr, indices, vf_face, start, min_quality, min_normal_dot, tiny, ok):
    """``decimate._valid``: ok (m,) whether collapsing each edge (its first end moving to x
    (m,3) m) keeps a closed 2-manifold (two common neighbours) without flipped (normal dot
    at most ``min_normal_dot`` |n_old| |n_new|) or crushed triangles (the new star's worst
    quality at most min(``min_quality``, the old star's worst)). The adjacency is CSR
    (indptr, indices); the faces of vertex i are vf_face[start[i]:start[i + 1]]."""
    mark = np.full(v.shape[0], -1)
    old = np.empty((3, 3))
    new = np.empty((3, 3))
    for e in range(edges.shape[0]):
        a, b = edges[e, 0], edges[e, 1]
        for k in range(indptr[a], indptr[a + 1]):
            mark[indices[k]] = e
        common = 0
        for k in range(indptr[b], indptr[b + 1]):
            if mark[indices[k]] == e:
                common += 1
        good = common == 2
        worst_old = np.inf
        worst_new = np.inf
        for side in range(2):
            end, other = (a, b) if side == 0 else (b, a)
            for k in range(start[end], start[end + 1]):
                face = vf_face[k]
                touches_other = False
                for c in range(3):
                    corner = f[face, c]
                    touches_other = touches_other or corner == other
                    for d in range(3):
                        old[c, d] = v[corner, d]
                        new[c, d] = x[e, d] if corner == end else v[corner, d]
                o0, o1, o2 = _cross(old[0], old[1], old[2])
                worst_old = min(worst_old, _quality(old[0], old[1], old[2], o0, o1, o2, tiny))
                if touches_other:                   # faces with both ends vanish
                    continue
                w0, w1, w2 = _cross(new[0], new[1], new[2])
                dot = o0 * w0 + o1 * w1 + o2 * w2
                if not dot > min_normal_dot * math.sqrt(o0 * o0 + o1 * o1 + o2 * o2) \
                        * math.sqrt(w0 * w0 + w1 * w1 + w2 * w2):
                    good = False
                worst_new = min(worst_new, _quality(new[0], new[1], new[2], w0, w1, w2, tiny))
        ok[e] = good and worst_new > min(min_quality, worst_old)


if jit.ENABLED:
    _quality = jit.compile_kernel(_quality, inline=True)
    _cross = jit.compile_kernel(_cross, inline=True)
    collapse_targets = jit.compile_kernel(_collapse_targets)
    valid = jit.compile_kernel(_valid)
else:
    collapse_targets = valid = None
