"""BEM proxy of a render mesh and the vertex-interpolation matrix back to it.

The BEM runs on a proxy of a few hundred nodes; displacements reach every render vertex
through ``interpolation_matrix`` (closest point on the proxy, barycentric weights).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ..errors import ParameterError
from ..mesh import edge_index, edges_of
from .decimate import decimate, triangle_quality
from .geometry import as_mesh, closest_point_barycentric

#: a mesh within budget is its own proxy if its worst triangle is at least this good
MIN_OWN_QUALITY = 0.1
#: ... and no edge is longer than this many target edge lengths
MAX_OWN_EDGE = 3.0
#: coarser meshes are subdivided until they have at least budget / MIN_NODES_DIVISOR nodes
MIN_NODES_DIVISOR = 4
CANDIDATE_FACES = 12
#: a decimated proxy may end this much over the budget, no more
MAX_OVER_BUDGET = 1.25
#: smallest node budget accepted
MIN_BUDGET = 20
#: before decimation, edges longer than this many target lengths are split ...
SPLIT_LENGTH = 4.0 / 3.0
#: ... in at most this many rounds
SPLIT_ROUNDS = 16


def _split_edges(v: np.ndarray, f: np.ndarray, split: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split the marked edges at their midpoints (conforming red-green refinement).

    Args:
        v: (n, 3); f: (F, 3); split: (m,) bool over the edges of :func:`mesh.edge_index`.
    Returns (vertices, faces), same surface and winding; all-True is 1-to-4 subdivision.
    """
    n = len(v)
    edges, fe = edge_index(f, n)
    mid_id = np.full(len(edges), -1)
    mid_id[split] = n + np.arange(split.sum())
    mids = 0.5 * (v[edges[split, 0]] + v[edges[split, 1]])
    marked = split[fe]                                             # (F, 3) edges 01, 12, 20
    count = marked.sum(axis=1)
    # rotate faces: one marked edge -> it is 01; two -> the unmarked one is 20
    shift = np.zeros(len(f), dtype=np.int64)
    one, two = count == 1, count == 2
    shift[one] = np.argmax(marked[one], axis=1)
    shift[two] = (np.argmin(marked[two], axis=1) + 1) % 3
    rot = (shift[:, None] + np.arange(3)) % 3
    rows = np.arange(len(f))[:, None]
    fr, mr = f[rows, rot], mid_id[fe][rows, rot]
    a, b, c = fr[:, 0], fr[:, 1], fr[:, 2]
    mab, mbc, mca = mr[:, 0], mr[:, 1], mr[:, 2]
    parts = [fr[count == 0]]
    s = one
    parts += [np.stack([a[s], mab[s], c[s]], 1), np.stack([mab[s], b[s], c[s]], 1)]
    s = two
    parts += [np.stack([mab[s], b[s], mbc[s]], 1), np.stack([a[s], mab[s], mbc[s]], 1),
              np.stack([a[s], mbc[s], c[s]], 1)]
    s = count == 3
    parts += [np.stack(t, 1) for t in ((a[s], mab[s], mca[s]), (mab[s], b[s], mbc[s]),
                                        (mca[s], mbc[s], c[s]), (mab[s], mbc[s], mca[s]))]
    return np.concatenate([v, mids]), np.concatenate(parts)


