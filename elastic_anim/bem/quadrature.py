"""Quadrature rules on the reference triangle, in barycentric coordinates.

A rule is ``(bary, w)``: ``bary`` (q, 3) barycentric coordinates (the linear shape functions
N0, N1, N2 at the points), ``w`` (q,) weights summing to 1, so that
``∫_T f dS ≈ area(T) * sum(w * f(bary @ corners))``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def _orbit(a: float, b: float) -> list[list[float]]:
    """The three barycentric points (3, 3) of the symmetric orbit (a, b, b)."""
    return [[a, b, b], [b, a, b], [b, b, a]]


@lru_cache(maxsize=None)
def triangle_rule(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric Gauss rule exact to ``degree`` (1: 1 point, 2: 3 points, 5: 7 points)."""
    if degree <= 1:
        return np.full((1, 3), 1.0 / 3.0), np.ones(1)
    if degree == 2:
        return np.array(_orbit(2.0 / 3.0, 1.0 / 6.0)), np.full(3, 1.0 / 3.0)
    a1, b1, w1 = 0.059715871789770, 0.470142064105115, 0.132394152788506
    a2, b2, w2 = 0.797426985353087, 0.101286507323456, 0.125939180544827
    bary = np.array([[1 / 3, 1 / 3, 1 / 3]] + _orbit(a1, b1) + _orbit(a2, b2))
    w = np.array([0.225] + [w1] * 3 + [w2] * 3)
    return bary, w / w.sum()


@lru_cache(maxsize=None)
def subdivided_rule(level: int, degree: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """The ``degree`` rule on each of the 4**level congruent sub-triangles (midpoint splits)."""
    tris = np.eye(3)[None]  # (1, 3 corners, 3 bary)
    for _ in range(level):
        c0, c1, c2 = tris[:, 0], tris[:, 1], tris[:, 2]
        m01, m12, m20 = (c0 + c1) / 2, (c1 + c2) / 2, (c2 + c0) / 2
        tris = np.concatenate([np.stack(t, axis=1) for t in
                               ((c0, m01, m20), (m01, c1, m12), (m20, m12, c2), (m01, m12, m20))])
    bary, w = triangle_rule(degree)
    pts = np.einsum("qa,sab->sqb", bary, tris).reshape(-1, 3)
    return pts, np.tile(w, len(tris)) / len(tris)


@lru_cache(maxsize=None)
def duffy_rule(order: int) -> tuple[np.ndarray, np.ndarray]:
    """Rule for integrands with a 1/r singularity at corner 0 (Duffy: square -> triangle).

    y(u, v) = P0 + u (P1 - P0) + u v (P2 - P1), dS = 2 A u du dv; the factor u cancels 1/r.
    ``order`` Gauss-Legendre points in each direction; weights include u and sum to 1.
    """
    x, wx = np.polynomial.legendre.leggauss(order)
    x, wx = (x + 1) / 2, wx / 2
    u, v = np.meshgrid(x, x, indexing="ij")
    wu, wv = np.meshgrid(wx, wx, indexing="ij")
    u, v, w = u.ravel(), v.ravel(), (wu * wv * u * 2.0).ravel()
    bary = np.stack([1 - u, u * (1 - v), u * v], axis=1)
    return bary, w
