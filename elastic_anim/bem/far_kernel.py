"""The far pass and the near corrections of the BEM assembly as compiled loops (numba),
when it is installed.

``assembly._far_pass`` evaluates the Kelvin kernels (``kernels.kelvin_stack``) of every
(collocation point, quadrature point) pair as dense numpy blocks and takes them to the nodes
with sparse products: ~15 temporaries of (quadrature points x points) each, so its time is
memory traffic. Here each face is taken at once: its three quadrature points' kernels for
one collocation point (tuples: registers, not arrays) are summed with the shape-function
weights and added to the face's three corner rows of H and G, which stay in cache while the
collocation points run along them. The near, touching and own-face corrections (``assembly._correction_rules``)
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

#: quadrature points of the far rule the compiled far pass is written for (degree 2)
FAR_POINTS = 3


def _constants(nu):
    """(3 - 4 nu, 1 - 2 nu, U's factor, T's factor) of Poisson's ratio nu (``_kelvin``)."""
    return (3.0 - 4.0 * nu, 1.0 - 2.0 * nu, (1.0 + nu) / (8.0 * math.pi * (1.0 - nu)),
            -1.0 / (8.0 * math.pi * (1.0 - nu)))


def _kelvin(d0, d1, d2, n0, n1, n2, weight, a_coef, b_coef, cu0, ct0):
    """``kernels.kelvin_stack``'s weighted U (6) and T (9, row-major) of one (point,
    quadrature point) pair, as a 15-tuple (kept in registers by the compiled callers): d = y
    - x (m), n the face's unit normal, ``weight`` the quadrature weight times the face's
    area (m^2); the constants are ``_constants``'."""
    ir = 1.0 / math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    e0, e1, e2 = d0 * ir, d1 * ir, d2 * ir
    gu = ir * (weight * cu0)
    gt_ = ir * ir * (weight * ct0)
    gtd = (e0 * n0 + e1 * n1 + e2 * n2) * gt_
    gtd3, gtb, gtdb = gtd * 3.0, gt_ * b_coef, gtd * b_coef
    xx, yy, zz, xy, xz, yz = e0 * e0, e1 * e1, e2 * e2, e0 * e1, e0 * e2, e1 * e2
    sxy, sxz, syz = (e0 * n1 - e1 * n0) * gtb, (e0 * n2 - e2 * n0) * gtb, (e1 * n2 - e2 * n1) * gtb
    return (gu * (xx + a_coef), gu * (yy + a_coef), gu * (zz + a_coef), gu * xy, gu * xz, gu * yz,
            gtd3 * xx + gtdb, gtd3 * xy - sxy, gtd3 * xz - sxz,
            gtd3 * xy + sxy, gtd3 * yy + gtdb, gtd3 * yz - syz,
            gtd3 * xz + sxz, gtd3 * yz + syz, gtd3 * zz + gtdb)


def _add_corner(ht, gt, g, h, col, u, t):
    """Add one corner's weighted sums for the collocation point of columns col .. col + 2:
    U (6-tuple: xx, yy, zz, xy, xz, yz) to the copy's rows g .. g + 2 of gt (U symmetric)
    and T (9-tuple, row-major) to the vertex's rows h .. h + 2 of ht."""
    gt[g, col] += u[0]
    gt[g + 1, col + 1] += u[1]
    gt[g + 2, col + 2] += u[2]
    gt[g + 1, col] += u[3]
    gt[g, col + 1] += u[3]
    gt[g + 2, col] += u[4]
    gt[g, col + 2] += u[4]
    gt[g + 2, col + 1] += u[5]
    gt[g + 1, col + 2] += u[5]
    for kk in range(3):
        for ll in range(3):
            ht[h + ll, col + kk] += t[3 * kk + ll]


def _corner_sums(w0, w1, w2, ka, kb, kc):
    """U (6-tuple) and T (9-tuple) of one corner from the 3-point rule's kernels ka, kb, kc
    and the corner's shape functions w0, w1, w2 at the three points (summed in point order
    from zero, as an accumulator would)."""
    u = (0.0 + w0 * ka[0] + w1 * kb[0] + w2 * kc[0], 0.0 + w0 * ka[1] + w1 * kb[1] + w2 * kc[1],
         0.0 + w0 * ka[2] + w1 * kb[2] + w2 * kc[2], 0.0 + w0 * ka[3] + w1 * kb[3] + w2 * kc[3],
         0.0 + w0 * ka[4] + w1 * kb[4] + w2 * kc[4], 0.0 + w0 * ka[5] + w1 * kb[5] + w2 * kc[5])
    t = (0.0 + w0 * ka[6] + w1 * kb[6] + w2 * kc[6], 0.0 + w0 * ka[7] + w1 * kb[7] + w2 * kc[7],
         0.0 + w0 * ka[8] + w1 * kb[8] + w2 * kc[8], 0.0 + w0 * ka[9] + w1 * kb[9] + w2 * kc[9],
         0.0 + w0 * ka[10] + w1 * kb[10] + w2 * kc[10], 0.0 + w0 * ka[11] + w1 * kb[11] + w2 * kc[11],
         0.0 + w0 * ka[12] + w1 * kb[12] + w2 * kc[12], 0.0 + w0 * ka[13] + w1 * kb[13] + w2 * kc[13],
         0.0 + w0 * ka[14] + w1 * kb[14] + w2 * kc[14])
    return u, t


