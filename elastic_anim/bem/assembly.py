"""Collocation assembly of the BEM matrices H and G (linear triangles, nodal collocation).

The discrete boundary integral equation at every node i is

    sum_j H_ij u_j = sum_c G_ic t_c,     H: (3m, 3n), G: (3m, 3m), row 3i+k, column 3j+l,

with u [m] the displacements of the n vertices and t [Pa] the tractions of the m traction
copies of a :class:`.sharp.TractionLayout` (m = n and i = j = vertex on a smooth surface;
copies of a vertex on a sharp edge are collocated at points inside their faces). G is
assembled for E = 1 Pa (divide by E for a real material); H is dimensionless. Integration
classes per (collocation point, element) pair:

* far: the 3-point (degree 2) rule for every pair, evaluated as dense (nodes x quadrature
  points) blocks and scattered to nodes with a sparse product;
* near (node-to-element distance below 2 element sizes, node not on the element): the far
  contribution is replaced by the 7-point rule on 4**level sub-triangles, level 0, 1, 2 by
  distance / element size (see NEAR_CLASSES); the pairs come from a k-d tree;
* touching (node is a corner): G by a Duffy transform; H off-diagonal terms the same way
  (on a flat element dr/dn = 0 and N_b vanishes at the node, so the integrand is 1/r);
* own element of a point inside it: G by Duffy on the three sub-triangles at the point; H
  as N_a(x) S + ∫ T* (N_a(y) - N_a(x)) dS, the second (weakly singular) by the same rule;
* diagonal blocks of H (free term + strongly singular part; S above) from the rigid-body
  identity: a rigid translation produces no traction, so every block row of H sums to zero.

Quadrature errors of these settings are ~1e-5 relative to a much finer reference (measured
on icospheres), far below the discretisation error of flat linear elements.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from . import far_kernel
from .geometry import closest_point_barycentric, face_normals_areas
from .kernels import U_PAIRS, kelvin_stack
from .memory import zeroed
from .quadrature import duffy_rule, subdivided_rule, triangle_rule
from .sharp import COLLOCATION_SHIFT, SHARP_ANGLE, TractionLayout, offnode_bary, traction_layout

#: (max distance / element size, subdivision level, rule degree) of the near classes,
#: nearest first; pairs beyond the last limit use the far rule of degree FAR_DEGREE
NEAR_CLASSES = ((0.35, 2, 5), (0.9, 1, 5), (2.0, 0, 5))
FAR_DEGREE = 2
DUFFY_ORDER = 7
#: Gauss points per direction of the Duffy rule on the three sub-triangles around a
#: collocation point inside a face: two of them are slivers (the point is 0.2 of a height
#: from two edges); at 7 the patch test misses by up to 9 % at edge copies, at 14 by 0.1 %
OFFNODE_DUFFY_ORDER = 14
_CHUNK_POINTS = 32_000  # (source, quadrature point) pairs per kernel block: stays in cache
WORKERS = min(2, os.cpu_count() or 1)
#: a worker thread beyond the first is started only for a core this idle (1 - its share of
#: the 1-minute load average): the blocks are many short numpy operations, and threads
#: taking turns at the GIL on cores other jobs hold are slower than one (measured at load
#: ~4 on 2 cores, 800 nodes: 1.0 s with one worker, 1.33-1.57 s with two)
IDLE_CORE = 0.5
#: threads of the compiled far pass: each takes a contiguous range of collocation points,
#: whose columns of H and G no other thread writes, so the matrices are the same bit for bit
#: with any count. (800 nodes on this project's 2-core machine: 0.153 s on one thread,
#: 0.078-0.091 s on two, with the matrices' pages mapped beforehand, see ``memory.zeroed``:
#: first writes to lazily mapped pages from two threads at once made it three times slower.)
FAR_THREADS = min(2, os.cpu_count() or 1)
#: near-pair search: faces bucketed by size at these quantiles of the face size
SIZE_QUANTILES = (0.5, 0.9, 0.99)


def settings() -> tuple:
    """The quadrature and traction-copy settings (part of the compliance cache key)."""
    return (FAR_DEGREE, NEAR_CLASSES, DUFFY_ORDER, OFFNODE_DUFFY_ORDER, float(SHARP_ANGLE),
            COLLOCATION_SHIFT)


def assemble(vertices: np.ndarray, faces: np.ndarray, nu: float,
             layout: TractionLayout | None = None,
             h_storage: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Assemble H (3m, 3n) [-] and G (3m, 3m) [m/Pa for E = 1 Pa] for a closed surface.

    Both are returned Fortran-ordered (row 3i+k: collocation point i, component k).
    ``h_storage``: a zeroed C-ordered (3n + b, 3m + b) array (``memory.zeroed``) whose
    top-left block receives H's transpose, so a system bordered by b rows and columns can be
    factorised in H's own memory (``ElastostaticBEM.compliance_factors``) without a copy.

    Args:
        vertices: (n, 3) node coordinates [m], validated by :func:`.geometry.as_mesh`.
        faces: (F, 3) int64 outward counter-clockwise triangles.
        nu: Poisson's ratio.
        layout: the traction copies; None is the nodal layout (m = n, continuous tractions).
    """
    v, f = vertices, faces
    if layout is None:
        layout = traction_layout(v, f, sharp_angle=np.pi)
    n, m = len(v), layout.m
    normals, areas = face_normals_areas(v, f)
    # filled as their C-ordered transposes, returned as Fortran-ordered views: LAPACK
    # factorises them (and takes G as right-hand sides) without transposing copies
    ht = zeroed((3 * n, 3 * m)) if h_storage is None else h_storage[:3 * n, :3 * m]
    gt = zeroed((3 * m, 3 * m))
    if _far_compiled() and far_kernel.pair_pass is not None:
        _compiled_passes(v, f, normals, areas, nu, layout, ht, gt)
    else:       # numpy (numba off), or one pass compiled and the other not (tests)
        _far_pass(v, f, normals, areas, nu, layout, ht, gt)
        if far_kernel.pair_pass is not None:
            _compiled_passes(v, f, normals, areas, nu, layout, ht, gt, far=False)
        else:
            rows, gcols, hcols, gvals, hvals = _correction_terms(v, f, normals, areas, nu, layout)
            # added in place (a bincount would build and add a second dense matrix of each)
            np.add.at(gt, (gcols, rows), gvals)
            np.add.at(ht, (hcols, rows), hvals)
    return _finished(ht, gt, f, layout)


