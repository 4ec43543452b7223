"""Quadric edge-collapse decimation of closed manifold triangle meshes, in numpy batches.

Each round scores every edge (Garland-Heckbert quadric error of the best position plus a
length term that keeps triangles well shaped), discards collapses that would break the
manifold (link condition) or flip / crush a triangle, and collapses at once a set of edges
whose endpoints are pairwise non-adjacent (their stars are disjoint, so the collapses do not
interact). The set is the edges whose rank is the minimum over the closed 1-rings of both
endpoints. Rounds repeat until the vertex budget is reached.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..mesh import edges_of
from . import decimate_kernel

LENGTH_WEIGHT = 0.05     # weight of |edge|^2 * mean face area in the collapse cost
MIN_QUALITY = 0.08       # reject collapses creating triangles worse than this (4 sqrt3 A / sum l^2)
#: independent-set passes per round (more: fewer rounds, each collapse still locally cheapest)
SELECT_PASSES = 4
SELECT_FRACTION = 0.25
MIN_NORMAL_DOT = 0.2     # reject collapses rotating a triangle normal by more than ~78 degrees
#: Tikhonov weight (times the mean face area) pulling a collapse target to the edge midpoint
TARGET_REGULARIZATION = 1e-6
TINY = 1e-300            # floor of divisors that may be zero


def triangle_quality(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """4 sqrt(3) area / sum of squared edge lengths per face (F,) of vertices v (n, 3) and
    faces f (F, 3): 1 equilateral, 0 degenerate."""
    tri = v[f]
    return _quality(tri, np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))


def _quadrics(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted plane quadrics summed per vertex: (n, 4, 4)."""
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    nrm = cr / np.maximum(2.0 * area, TINY)[:, None]
    plane = np.concatenate([nrm, -np.einsum("ij,ij->i", nrm, v[f[:, 0]])[:, None]], axis=1)
    kf = area[:, None, None] * plane[:, :, None] * plane[:, None, :]        # (F, 4, 4)
    flat = np.repeat(kf.reshape(len(f), 16), 3, axis=0)
    q = np.stack([np.bincount(f.ravel(), weights=flat[:, i], minlength=len(v))
                  for i in range(16)], axis=1)
    return q.reshape(len(v), 4, 4)


def _collapse_targets(v, q, edges, mean_area):
    """Best positions (m, 3) and costs (m,) of collapsing each edge (compiled where numba is:
    ``decimate_kernel``)."""
    if decimate_kernel.collapse_targets is not None:
        x, cost = np.empty((len(edges), 3)), np.empty(len(edges))
        decimate_kernel.collapse_targets(v, q, edges, TARGET_REGULARIZATION * mean_area, TINY,
                                         LENGTH_WEIGHT * mean_area, x, cost)
        return x, cost
    a, b = edges[:, 0], edges[:, 1]
    qe = q[a] + q[b]
    mid = 0.5 * (v[a] + v[b])
    length2 = ((v[a] - v[b]) ** 2).sum(1)
    reg = TARGET_REGULARIZATION * mean_area                  # keeps flat regions well posed
    mat = qe[:, :3, :3] + reg * np.eye(3)
    rhs = -qe[:, :3, 3] + reg * mid
    # symmetric 3x3 solves by cofactors (batched LAPACK calls on 3x3 blocks are slow)
    m00, m01, m02 = mat[:, 0, 0], mat[:, 0, 1], mat[:, 0, 2]
    m11, m12, m22 = mat[:, 1, 1], mat[:, 1, 2], mat[:, 2, 2]
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    ok = np.abs(det) > TINY
    x = mid.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_det = 1.0 / det
        r0, r1, r2 = rhs[:, 0], rhs[:, 1], rhs[:, 2]
        sol = np.stack([c00 * r0 + c01 * r1 + c02 * r2,
                        c01 * r0 + c11 * r1 + c12 * r2,
                        c02 * r0 + c12 * r1 + c22 * r2], axis=1) * inv_det[:, None]
    x[ok] = sol[ok]
    far = ((x - mid) ** 2).sum(1) > length2                 # wild optimum: use the midpoint
    x[far] = mid[far]
    xh = np.concatenate([x, np.ones((len(x), 1))], axis=1)
    cost = np.einsum("ei,eij,ej->e", xh, qe, xh)
    return x, np.maximum(cost, 0.0) + LENGTH_WEIGHT * mean_area * length2


def _group_min(group: np.ndarray, values: np.ndarray, m: int) -> np.ndarray:
    """Minimum of ``values`` per group id (``group`` sorted ascending) -> (m,), inf if empty."""
    out = np.full(m, np.inf)
    if len(group):
        starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])
        out[group[starts]] = np.minimum.reduceat(values, starts)
    return out