def _far_pass(v, f, normals, areas, nu, points, corner_copy, bary, w, ht, gt, first, last):
    """Add to ht and gt the far-rule terms of every face for the collocation points first ..
    last - 1 (their columns only: ranges of points can run on threads at once). The rule
    (bary (3,3), w (3,)) has three points (``assembly.FAR_DEGREE`` 2): its three kernels
    and the corner sums stay in registers."""
    a_coef, b_coef, cu0, ct0 = _constants(nu)
    ys = np.empty((3, 4))               # a face's quadrature points (3) and weights x area
    for e in range(f.shape[0]):
        n0, n1, n2 = normals[e, 0], normals[e, 1], normals[e, 2]
        for q in range(3):
            for d in range(3):
                ys[q, d] = bary[q, 0] * v[f[e, 0], d] + bary[q, 1] * v[f[e, 1], d] + bary[q, 2] * v[f[e, 2], d]
            ys[q, 3] = w[q] * areas[e]
        for i in range(first, last):
            p0, p1, p2 = points[i, 0], points[i, 1], points[i, 2]
            ka = _kelvin(ys[0, 0] - p0, ys[0, 1] - p1, ys[0, 2] - p2, n0, n1, n2, ys[0, 3],
                         a_coef, b_coef, cu0, ct0)
            kb = _kelvin(ys[1, 0] - p0, ys[1, 1] - p1, ys[1, 2] - p2, n0, n1, n2, ys[1, 3],
                         a_coef, b_coef, cu0, ct0)
            kc = _kelvin(ys[2, 0] - p0, ys[2, 1] - p1, ys[2, 2] - p2, n0, n1, n2, ys[2, 3],
                         a_coef, b_coef, cu0, ct0)
            for c in range(3):
                u, t = _corner_sums(bary[0, c], bary[1, c], bary[2, c], ka, kb, kc)
                _add_corner(ht, gt, 3 * corner_copy[e, c], 3 * f[e, c], 3 * i, u, t)


def _pair_pass(v, f, normals, areas, nu, points, corner_copy, node, face, bary, w, gs, hs, ht, gt):
    """Add to ht and gt a rule's terms (bary (q,3), w (q,) signed weights) on the pairs
    (collocation point node[p], face face[p]), with the shape factors gs (q,3) for G and hs
    (q,3) for H (``assembly._pair_terms``); in pair order, on one thread."""
    a_coef, b_coef, cu0, ct0 = _constants(nu)
    nq = w.shape[0]
    acc = np.empty((3, 15))             # per corner: weighted U (6) and T (9, row-major)
    for p in range(node.shape[0]):
        i, e = node[p], face[p]
        n0, n1, n2 = normals[e, 0], normals[e, 1], normals[e, 2]
        acc[:] = 0.0
        for q in range(nq):
            y0 = bary[q, 0] * v[f[e, 0], 0] + bary[q, 1] * v[f[e, 1], 0] + bary[q, 2] * v[f[e, 2], 0]
            y1 = bary[q, 0] * v[f[e, 0], 1] + bary[q, 1] * v[f[e, 1], 1] + bary[q, 2] * v[f[e, 2], 1]
            y2 = bary[q, 0] * v[f[e, 0], 2] + bary[q, 1] * v[f[e, 1], 2] + bary[q, 2] * v[f[e, 2], 2]
            k = _kelvin(y0 - points[i, 0], y1 - points[i, 1], y2 - points[i, 2], n0, n1, n2,
                        w[q] * areas[e], a_coef, b_coef, cu0, ct0)
            for c in range(3):
                for r in range(6):
                    acc[c, r] += gs[q, c] * k[r]
                for r in range(6, 15):
                    acc[c, r] += hs[q, c] * k[r]
        for c in range(3):
            a = acc[c]
            _add_corner(ht, gt, 3 * corner_copy[e, c], 3 * f[e, c], 3 * i,
                        (a[0], a[1], a[2], a[3], a[4], a[5]),
                        (a[6], a[7], a[8], a[9], a[10], a[11], a[12], a[13], a[14]))


if jit.ENABLED:
    _constants = jit.compile_kernel(_constants, inline=True)
    _kelvin = jit.compile_kernel(_kelvin, inline=True)
    _corner_sums = jit.compile_kernel(_corner_sums, inline=True)
    _add_corner = jit.compile_kernel(_add_corner, inline=True)
    far_pass = jit.compile_kernel(_far_pass)
    pair_pass = jit.compile_kernel(_pair_pass)
else:
    far_pass = pair_pass = None