def _finished(ht, gt, f, layout) -> tuple[np.ndarray, np.ndarray]:
    """H and G (Fortran-ordered views) once the rigid-body identity completed H's diagonal."""
    _rigid_body_diagonal(ht, f, layout)
    return ht.T, gt.T


def _far_compiled() -> bool:
    """The compiled far pass is there and written for the far rule's number of points."""
    return far_kernel.far_pass is not None and len(triangle_rule(FAR_DEGREE)[1]) == far_kernel.FAR_POINTS


def blocks(a: np.ndarray, shape) -> np.ndarray:
    """``a`` reshaped to ``shape`` as a view (writes reach ``a``; H inside a bordered array is
    not contiguous, and a reshape that had to copy would lose them)."""
    out = a.reshape(shape)
    if out.size and not np.may_share_memory(out, a):
        raise RuntimeError("internal: a BEM matrix block view would be a copy")
    return out


def _compiled_passes(v, f, normals, areas, nu, layout, ht, gt, far: bool = True) -> None:
    """The far pass and the corrections (``far_kernel``), each on ``FAR_THREADS`` threads
    that own contiguous ranges of collocation points (their columns of ``ht`` and ``gt``).

    Every entry gets its terms in the serial order (far rule, then the correction rules in
    turn, pairs in order), so the matrices are the same bit for bit with any thread count.
    The correction pairs are found (Python and scipy, holding the GIL) while the far pass
    runs (compiled, without it). ``far`` False: the corrections only."""
    m = layout.m
    count = FAR_THREADS if m >= 2 * FAR_THREADS else 1
    bounds = np.linspace(0, m, count + 1).round().astype(np.int64)
    ranges = list(zip(bounds[:-1].tolist(), bounds[1:].tolist()))
    x, corner = layout.points, layout.corner_copy
    bary, w = triangle_rule(FAR_DEGREE)

    def far_rule(span):
        far_kernel.far_pass(v, f, normals, areas, nu, x, corner, bary, w, ht, gt, *span)

    def corrections(span, rules):
        for node, face, rb, rw, (gs, hs) in rules:
            mine = (node >= span[0]) & (node < span[1])
            far_kernel.pair_pass(v, f, normals, areas, nu, x, corner, node[mine], face[mine],
                                 rb, rw, gs, hs, ht, gt)

    if count == 1:
        if far:
            far_rule(ranges[0])
        corrections(ranges[0], _correction_rules(v, f, layout))
        return
    with ThreadPoolExecutor(max_workers=count) as pool:
        running = [pool.submit(far_rule, span) for span in ranges] if far else []
        rules = list(_correction_rules(v, f, layout))
        for job in running:
            job.result()
        for job in [pool.submit(corrections, span, rules) for span in ranges]:
            job.result()