def _vertex_faces(f: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex -> face incidence: (faces (3F,), starts (n + 1,)); the faces of vertex i are
    ``faces[starts[i]:starts[i + 1]]`` (ascending)."""
    order = np.argsort(f.ravel(), kind="stable")
    return order // 3, np.searchsorted(f.ravel()[order], np.arange(n + 1))


def _valid(v, f, edges, x, adj, vertex_faces=None):
    """Edges whose collapse keeps a closed 2-manifold without flipped or crushed triangles.

    Quality: the worst triangle of the new star must be at least MIN_QUALITY, or, where the
    star already had a worse one (the slivers at the poles of a UV sphere), not worse than
    that one: collapsing such a region improves it instead of being blocked forever.
    ``vertex_faces``: :func:`_vertex_faces` of ``f`` when the caller has it. Compiled
    where numba is (``decimate_kernel.valid``, the same results).
    """
    if decimate_kernel.valid is not None:
        vf_face, start = vertex_faces if vertex_faces is not None else _vertex_faces(f, len(v))
        ok = np.empty(len(edges), dtype=np.bool_)
        decimate_kernel.valid(v, f, edges, x, adj.indptr, adj.indices, vf_face, start,
                              MIN_QUALITY, MIN_NORMAL_DOT, TINY, ok)
        return ok
    a, b = edges[:, 0], edges[:, 1]
    common = np.asarray(adj[a].multiply(adj[b]).sum(axis=1)).ravel()
    ok = common == 2
    # faces around each endpoint: join edges with the vertex -> face incidence
    n, m = len(v), len(edges)
    vf_face, start = vertex_faces if vertex_faces is not None else _vertex_faces(f, n)
    worst_old = np.full(m, np.inf)
    worst_new = np.full(m, np.inf)
    for end, other in ((a, b), (b, a)):
        cnt = start[end + 1] - start[end]
        eid = np.repeat(np.arange(m), cnt)
        pos = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        face = vf_face[np.repeat(start[end], cnt) + pos]
        tri = f[face]
        old = v[tri]
        n_old = np.cross(old[:, 1] - old[:, 0], old[:, 2] - old[:, 0])
        worst_old = np.minimum(worst_old, _group_min(eid, _quality(old, n_old), m))
        keep = ~np.any(tri == other[eid][:, None], axis=1)   # faces with both ends vanish
        eid, tri, old, n_old = eid[keep], tri[keep], old[keep], n_old[keep]
        new = old.copy()
        new[tri == end[eid][:, None]] = x[eid]
        n_new = np.cross(new[:, 1] - new[:, 0], new[:, 2] - new[:, 0])
        dot = np.einsum("ij,ij->i", n_old, n_new)
        good = dot > MIN_NORMAL_DOT * np.linalg.norm(n_old, axis=1) * np.linalg.norm(n_new, axis=1)
        ok &= ~(np.bincount(eid[~good], minlength=m) > 0)
        worst_new = np.minimum(worst_new, _group_min(eid, _quality(new, n_new), m))
    ok &= worst_new > np.minimum(MIN_QUALITY, worst_old)
    return ok


def _quality(tri: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """4 sqrt(3) area / sum of squared edges of triangles (k, 3, 3) with cross products (k, 3)."""
    l2 = ((tri[:, 1] - tri[:, 0]) ** 2).sum(1) + ((tri[:, 2] - tri[:, 1]) ** 2).sum(1) \
        + ((tri[:, 0] - tri[:, 2]) ** 2).sum(1)
    return 2.0 * np.sqrt(3.0) * np.linalg.norm(normal, axis=1) / np.maximum(l2, TINY)


def _incidence(edges, n):
    """Grouping of the 2m edge ends by vertex: (perm (2m,), starts (n,)); ends of vertex i are
    ``perm[starts[i]:starts[i + 1]]`` into ``concatenate([edges[:, 0], edges[:, 1]])``
    (a counting sort: every vertex of a closed mesh has edges)."""
    both = np.concatenate([edges[:, 0], edges[:, 1]])
    ids = np.arange(1, len(both) + 1)                 # from 1: no explicit zero to drop
    grouping = sp.csr_matrix((ids, (both, ids - 1)), shape=(n, len(both)))
    return grouping.data - 1, grouping.indptr[:-1]


def _independent(edges, rank, n, incidence=None):
    """Edges whose rank is minimal over the closed 1-rings of both endpoints."""
    perm, starts = incidence if incidence is not None else _incidence(edges, n)
    r2 = np.concatenate([rank, rank])
    m1 = np.minimum.reduceat(r2[perm], starts)                  # min rank at each vertex
    nb = np.concatenate([m1[edges[:, 1]], m1[edges[:, 0]]])
    m2 = np.minimum(m1, np.minimum.reduceat(nb[perm], starts))  # ... over its closed 1-ring
    return np.flatnonzero(rank == np.minimum(m2[edges[:, 0]], m2[edges[:, 1]]))


def _select(v, f, edges, x, rank, free, adj, n):
    """Collapses of one round: (valid edge ids with disjoint stars, newly invalid edge ids).

    Up to :data:`SELECT_PASSES` passes: each takes the edges of minimal rank over the closed
    1-rings of both endpoints among those still free, checks them, and locks the closed
    1-rings of the endpoints of the valid ones (their stars must stay disjoint), so one round
    collapses several times more edges than a single pass would.
    """
    big = np.iinfo(np.int64).max // 2
    incidence = _incidence(edges, n)
    vertex_faces = _vertex_faces(f, n)          # f is the same in every pass of the round
    alive = free.copy()
    locked = np.zeros(n, dtype=bool)
    chosen, invalid = [], []
    # later passes only among the cheapest SELECT_FRACTION of the candidates
    cheap = rank < SELECT_FRACTION * np.count_nonzero(free)
    for pas in range(SELECT_PASSES):
        if pas == 1:
            alive &= cheap
        sel = _independent(edges, np.where(alive, rank, big), n, incidence)
        sel = sel[alive[sel]]
        if len(sel) == 0:
            break
        ok = _valid(v, f, edges[sel], x[sel], adj, vertex_faces)
        invalid.append(sel[~ok])
        good = sel[ok]
        chosen.append(good)
        alive[sel] = False
        ends = np.unique(edges[good].ravel())
        locked[ends] = True
        locked[adj[ends].indices] = True
        alive &= ~(locked[edges[:, 0]] | locked[edges[:, 1]])
        if not np.any(alive):
            break
    empty = np.zeros(0, dtype=np.int64)
    return (np.concatenate(chosen) if chosen else empty,
            np.concatenate(invalid) if invalid else empty)


def decimate(vertices: np.ndarray, faces: np.ndarray, target: int,
             max_rounds: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Collapse edges of a closed manifold mesh until it has about ``target`` vertices.

    Args:
        vertices: (n, 3) float; faces: (F, 3) int, closed, manifold, consistently wound.
        target: wanted vertex count (>= 4).

    Returns:
        (vertices (n', 3), faces (F', 3)) with n' close to target (never below it unless
        no valid collapse remains above it).

    Quadrics are accumulated over collapses (error w.r.t. the original surface). Collapses
    found invalid are blocked (by original vertex ids) until a round finds nothing to do.
    """
    v = np.array(vertices, dtype=np.float64)
    f = np.array(faces, dtype=np.int64)
    n0 = len(v)
    ids = np.arange(n0)                       # original id of every current vertex
    mean_area = float(np.mean(0.5 * np.linalg.norm(
        np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)))
    q = _quadrics(v, f)
    blocked = np.zeros(0, dtype=np.int64)
    just_cleared = False
    for _ in range(max_rounds):
        n = len(v)
        if n <= target:
            break
        edges = edges_of(f, n)
        x, cost = _collapse_targets(v, q, edges, mean_area)
        key = ids[edges[:, 0]] * n0 + ids[edges[:, 1]]
        key = np.where(ids[edges[:, 0]] < ids[edges[:, 1]], key,
                       ids[edges[:, 1]] * n0 + ids[edges[:, 0]])
        free = ~np.isin(key, blocked)
        cand = np.flatnonzero(free)
        rank = np.full(len(edges), np.iinfo(np.int64).max // 2)
        order = cand[np.argsort(cost[cand], kind="stable")]   # ties: ascending edge id
        rank[order] = np.arange(len(order))
        adj = sp.csr_matrix((np.ones(2 * len(edges)), (np.concatenate([edges[:, 0], edges[:, 1]]),
                             np.concatenate([edges[:, 1], edges[:, 0]]))), shape=(n, n))
        sel, bad = _select(v, f, edges, x, rank, free, adj, n)
        blocked = np.union1d(blocked, key[bad])
        sel = sel[np.argsort(rank[sel])][: n - target]
        if len(sel) == 0:
            if len(bad):
                continue                      # newly blocked collapses: try the next ones
            if len(blocked) and not just_cleared:
                blocked, just_cleared = np.zeros(0, dtype=np.int64), True
                continue                      # the neighbourhoods changed: retry them once
            break
        just_cleared = False
        v, f, q, ids = _collapse(v, f, q, ids, edges[sel], x[sel])
    return v, f


def _collapse(v, f, q, ids, edges, x):
    """Collapse edges (k, 2) with disjoint stars: edges[:, 0] moves to x (k, 3) [m] and
    takes over the quadric of edges[:, 1], which is removed with its two faces.

    Returns the new (vertices (n - k, 3), faces, quadrics (n - k, 4, 4), original ids).
    """
    n = len(v)
    keep_v, drop_v = edges[:, 0], edges[:, 1]
    v[keep_v] = x
    q[keep_v] = q[keep_v] + q[drop_v]
    remap = np.arange(n)
    remap[drop_v] = keep_v
    f = remap[f]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    alive = np.ones(n, dtype=bool)
    alive[drop_v] = False
    new_index = np.cumsum(alive) - 1
    return v[alive], new_index[f], q[alive], ids[alive]
