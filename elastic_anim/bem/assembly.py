"""Collocation assembly of the BEM matrices H and G (linear triangles, nodal collocation).

The discrete boundary integral equation at every node i is

    sum_j H_ij u_j = sum_j G_ij t_j,     H, G: (3n, 3n), row 3i+k, column 3j+l,

with u [m] and t [Pa] the nodal displacements and tractions. G is assembled for E = 1 Pa
(divide by E for a real material); H is dimensionless. Integration classes per
(node, element) pair:

* far: the 3-point (degree 2) rule for every pair, evaluated as dense (nodes x quadrature
  points) blocks and scattered to nodes with a sparse product;
* near (node-to-element distance below 2 element sizes, node not on the element): the far
  contribution is replaced by the 7-point rule on 4**level sub-triangles, level 0, 1, 2 by
  distance / element size (see NEAR_CLASSES); the pairs come from a k-d tree;
* touching (node is a corner): G by a Duffy transform; H off-diagonal terms the same way
  (on a flat element dr/dn = 0 and N_b vanishes at the node, so the integrand is 1/r);
* diagonal blocks of H (free term + strongly singular part) from the rigid-body identity:
  a rigid translation produces no traction, so every block row of H sums to zero.

Quadrature errors of these settings are ~1e-5 relative to a much finer reference (measured
on icospheres), far below the discretisation error of flat linear elements.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .geometry import closest_point_barycentric, face_normals_areas
from .kernels import U_PAIRS, kelvin_stack
from .quadrature import duffy_rule, subdivided_rule, triangle_rule

#: (max distance / element size, subdivision level, rule degree) of the near classes,
#: nearest first; pairs beyond the last limit use the far rule of degree FAR_DEGREE
NEAR_CLASSES = ((0.35, 2, 5), (0.9, 1, 5), (2.0, 0, 5))
FAR_DEGREE = 2
DUFFY_ORDER = 7
_CHUNK_POINTS = 32_000  # (source, quadrature point) pairs per kernel block: stays in cache
WORKERS = min(2, os.cpu_count() or 1)
#: near-pair search: faces bucketed by size at these quantiles of the face size
SIZE_QUANTILES = (0.5, 0.9, 0.99)


def settings() -> tuple:
    """The quadrature settings (part of the compliance cache key)."""
    return (FAR_DEGREE, NEAR_CLASSES, DUFFY_ORDER)


def assemble(vertices: np.ndarray, faces: np.ndarray, nu: float) -> tuple[np.ndarray, np.ndarray]:
    """Assemble H (3n, 3n) [-] and G (3n, 3n) [m/Pa for E = 1 Pa] for a closed surface.

    Both are returned Fortran-ordered (row 3i+k: collocation node i, component k).

    Args:
        vertices: (n, 3) node coordinates [m], validated by :func:`.geometry.as_mesh`.
        faces: (F, 3) int64 outward counter-clockwise triangles.
        nu: Poisson's ratio.
    """
    v, f = vertices, faces
    n = len(v)
    normals, areas = face_normals_areas(v, f)
    # filled as their C-ordered transposes, returned as Fortran-ordered views: LAPACK
    # factorises them (and takes G as right-hand sides) without transposing copies
    ht = np.zeros((3 * n, 3 * n))
    gt = np.zeros((3 * n, 3 * n))
    _far_pass(v, f, normals, areas, nu, ht, gt)
    rows, cols, gvals, hvals = _correction_terms(v, f, normals, areas, nu)
    size = 9 * n * n
    flat = cols * (3 * n) + rows
    gt += np.bincount(flat, weights=gvals, minlength=size).reshape(3 * n, 3 * n)
    ht += np.bincount(flat, weights=hvals, minlength=size).reshape(3 * n, 3 * n)
    _rigid_body_diagonal(ht, n)
    return ht.T, gt.T


def _far_pass(v, f, normals, areas, nu, ht, gt) -> None:
    """Every (node, element) pair with the far rule, in blocks of consecutive source nodes.

    Kernel arrays are (source, quadrature point) with the long point axis innermost; points
    are ordered (q, face) so the corner weights are one small batched matmul; corner values
    (corner a, face e) go to node f[e, a] by a sparse product.
    """
    n, nf = len(v), len(f)
    bary, w = triangle_rule(FAR_DEGREE)
    q = len(w)
    y = np.einsum("qa,fad->dqf", bary, v[f]).reshape(3, 1, q * nf)    # (3, 1, Q)
    nrm = np.tile(normals.T, (1, q))[:, None, :]                        # (3, 1, Q)
    wj = (w[:, None] * areas[None, :]).reshape(1, q * nf)               # (1, Q)
    scatter = sp.csr_matrix((np.ones(3 * nf), (f.T.ravel(), np.arange(3 * nf))),
                            shape=(n, 3 * nf))                          # (n, 3F)
    g4 = gt.reshape(n, 3, n, 3)          # [j, l, i, k] = G[3i+k, 3j+l]
    h4 = ht.reshape(n, 3, n, 3)
    step = max(1, _CHUNK_POINTS // (nf * q))
    symmetric = q == 3 and np.allclose(bary, np.where(np.eye(3, dtype=bool), 2 / 3, 1 / 6))

    def block(s: int) -> None:
        """Columns of source nodes s .. s + step into ``gt`` and ``ht``."""
        e = min(n, s + step)
        m = e - s
        dx = y - v[s:e].T[:, :, None]                                   # (3, m, Q)
        k = kelvin_stack(dx, nrm, wj, nu).reshape(15 * m, q, nf)
        corner = np.empty((3, nf, 15 * m))                              # (corner, F, 15 m)
        if symmetric:
            # 3-point rule: corner weight 2/3 at its own point, 1/6 at the others
            ksum = k.sum(axis=1) * (1.0 / 6.0)                          # (15 m, F)
            for a in range(3):
                np.add(ksum, 0.5 * k[:, a, :], out=corner[a].T)
        else:
            for a in range(3):
                np.einsum("q,rqf->fr", bary[:, a], k, out=corner[a])
        corner = corner.reshape(3 * nf, 15 * m)                         # (3F, 15 m)
        nodal = (scatter @ corner).reshape(n, 15, m)
        for row, (a, b) in enumerate(U_PAIRS):
            g4[:, b, s:e, a] = nodal[:, row, :]
            if a != b:
                g4[:, a, s:e, b] = nodal[:, row, :]
        for a in range(3):
            for b in range(3):
                h4[:, b, s:e, a] = nodal[:, 6 + 3 * a + b, :]

    _run_blocks(block, range(0, n, step))


def _run_blocks(fn, starts) -> list:
    """Run fn over block starts on up to WORKERS threads (numpy releases the GIL in its
    loops); results in block order, so the outcome does not depend on scheduling."""
    starts = list(starts)
    if WORKERS <= 1 or len(starts) < 4:
        return [fn(s) for s in starts]
    with ThreadPoolExecutor(max_workers=WORKERS) as pool:
        return list(pool.map(fn, starts))


def near_pairs(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(node, face, class) of the pairs needing better than the far rule (touching excluded).

    Returns node (P,), face (P,) int64 and cls (P,) int index into :data:`NEAR_CLASSES`.
    """
    edges = np.stack([v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 1]],
                      v[f[:, 0]] - v[f[:, 2]]], axis=1)
    size = np.linalg.norm(edges, axis=2).max(axis=1)                    # (F,)
    cent = v[f].mean(axis=1)
    # candidates by centroid distance, faces bucketed by size so that a few large faces
    # do not widen the search for all (closest distance >= centroid distance - size)
    edges_q = np.quantile(size, list(SIZE_QUANTILES))
    bucket = np.searchsorted(edges_q, size)
    node_tree = cKDTree(v)
    nodes_l, faces_l = [], []
    for b in range(len(edges_q) + 1):
        members = np.flatnonzero(bucket == b)
        if len(members) == 0:
            continue
        reach = (NEAR_CLASSES[-1][0] + 1.0) * size[members].max()
        dm = node_tree.sparse_distance_matrix(cKDTree(cent[members]), reach,
                                              output_type="coo_matrix")
        nodes_l.append(dm.row.astype(np.int64))
        faces_l.append(members[dm.col])
    node, face = np.concatenate(nodes_l), np.concatenate(faces_l)
    order = np.lexsort((face, node))
    node, face = node[order], face[order]
    touching = np.any(f[face] == node[:, None], axis=1)
    node, face = node[~touching], face[~touching]
    tri = v[f[face]]
    bc = closest_point_barycentric(v[node], tri[:, 0], tri[:, 1], tri[:, 2])
    dist = np.linalg.norm(np.einsum("pa,pad->pd", bc, tri) - v[node], axis=1)
    ratio = dist / size[face]
    limits = np.array([c[0] for c in NEAR_CLASSES])
    cls = np.searchsorted(limits, ratio, side="right")
    keep = cls < len(NEAR_CLASSES)
    return node[keep], face[keep], cls[keep]


