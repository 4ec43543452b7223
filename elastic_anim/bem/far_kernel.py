"""The far pass and the near corrections of the BEM assembly as compiled loops (numba),
when it is installed.

``assembly._far_pass`` evaluates the Kelvin kernels (``kernels.kelvin_stack``) of every
(collocation point, quadrature point) pair as dense numpy blocks and takes them to the nodes
with sparse products: ~15 temporaries of (quadrature points x points) each, so its time is
memory traffic. Here each face is taken at once: its quadrature points' kernels for one
collocation point are summed with the shape-function weights in registers and added to the
face's three corner rows of H and G, which stay in cache while the collocation points run
along them. The near, touching and own-face corrections (``assembly._correction_rules``)
are added pair by pair the same way (``_pair_pass``), in place of numpy's kernel blocks and
``np.add.at``. The same closed form summed in another order: equal to rounding
(``tests/engine/test_bem_far_kernel.py``). Without numba (``jit.ENABLED`` false)
the numpy pass runs.

Shapes: v (n,3) m, f (F,3), normals (F,3), areas (F,) m^2, points (m,3) m collocation points,
corner_copy (F,3) traction copies, bary (q,3) / w (q,) the rule; ht (3n,3m) and gt (3m,3m) the
C-ordered transposes of H and G (``assembly.assemble``), zero on entry.
"""

from __future__ import annotations

import math

import numpy as np

from .. import jit


def _constants(nu):
    """(3 - 4 nu, 1 - 2 nu, U's factor, T's factor) of Poisson's ratio nu (``_kelvin``)."""
    return (3.0 - 4.0 * nu, 1.0 - 2.0 * nu, (1.0 + nu) / (8.0 * math.pi * (1.0 - nu)),
            -1.0 / (8.0 * math.pi * (1.0 - nu)))


def _kelvin(d0, d1, d2, n0, n1, n2, weight, a_coef, b_coef, cu0, ct0, k):
    """Fill k (15,) with ``kernels.kelvin_stack``'s weighted U (6) and T (9, row-major) of
    one (point, quadrature point) pair: d = y - x (m), n the face's unit normal, ``weight``
    the quadrature weight times the face's area (m^2); the constants are ``_constants``'."""
    ir = 1.0 / math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    e0, e1, e2 = d0 * ir, d1 * ir, d2 * ir
    gu = ir * (weight * cu0)
    gt_ = ir * ir * (weight * ct0)
    gtd = (e0 * n0 + e1 * n1 + e2 * n2) * gt_
    gtd3, gtb, gtdb = gtd * 3.0, gt_ * b_coef, gtd * b_coef
    xx, yy, zz, xy, xz, yz = e0 * e0, e1 * e1, e2 * e2, e0 * e1, e0 * e2, e1 * e2
    sxy, sxz, syz = (e0 * n1 - e1 * n0) * gtb, (e0 * n2 - e2 * n0) * gtb, (e1 * n2 - e2 * n1) * gtb
    k[0], k[1], k[2] = gu * (xx + a_coef), gu * (yy + a_coef), gu * (zz + a_coef)
    k[3], k[4], k[5] = gu * xy, gu * xz, gu * yz
    k[6], k[7], k[8] = gtd3 * xx + gtdb, gtd3 * xy - sxy, gtd3 * xz - sxz
    k[9], k[10], k[11] = gtd3 * xy + sxy, gtd3 * yy + gtdb, gtd3 * yz - syz
    k[12], k[13], k[14] = gtd3 * xz + sxz, gtd3 * yz + syz, gtd3 * zz + gtdb


def _add_corners(acc, i, e, f, corner_copy, ht, gt):
    """Add a face e's per-corner sums acc (3,15) for collocation point i to its columns of
    gt (the copies' rows, U symmetric) and ht (the vertices' rows)."""
    col = 3 * i
    for c in range(3):
        g = 3 * corner_copy[e, c]
        gt[g, col] += acc[c, 0]
        gt[g + 1, col + 1] += acc[c, 1]
        gt[g + 2, col + 2] += acc[c, 2]
        gt[g + 1, col] += acc[c, 3]
        gt[g, col + 1] += acc[c, 3]
        gt[g + 2, col] += acc[c, 4]
        gt[g, col + 2] += acc[c, 4]
        gt[g + 2, col + 1] += acc[c, 5]
        gt[g + 1, col + 2] += acc[c, 5]
        h = 3 * f[e, c]
        for kk in range(3):
            for ll in range(3):
                ht[h + ll, col + kk] += acc[c, 6 + 3 * kk + ll]


