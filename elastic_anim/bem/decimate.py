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

LENGTH_WEIGHT = 0.05     # weight of |edge|^2 * mean face area in the collapse cost
MIN_QUALITY = 0.08       # reject collapses creating triangles worse than this (4 sqrt3 A / sum l^2)
MIN_NORMAL_DOT = 0.2     # reject collapses rotating a triangle normal by more than ~78 degrees


def triangle_quality(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """4 sqrt(3) area / sum of squared edge lengths per face (F,): 1 equilateral, 0 degenerate."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    l2 = ((b - a) ** 2).sum(1) + ((c - b) ** 2).sum(1) + ((a - c) ** 2).sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.nan_to_num(2.0 * np.sqrt(3.0) * area2 / l2)


def _edges(f: np.ndarray, n: int) -> np.ndarray:
    """Unique undirected edges (m, 2), a < b, sorted."""
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.unique(np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1]))
    return np.stack([key // n, key % n], axis=1)


def _quadrics(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted plane quadrics summed per vertex: (n, 4, 4)."""
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    nrm = cr / np.maximum(2.0 * area, 1e-300)[:, None]
    plane = np.concatenate([nrm, -np.einsum("ij,ij->i", nrm, v[f[:, 0]])[:, None]], axis=1)
    kf = area[:, None, None] * plane[:, :, None] * plane[:, None, :]        # (F, 4, 4)
    flat = np.repeat(kf.reshape(len(f), 16), 3, axis=0)
    q = np.stack([np.bincount(f.ravel(), weights=flat[:, i], minlength=len(v))
                  for i in range(16)], axis=1)
    return q.reshape(len(v), 4, 4)


def _collapse_targets(v, q, edges, mean_area):
    """Best positions (m, 3) and costs (m,) of collapsing each edge."""
    a, b = edges[:, 0], edges[:, 1]
    qe = q[a] + q[b]
    mid = 0.5 * (v[a] + v[b])
    length2 = ((v[a] - v[b]) ** 2).sum(1)
    reg = 1e-6 * mean_area                                   # keeps flat regions well posed
    mat = qe[:, :3, :3] + reg * np.eye(3)
    rhs = -qe[:, :3, 3] + reg * mid
    det = np.linalg.det(mat)
    ok = np.abs(det) > 1e-300
    x = mid.copy()
    x[ok] = np.linalg.solve(mat[ok], rhs[ok][:, :, None])[:, :, 0]
    far = ((x - mid) ** 2).sum(1) > length2                 # wild optimum: use the midpoint
    x[far] = mid[far]
    xh = np.concatenate([x, np.ones((len(x), 1))], axis=1)
    cost = np.einsum("ei,eij,ej->e", xh, qe, xh)
    return x, np.maximum(cost, 0.0) + LENGTH_WEIGHT * mean_area * length2


def _valid(v, f, edges, x, adj):
    """Edges whose collapse keeps a closed 2-manifold without flipped or crushed triangles."""
    a, b = edges[:, 0], edges[:, 1]
    common = np.asarray(adj[a].multiply(adj[b]).sum(axis=1)).ravel()
    ok = common == 2
    # faces around each endpoint: join edges with the vertex -> face incidence
    n, m = len(v), len(edges)
    corner_face = np.repeat(np.arange(len(f)), 3)
    order = np.argsort(f.ravel(), kind="stable")
    vf_face = corner_face[order]
    start = np.searchsorted(f.ravel()[order], np.arange(n + 1))
    for end, other in ((a, b), (b, a)):
        cnt = start[end + 1] - start[end]
        eid = np.repeat(np.arange(m), cnt)
        pos = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        face = vf_face[np.repeat(start[end], cnt) + pos]
        tri = f[face]
        keep = ~np.any(tri == other[eid][:, None], axis=1)   # faces with both ends vanish
        eid, tri = eid[keep], tri[keep]
        old = v[tri]
        new = old.copy()
        new[tri == end[eid][:, None]] = x[eid]
        n_old = np.cross(old[:, 1] - old[:, 0], old[:, 2] - old[:, 0])
        n_new = np.cross(new[:, 1] - new[:, 0], new[:, 2] - new[:, 0])
        dot = np.einsum("ij,ij->i", n_old, n_new)
        good = dot > MIN_NORMAL_DOT * np.linalg.norm(n_old, axis=1) * np.linalg.norm(n_new, axis=1)
        ln = ((new[:, 1] - new[:, 0]) ** 2).sum(1) + ((new[:, 2] - new[:, 1]) ** 2).sum(1) \
            + ((new[:, 0] - new[:, 2]) ** 2).sum(1)
        qual = 2.0 * np.sqrt(3.0) * np.linalg.norm(n_new, axis=1) / np.maximum(ln, 1e-300)
        good &= qual > MIN_QUALITY
        bad = np.bincount(eid[~good], minlength=m) > 0
        ok &= ~bad
    return ok


def _independent(edges, rank, n):
    """Edges whose rank is minimal over the closed 1-rings of both endpoints."""
    big = np.iinfo(np.int64).max
    m1 = np.full(n, big)
    both = np.concatenate([edges[:, 0], edges[:, 1]])
    r2 = np.concatenate([rank, rank])
    order = np.lexsort((r2, both))
    first = np.ones(len(both), dtype=bool)
    first[1:] = both[order][1:] != both[order][:-1]
    m1[both[order][first]] = r2[order][first]
    nb = np.concatenate([m1[edges[:, 1]], m1[edges[:, 0]]])
    m2 = m1.copy()
    order = np.lexsort((nb, both))
    first[1:] = both[order][1:] != both[order][:-1]
    sel_v, sel_r = both[order][first], nb[order][first]
    m2[sel_v] = np.minimum(m2[sel_v], sel_r)
    return np.flatnonzero(rank == np.minimum(m2[edges[:, 0]], m2[edges[:, 1]]))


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
        edges = _edges(f, n)
        x, cost = _collapse_targets(v, q, edges, mean_area)
        key = ids[edges[:, 0]] * n0 + ids[edges[:, 1]]
        key = np.where(ids[edges[:, 0]] < ids[edges[:, 1]], key,
                       ids[edges[:, 1]] * n0 + ids[edges[:, 0]])
        free = ~np.isin(key, blocked)
        cand = np.flatnonzero(free)
        rank = np.full(len(edges), np.iinfo(np.int64).max // 2)
        order = cand[np.lexsort((cand, cost[cand]))]
        rank[order] = np.arange(len(order))
        sel = _independent(edges, rank, n)
        sel = sel[free[sel]]
        adj = sp.csr_matrix((np.ones(2 * len(edges)), (np.concatenate([edges[:, 0], edges[:, 1]]),
                             np.concatenate([edges[:, 1], edges[:, 0]]))), shape=(n, n))
        ok = _valid(v, f, edges[sel], x[sel], adj)
        blocked = np.union1d(blocked, key[sel[~ok]])
        sel = sel[ok]
        sel = sel[np.argsort(rank[sel])][: n - target]
        if len(sel) == 0:
            if np.any(~ok):
                continue                      # newly blocked collapses: try the next ones
            if len(blocked) and not just_cleared:
                blocked, just_cleared = np.zeros(0, dtype=np.int64), True
                continue                      # the neighbourhoods changed: retry them once
            break
        just_cleared = False
        keep_v, drop_v = edges[sel, 0], edges[sel, 1]
        v[keep_v] = x[sel]
        q[keep_v] = q[keep_v] + q[drop_v]
        remap = np.arange(n)
        remap[drop_v] = keep_v
        f = remap[f]
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
        alive = np.ones(n, dtype=bool)
        alive[drop_v] = False
        new_index = np.cumsum(alive) - 1
        v, f, q, ids = v[alive], new_index[f], q[alive], ids[alive]
    return v, f