def _pair_terms(v, f, normals, areas, nu, node, face, bary, w):
    """G and H contributions of a rule (bary (q, 3), w (q,)) on pairs (node, face).

    Returns rows, cols (int64) and G, H values, each flattened from (9, P, 3) (blocks of
    pairs are evaluated in turn to keep the kernel arrays in cache).
    """
    step = max(1, _CHUNK_POINTS // len(w))
    parts = _run_blocks(lambda s: _pair_block(v, f, normals, areas, nu, node[s:s + step],
                                              face[s:s + step], bary, w),
                        range(0, len(node), step))
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(4))


def _pair_block(v, f, normals, areas, nu, node, face, bary, w):
    """One block of :func:`_pair_terms`: P pairs (node (P,), face (P,)) -> rows, cols, G, H
    values, each (9 P 3,) (G [m/Pa for E = 1 Pa], H [-])."""
    tri = v[f[face]]                                                    # (P, 3, 3)
    y = np.matmul(bary, tri)                                           # (P, q, 3)
    dx = (y - v[node][:, None, :]).transpose(2, 0, 1)                  # (3, P, q)
    k = kelvin_stack(dx, normals[face].T[:, :, None], areas[face][:, None] * w[None, :], nu)
    corner = k @ bary                                                   # (15, P, 3)
    p = len(node)
    gfull = np.empty((9, p, 3))
    for row, (a, b) in enumerate(U_PAIRS):
        gfull[3 * a + b] = corner[row]
        gfull[3 * b + a] = corner[row]
    kk = np.arange(9)
    rows = 3 * node[None, :, None] + (kk // 3)[:, None, None]
    cols = 3 * f[face][None, :, :] + (kk % 3)[:, None, None]
    rows = np.broadcast_to(rows, (9, p, 3))
    return rows.ravel(), cols.ravel(), gfull.ravel(), corner[6:].ravel()


def _correction_terms(v, f, normals, areas, nu):
    """Near and touching corrections: accurate rule minus the far rule already added."""
    fb, fw = triangle_rule(FAR_DEGREE)
    parts = []
    node, face, cls = near_pairs(v, f)
    for c, (_, level, degree) in enumerate(NEAR_CLASSES):
        sel = cls == c
        if not np.any(sel):
            continue
        sb, sw = subdivided_rule(level, degree)
        bary = np.concatenate([sb, fb])
        w = np.concatenate([sw, -fw])
        parts.append(_pair_terms(v, f, normals, areas, nu, node[sel], face[sel], bary, w))
    db, dw = duffy_rule(DUFFY_ORDER)
    allf = np.arange(len(f))
    for a in range(3):
        perm = [(j - a) % 3 for j in range(3)]
        bary = np.concatenate([db[:, perm], fb])
        w = np.concatenate([dw, -fw])
        parts.append(_pair_terms(v, f, normals, areas, nu, f[:, a], allf, bary, w))
    rows = np.concatenate([p[0] for p in parts])
    cols = np.concatenate([p[1] for p in parts])
    return rows, cols, np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts])


def _rigid_body_diagonal(ht: np.ndarray, n: int) -> None:
    """Set each diagonal 3x3 block of H to minus the sum of the off-diagonal blocks of its row.

    ``ht`` is H transposed (C order): block row i of H is block column i of ht.
    """
    h4 = ht.reshape(n, 3, n, 3)          # [j, l, i, k]
    ar = np.arange(n)
    h4[ar, :, ar, :] = 0.0
    h4[ar, :, ar, :] = -h4.sum(axis=0).transpose(1, 0, 2)