def _far_pass(v, f, normals, areas, nu, layout, ht, gt) -> None:
    """Every (collocation point, element) pair with the far rule, in blocks of consecutive
    points (numpy, or the compiled pass on one thread; ``_compiled_passes`` where numba is
    installed).

    Kernel arrays are (quadrature point, source) with the short source axis innermost: each
    kernel component is then one C-ordered (Q, mm) slab, and a sparse (nodes, Q) matrix of
    the rule's shape-function weights (quadrature point (q, e) -> vertex f[e, a] (H) or copy
    corner_copy[e, a] (G), weight bary[q, a]) takes it to the nodes in one product: no
    corner array and no transposed copy of the kernel values (those took longer than the
    kernels themselves).
    """
    n, nf, m = len(v), len(f), layout.m
    x = layout.points
    bary, w = triangle_rule(FAR_DEGREE)
    if _far_compiled():
        far_kernel.far_pass(v, f, normals, areas, nu, x, layout.corner_copy, bary, w, ht, gt, 0, m)
        return
    q = len(w)
    y = np.einsum("qa,fad->dqf", bary, v[f]).reshape(3, q * nf, 1)    # (3, Q, 1)
    point = np.arange(q * nf).reshape(q, 1, nf)                         # (q, 1, F): q*F + e
    point = np.broadcast_to(point, (q, 3, nf)).ravel()
    weight = np.broadcast_to(bary[:, :, None], (q, 3, nf)).ravel()      # [q, a, e]
    hweights = sp.csr_matrix((weight, (np.broadcast_to(f.T, (q, 3, nf)).ravel(), point)),
                             shape=(n, q * nf))                         # (n, Q)
    gweights = sp.csr_matrix((weight, (np.broadcast_to(layout.corner_copy.T, (q, 3, nf)).ravel(),
                                       point)), shape=(m, q * nf))      # (m, Q)
    g4 = blocks(gt, (m, 3, m, 3))        # [c, l, i, k] = G[3i+k, 3c+l]
    h4 = blocks(ht, (n, 3, m, 3))        # [j, l, i, k] = H[3i+k, 3j+l]
    step = max(1, _CHUNK_POINTS // (nf * q))
    nrm = np.tile(normals.T, (1, q))[:, :, None]                        # (3, Q, 1)
    wj = (w[:, None] * areas[None, :]).reshape(q * nf, 1)               # (Q, 1)
    # normals and weights broadcast to the block shape once (a broadcast operand with an
    # inner axis of mm ~ 6 would make every kernel operation a loop of short rows)
    wide = {}

    def block(s: int) -> None:
        """Columns of collocation points s .. s + step into ``gt`` and ``ht``."""
        e = min(m, s + step)
        mm = e - s
        if mm not in wide:
            wide[mm] = (np.ascontiguousarray(np.broadcast_to(nrm, (3, q * nf, mm))),
                        np.ascontiguousarray(np.broadcast_to(wj, (q * nf, mm))))
        nrm_b, wj_b = wide[mm]
        dx = y - x[s:e].T[:, None, :]                                   # (3, Q, mm)
        k = kelvin_stack(dx, nrm_b, wj_b, nu)                           # (15, Q, mm)
        for row, (a, b) in enumerate(U_PAIRS):
            gnodal = gweights @ k[row]                                  # (m, mm)
            g4[:, b, s:e, a] = gnodal
            if a != b:
                g4[:, a, s:e, b] = gnodal
        for a in range(3):
            for b in range(3):
                h4[:, b, s:e, a] = hweights @ k[6 + 3 * a + b]

    _run_blocks(block, range(0, m, step))


def workers() -> int:
    """Threads for the assembly blocks: ``WORKERS``, fewer when the machine's other cores
    are busy (one per core at least ``IDLE_CORE`` idle, the first always; where the load
    average is unknown, ``WORKERS``). The results never depend on it."""
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):       # Windows has no load average
        return WORKERS
    idle = (os.cpu_count() or 1) - load             # cores' worth of idle time
    return max(1, min(WORKERS, int(np.floor(idle + 1.0 - IDLE_CORE))))