def _edge_lengths(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Lengths (m,) of the unique edges, in :func:`mesh.edges_of` order [m]."""
    edges = edges_of(f, len(v))
    return np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)


def target_edge_length(v: np.ndarray, f: np.ndarray, nodes: int) -> float:
    """Edge length of an equilateral mesh of the same area with ``nodes`` vertices [m]."""
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]),
                                axis=1).sum()
    return float(np.sqrt(4.0 * area / (np.sqrt(3.0) * 2.0 * nodes)))


def build_proxy(vertices, faces, node_budget: int = 800) -> tuple[np.ndarray, np.ndarray]:
    """Closed manifold proxy surface with at most about ``node_budget`` vertices.

    Args:
        vertices: (n, 3) render-mesh vertices [m]; faces: (F, 3) closed outward triangles.
        node_budget: wanted proxy size (>= 20).

    Returns:
        (proxy_vertices (p, 3) float64, proxy_faces (q, 3) int64), on the same surface up to
        the decimation error. A mesh within budget, not coarser than budget / 4 nodes, with
        no very poor or very long triangle is returned unchanged (copied). Otherwise it is
        refined (1-to-4 subdivision while too coarse, then splitting of the edges longer than
        4/3 of the target length) and decimated by quadric edge collapse to the budget,
        which also evens the triangles out. Raises MeshError if the input is not a closed,
        consistently wound manifold.
    """
    try:
        budget = int(node_budget)
    except (TypeError, ValueError):
        raise ParameterError("node_budget", "must be an integer") from None
    if budget < MIN_BUDGET:
        raise ParameterError("node_budget", f"must be at least {MIN_BUDGET}, got {node_budget}")
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if f.ndim == 2 and f.size and np.issubdtype(f.dtype, np.integer) and v.ndim == 2 \
            and f.min() >= 0 and f.max() < len(v):
        used = np.unique(f)                       # drop loose vertices of the render mesh
        if len(used) < len(v):
            remap = np.full(len(v), -1)
            remap[used] = np.arange(len(used))
            v, f = v[used], remap[f]
    v, f = as_mesh(v, f)
    length = target_edge_length(v, f, budget)
    if (budget // MIN_NODES_DIVISOR <= len(v) <= budget
            and triangle_quality(v, f).min() >= MIN_OWN_QUALITY
            and _edge_lengths(v, f).max() <= MAX_OWN_EDGE * length):
        return v.copy(), f.copy()
    while len(v) < budget // MIN_NODES_DIVISOR:
        v, f = _split_edges(v, f, np.ones(len(_edge_lengths(v, f)), dtype=bool))
    for _ in range(SPLIT_ROUNDS):
        split = _edge_lengths(v, f) > SPLIT_LENGTH * length
        if not np.any(split):
            break
        v, f = _split_edges(v, f, split)
    pv, pf = decimate(v, f, budget)
    if len(pv) > MAX_OVER_BUDGET * budget:
        # the dense BEM grows as nodes^2 in memory: never go on with a proxy far over budget
        raise ParameterError(
            "node_budget", f"the mesh could only be reduced to {len(pv)} BEM nodes, far over "
            f"the budget of {budget}; apply a Remesh or Decimate modifier to a copy of it")
    return as_mesh(pv, pf)


def interpolation_matrix(proxy_vertices, proxy_faces, render_vertices) -> sp.csr_matrix:
    """Sparse (n_render, n_proxy) matrix of barycentric weights of the closest proxy points.

    Row i holds the three barycentric coordinates of the point of the proxy surface closest
    to render vertex i (candidates: the ``CANDIDATE_FACES`` triangles with the nearest
    centroids). Rows sum to 1; fields linear on a proxy triangle are reproduced exactly.
    ``u_render = W @ u_proxy`` for (n_proxy, 3) displacements.
    """
    pv = np.asarray(proxy_vertices, dtype=np.float64)
    pf = np.asarray(proxy_faces, dtype=np.int64)
    rv = np.asarray(render_vertices, dtype=np.float64)
    if rv.ndim != 2 or rv.shape[1] != 3:
        raise ParameterError("render_vertices", f"expected an (n, 3) array, got {rv.shape}")
    if not np.all(np.isfinite(rv)):
        raise ParameterError("render_vertices", "contains non-finite values")
    if pv.ndim != 2 or pv.shape[1] != 3 or pf.ndim != 2 or pf.shape[1] != 3 or len(pf) == 0:
        raise ParameterError("proxy_faces", "expected (p, 3) vertices and (q, 3) faces")
    m = len(rv)
    k = min(CANDIDATE_FACES, len(pf))
    tri = pv[pf]                                            # (q, 3, 3)
    _, cand = cKDTree(tri.mean(axis=1)).query(rv, k=k)
    cand = cand.reshape(m, k)
    t = tri[cand.ravel()]
    p = np.repeat(rv, k, axis=0)
    bary = closest_point_barycentric(p, t[:, 0], t[:, 1], t[:, 2])
    d2 = ((np.einsum("ia,iad->id", bary, t) - p) ** 2).sum(axis=1).reshape(m, k)
    best = np.argmin(d2, axis=1)
    pick = np.arange(m) * k + best
    data = bary[pick]
    cols = pf[cand[np.arange(m), best]]
    return sp.csr_matrix((data.ravel(), cols.ravel(), np.arange(0, 3 * m + 1, 3)),
                         shape=(m, len(pv)))
