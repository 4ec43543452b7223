"""BEM proxy of a render mesh and the vertex-interpolation matrix back to it.

The BEM runs on a proxy of a few hundred nodes; displacements reach every render vertex
through ``interpolation_matrix`` (closest point on the proxy, barycentric weights).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ..errors import ParameterError
from .decimate import decimate, triangle_quality
from .geometry import as_mesh, closest_point_barycentric

#: a mesh within budget is its own proxy if its worst triangle is at least this good
MIN_OWN_QUALITY = 0.05
CANDIDATE_FACES = 12


def _subdivide(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1-to-4 midpoint subdivision (same surface, same winding)."""
    n = len(v)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
    uniq, inv = np.unique(key, return_inverse=True)
    mids = 0.5 * (v[uniq // n] + v[uniq % n])
    m = (n + inv).reshape(3, len(f)).T                   # midpoint ids of edges 01, 12, 20
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    m01, m12, m20 = m[:, 0], m[:, 1], m[:, 2]
    nf = np.concatenate([np.stack(t, 1) for t in
                         ((a, m01, m20), (m01, b, m12), (m20, m12, c), (m01, m12, m20))])
    return np.concatenate([v, mids]), nf


def build_proxy(vertices, faces, node_budget: int = 800) -> tuple[np.ndarray, np.ndarray]:
    """Closed manifold proxy surface with at most about ``node_budget`` vertices.

    Args:
        vertices: (n, 3) render-mesh vertices [m]; faces: (F, 3) closed outward triangles.
        node_budget: wanted proxy size (>= 20).

    Returns:
        (proxy_vertices (p, 3) float64, proxy_faces (q, 3) int64). A mesh within budget
        whose triangles are all reasonable is returned unchanged (copied); a larger one is
        decimated by quadric edge collapse; a small mesh of very poor triangles is first
        subdivided, then decimated back to the budget (which evens the triangles out).
    """
    try:
        budget = int(node_budget)
    except (TypeError, ValueError):
        raise ParameterError("node_budget", "must be an integer") from None
    if budget < 20:
        raise ParameterError("node_budget", f"must be at least 20, got {node_budget}")
    v, f = as_mesh(vertices, faces)
    if len(v) <= budget and triangle_quality(v, f).min() >= MIN_OWN_QUALITY:
        return v.copy(), f.copy()
    while len(v) <= budget:
        v, f = _subdivide(v, f)
    pv, pf = decimate(v, f, budget)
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