def _run_blocks(fn, starts) -> list:
    """Run fn over block starts on up to ``workers()`` threads (numpy releases the GIL in
    its loops); results in block order, so the outcome does not depend on scheduling."""
    starts = list(starts)
    count = workers()
    if count <= 1 or len(starts) < 4:
        return [fn(s) for s in starts]
    with ThreadPoolExecutor(max_workers=count) as pool:
        return list(pool.map(fn, starts))


def near_pairs(v: np.ndarray, f: np.ndarray, layout: TractionLayout | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(point, face, class) of the pairs needing better than the far rule (touching excluded:
    a point at a vertex touches that vertex's faces, a point inside a face touches that face).

    Returns point (P,), face (P,) int64 and cls (P,) int index into :data:`NEAR_CLASSES`;
    points are those of ``layout`` (None: the vertices).
    """
    if layout is None:
        layout = traction_layout(v, f, sharp_angle=np.pi)
    x = layout.points
    edges = np.stack([v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 1]],
                      v[f[:, 0]] - v[f[:, 2]]], axis=1)
    size = np.linalg.norm(edges, axis=2).max(axis=1)                    # (F,)
    cent = v[f].mean(axis=1)
    # candidates by centroid distance, faces bucketed by size so that a few large faces
    # do not widen the search for all (closest distance >= centroid distance - size)
    edges_q = np.quantile(size, list(SIZE_QUANTILES))
    bucket = np.searchsorted(edges_q, size)
    node_tree = cKDTree(x)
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
    own = layout.face[node]
    touching = np.where(own < 0, np.any(f[face] == layout.vertex[node][:, None], axis=1),
                        face == own)
    node, face = node[~touching], face[~touching]
    tri = v[f[face]]
    bc = closest_point_barycentric(x[node], tri[:, 0], tri[:, 1], tri[:, 2])
    dist = np.linalg.norm(np.einsum("pa,pad->pd", bc, tri) - x[node], axis=1)
    ratio = dist / size[face]
    limits = np.array([c[0] for c in NEAR_CLASSES])
    cls = np.searchsorted(limits, ratio, side="right")
    keep = cls < len(NEAR_CLASSES)
    return node[keep], face[keep], cls[keep]


def _pair_terms(v, f, normals, areas, nu, layout, node, face, bary, w, shapes=None):
    """G and H contributions of a rule (bary (q, 3), w (q,)) on pairs (point, face).

    ``shapes`` is None (the shape functions are ``bary``) or (G shapes, H shapes), each
    (q, 3): the factors multiplying the kernels. Returns rows, G cols, H cols (int64) and G,
    H values, each flattened from (9, P, 3) (blocks of pairs are evaluated in turn to keep
    the kernel arrays in cache).
    """
    gs, hs = (bary, bary) if shapes is None else shapes
    if len(node) == 0:
        return (np.zeros(0, dtype=np.int64),) * 3 + (np.zeros(0),) * 2
    step = max(1, _CHUNK_POINTS // len(w))
    parts = _run_blocks(lambda s: _pair_block(v, f, normals, areas, nu, layout, node[s:s + step],
                                              face[s:s + step], bary, w, gs, hs),
                        range(0, len(node), step))
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(5))


def _pair_block(v, f, normals, areas, nu, layout, node, face, bary, w, gs, hs):
    """One block of :func:`_pair_terms`: P pairs (point (P,), face (P,)) -> rows, G cols, H
    cols, G, H values, each (9 P 3,) (G [m/Pa for E = 1 Pa], H [-])."""
    tri = v[f[face]]                                                    # (P, 3, 3)
    y = np.matmul(bary, tri)                                           # (P, q, 3)
    dx = (y - layout.points[node][:, None, :]).transpose(2, 0, 1)      # (3, P, q)
    k = kelvin_stack(dx, normals[face].T[:, :, None], areas[face][:, None] * w[None, :], nu)
    gcorner = k[:6] @ gs                                                # (6, P, 3)
    hcorner = k[6:] @ hs                                                # (9, P, 3)
    p = len(node)
    gfull = np.empty((9, p, 3))
    for row, (a, b) in enumerate(U_PAIRS):
        gfull[3 * a + b] = gcorner[row]
        gfull[3 * b + a] = gcorner[row]
    kk = np.arange(9)
    rows = 3 * node[None, :, None] + (kk // 3)[:, None, None]
    gcols = 3 * layout.corner_copy[face][None, :, :] + (kk % 3)[:, None, None]
    hcols = 3 * f[face][None, :, :] + (kk % 3)[:, None, None]
    rows = np.broadcast_to(rows, (9, p, 3))
    return rows.ravel(), gcols.ravel(), hcols.ravel(), gfull.ravel(), hcorner.ravel()


def _offnode_rule(c: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Duffy rule on the three sub-triangles of a face at the collocation point of corner c:
    (bary (3q, 3), weights (3q,), H shapes N_a(y) - N_a(x) (3q, 3))."""
    db, dw = duffy_rule(OFFNODE_DUFFY_ORDER)
    b = offnode_bary(c)
    eye = np.eye(3)
    bary, w = [], []
    for a0 in range(3):
        a1, a2 = (a0 + 1) % 3, (a0 + 2) % 3
        bary.append(db[:, :1] * b + db[:, 1:2] * eye[a1] + db[:, 2:3] * eye[a2])
        w.append(dw * b[a0])                  # the sub-triangle is b[a0] of the face
    bary = np.concatenate(bary)
    return bary, np.concatenate(w), bary - b


def _correction_rules(v, f, layout):
    """The near, touching and own-face corrections (accurate rule minus the far rule already
    added), as (point (P,), face (P,), bary (q,3), signed weights (q,), (G shapes, H shapes)
    (q,3) each) per rule."""
    fb, fw = triangle_rule(FAR_DEGREE)
    node, face, cls = near_pairs(v, f, layout)
    for c, (_, level, degree) in enumerate(NEAR_CLASSES):
        sel = cls == c
        if not np.any(sel):
            continue
        sb, sw = subdivided_rule(level, degree)
        bary = np.concatenate([sb, fb])
        yield node[sel], face[sel], bary, np.concatenate([sw, -fw]), (bary, bary)
    db, dw = duffy_rule(DUFFY_ORDER)
    allf = np.arange(len(f))
    for a in range(3):
        perm = [(j - a) % 3 for j in range(3)]
        bary = np.concatenate([db[:, perm], fb])
        nodal = layout.face[f[:, a]] < 0          # the vertex is its own collocation point
        yield f[nodal, a], allf[nodal], bary, np.concatenate([dw, -fw]), (bary, bary)
    for c in range(3):
        src = np.flatnonzero(layout.corner == c)
        if len(src) == 0:
            continue
        ob, ow, oh = _offnode_rule(c)
        bary = np.concatenate([ob, fb])
        yield src, layout.face[src], bary, np.concatenate([ow, -fw]), (bary, np.concatenate([oh, fb]))


def _correction_terms(v, f, normals, areas, nu, layout):
    """``_correction_rules``' terms as rows, G cols, H cols, G and H values (numpy)."""
    parts = [_pair_terms(v, f, normals, areas, nu, layout, node, face, bary, w, shapes)
             for node, face, bary, w, shapes in _correction_rules(v, f, layout)]
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(5))


def _rigid_body_diagonal(ht: np.ndarray, f: np.ndarray, layout: TractionLayout) -> None:
    """Complete each block row of H so it sums to zero (rigid translations carry no traction).

    The missing 3x3 block S of row i (free term and strongly singular part) multiplies u(x_i):
    at a vertex it is the diagonal block; inside a face it is spread over the face's corners
    by the shape functions at the point. ``ht`` is H transposed (C order, (3n, 3m)).
    """
    n, m = layout.n, layout.m
    h4 = blocks(ht, (n, 3, m, 3))        # [j, l, i, k]
    nodal = np.flatnonzero(layout.face < 0)
    jv = layout.vertex[nodal]
    h4[jv, :, nodal, :] = 0.0
    missing = -h4.sum(axis=0)            # (l, i, k)
    h4[jv, :, nodal, :] = missing[:, nodal, :].transpose(1, 0, 2)
    off = np.flatnonzero(layout.face >= 0)
    for a in range(3):
        weight = np.where(layout.corner[off] == a, offnode_bary(0)[0], offnode_bary(0)[1])
        h4[f[layout.face[off], a], :, off, :] += (
            weight[:, None, None] * missing[:, off, :].transpose(1, 0, 2))