def _far_pass(v, f, normals, areas, nu, points, corner_copy, bary, w, ht, gt, first, last):
    """Add to ht and gt the far-rule terms of every face for the collocation points first ..
    last - 1 (their columns only: ranges of points can run on threads at once)."""
    a_coef, b_coef, cu0, ct0 = _constants(nu)
    nq = w.shape[0]
    ys = np.empty((nq, 4))              # a face's quadrature points (3) and weights x area
    acc = np.empty((3, 15))             # per corner: weighted U (6) and T (9, row-major)
    k = np.empty(15)
    for e in range(f.shape[0]):
        n0, n1, n2 = normals[e, 0], normals[e, 1], normals[e, 2]
        for q in range(nq):
            for d in range(3):
                ys[q, d] = bary[q, 0] * v[f[e, 0], d] + bary[q, 1] * v[f[e, 1], d] + bary[q, 2] * v[f[e, 2], d]
            ys[q, 3] = w[q] * areas[e]
        for i in range(first, last):
            acc[:] = 0.0
            for q in range(nq):
                _kelvin(ys[q, 0] - points[i, 0], ys[q, 1] - points[i, 1], ys[q, 2] - points[i, 2],
                        n0, n1, n2, ys[q, 3], a_coef, b_coef, cu0, ct0, k)
                for c in range(3):
                    wq = bary[q, c]
                    for r in range(15):
                        acc[c, r] += wq * k[r]
            _add_corners(acc, i, e, f, corner_copy, ht, gt)


def _pair_pass(v, f, normals, areas, nu, points, corner_copy, node, face, bary, w, gs, hs, ht, gt):
    """Add to ht and gt a rule's terms (bary (q,3), w (q,) signed weights) on the pairs
    (collocation point node[p], face face[p]), with the shape factors gs (q,3) for G and hs
    (q,3) for H (``assembly._pair_terms``); in pair order, on one thread."""
    a_coef, b_coef, cu0, ct0 = _constants(nu)
    nq = w.shape[0]
    acc = np.empty((3, 15))
    k = np.empty(15)
    for p in range(node.shape[0]):
        i, e = node[p], face[p]
        n0, n1, n2 = normals[e, 0], normals[e, 1], normals[e, 2]
        acc[:] = 0.0
        for q in range(nq):
            y0 = bary[q, 0] * v[f[e, 0], 0] + bary[q, 1] * v[f[e, 1], 0] + bary[q, 2] * v[f[e, 2], 0]
            y1 = bary[q, 0] * v[f[e, 0], 1] + bary[q, 1] * v[f[e, 1], 1] + bary[q, 2] * v[f[e, 2], 1]
            y2 = bary[q, 0] * v[f[e, 0], 2] + bary[q, 1] * v[f[e, 1], 2] + bary[q, 2] * v[f[e, 2], 2]
            _kelvin(y0 - points[i, 0], y1 - points[i, 1], y2 - points[i, 2], n0, n1, n2,
                    w[q] * areas[e], a_coef, b_coef, cu0, ct0, k)
            for c in range(3):
                for r in range(6):
                    acc[c, r] += gs[q, c] * k[r]
                for r in range(6, 15):
                    acc[c, r] += hs[q, c] * k[r]
        _add_corners(acc, i, e, f, corner_copy, ht, gt)


if jit.ENABLED:
    _constants = jit.compile_kernel(_constants, inline=True)
    _kelvin = jit.compile_kernel(_kelvin, inline=True)
    _add_corners = jit.compile_kernel(_add_corners, inline=True)
    far_pass = jit.compile_kernel(_far_pass)
    pair_pass = jit.compile_kernel(_pair_pass)
else:
    far_pass = pair_pass = None
