"""Vectorised geometry kernels of the mesh collider (no state; numpy only).

* ``clip_polygons``: one Sutherland-Hodgman step on P convex polygons at once.
* ``overlap_integrals``: exact integrals over P projected triangle-pair overlaps of the
  polynomials the volume, first moment and area of a mesh collider clip need.
* ``point_triangle_distance``: exact distances (N,T) from points to triangles;
  ``segment_distance``: exact distances (N,M) between segments.
* ``inside_count``: how many times points lie behind (below, along the projection axis)
  projected triangles, signed: the winding count of a solid along one direction.

Units: lengths m, areas m^2, volumes m^3. A projected triangle is described by its three
edge lines (``alpha`` (F,3,2), ``beta`` (F,3): ``alpha . u + beta >= 0`` inside, u in the
2-D projection plane) and its height plane (``gamma`` (F,2), ``delta`` (F,): the height
along the projection axis of the point above u is ``gamma . u + delta``).
"""

from __future__ import annotations

import numpy as np


def clip_polygons(poly: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Clip P convex polygons by one half-plane each (``s > 0`` inside).

    Args:
        poly: (P,K,C) vertices in order; channel values are linear along edges (u1, u2,
            height...). A polygon with fewer than K vertices repeats its last one (zero-length
            edges change nothing); an empty one is all zeros.
        s: (P,K) value of the half-plane's linear function at each vertex.
    Returns:
        (P,K+1,C) the clipped polygons in the same form (a convex polygon gains at most one
        vertex per clip). Rows entirely inside are only padded.
    """
    n_poly, k, n_chan = poly.shape
    out = np.concatenate([poly, poly[:, -1:]], axis=1)
    need = (s <= 0.0).any(axis=1)
    if not need.any():
        return out
    p, ss = poly[need], s[need]
    p_next, s_next = np.roll(p, -1, axis=1), np.roll(ss, -1, axis=1)
    inside = ss > 0.0
    cross = inside != (s_next > 0.0)
    t = ss / np.where(cross, ss - s_next, 1.0)
    cand = np.stack([p, p + t[:, :, None] * (p_next - p)], axis=2).reshape(-1, n_chan)
    mask = np.stack([inside, cross], axis=2).reshape(len(p), 2 * k)
    csum = np.cumsum(mask, axis=1)
    count = csum[:, -1]
    # Output slot j takes the (j+1)-th kept candidate (the last one again past the count).
    slot = np.minimum(np.arange(k + 1)[None, :], np.maximum(count - 1, 0)[:, None])
    src = np.minimum((csum[:, None, :] <= slot[:, :, None]).sum(axis=2), 2 * k - 1)
    res = cand[(2 * k) * np.arange(len(p))[:, None] + src]
    res[count == 0] = 0.0
    out[need] = res
    return out


def overlap_integrals(
    tri: np.ndarray, alpha: np.ndarray, beta: np.ndarray, gamma: np.ndarray, delta: np.ndarray
):
    """Integrals over {u in body triangle g and in collider triangle f, h_f(u) > h_g(u)}.

    Args:
        tri: (P,3,3) the body triangles, counter-clockwise in the projection plane, channels
            (u1, u2, h_g) m.
        alpha, beta: (P,3,2), (P,3) the collider triangles' edge lines (module docstring).
        gamma, delta: (P,2), (P,) the collider triangles' height planes.
    Returns:
        area (P,) m^2 of that polygon, ``phi`` (P,) = int (h_f - h_g) du (m^3),
        ``phi_u`` (P,2) = int (h_f - h_g) u du (m^4), ``psi`` (P,) = int (h_f^2 - h_g^2)/2 du
        (m^4). Exact: the polygon is clipped exactly and the integrands (degree <= 2) are
        integrated by the edge-midpoint rule on a fan of triangles.
    """
    poly = tri
    for e in range(3):
        s = np.einsum("pkc,pc->pk", poly[:, :, :2], alpha[:, e]) + beta[:, e, None]
        poly = clip_polygons(poly, s)
    s = np.einsum("pkc,pc->pk", poly[:, :, :2], gamma) + delta[:, None] - poly[:, :, 2]
    poly = clip_polygons(poly, s)
    return _fan_integrals(poly, gamma, delta)


def _fan_integrals(poly, gamma, delta):
    """The four integrals of ``overlap_integrals`` over polygons (P,K,3) (fan from vertex 0)."""
    a = poly[:, :1]
    b, c = poly[:, 1:-1], poly[:, 2:]  # (P,K-2,3)
    tri_area = 0.5 * (
        (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1])
        - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])
    )
    mids = 0.5 * np.stack([a + b, b + c, c + a], axis=2)  # (P,K-2,3 mids,3)
    hf = np.einsum("ptmc,pc->ptm", mids[..., :2], gamma) + delta[:, None, None]
    hg = mids[..., 2]
    f = hf - hg
    w = tri_area / 3.0
    area = tri_area.sum(axis=1)
    phi = (w * f.sum(axis=2)).sum(axis=1)
    phi_u = np.einsum("pt,ptm,ptmc->pc", w, f, mids[..., :2])
    psi = (w * (0.5 * f * (hf + hg)).sum(axis=2)).sum(axis=1)
    return area, phi, phi_u, psi


def point_triangle_distance(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> np.ndarray:
    """Exact Euclidean distances (N,T) m from points p (N,3) to triangles (a, b, c) (T,3) each.

    Inside the triangle's prism the distance is to its plane, else to the nearest edge.
    """
    n = cross_rows(b - a, c - a)
    n_len = np.sqrt((n * n).sum(axis=1))
    unit = n / np.where(n_len > 0.0, n_len, 1.0)[:, None]
    pa = p[:, None, :] - a[None]
    inside = np.ones(pa.shape[:2], dtype=bool)
    best = np.full(pa.shape[:2], np.inf)
    for start, end in ((a, b), (b, c), (c, a)):
        edge = end - start
        rel = p[:, None, :] - start[None]
        inside &= np.einsum("ntc,tc->nt", rel, cross_rows(unit, edge)) >= 0.0
        t = np.clip(
            np.einsum("ntc,tc->nt", rel, edge) / np.maximum((edge * edge).sum(axis=1), 1e-300),
            0.0,
            1.0,
        )
        off = rel - t[:, :, None] * edge[None]
        best = np.minimum(best, (off * off).sum(axis=2))
    plane = np.einsum("ntc,tc->nt", pa, unit)
    inside &= n_len[None] > 0.0
    return np.sqrt(np.where(inside, plane * plane, best))


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (k,3) arrays (np.cross costs more per call on small ones)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Exact distances (N,M) m between segments p0-p1 (N,3) and q0-q1 (M,3): the closest
    parameters of the two lines, clamped to [0, 1] one after the other (Ericson's rule,
    exact for parallel and degenerate segments too)."""
    d1 = (p1 - p0)[:, None, :]
    d2 = (q1 - q0)[None, :, :]
    r = p0[:, None, :] - q0[None, :, :]
    a = (d1 * d1).sum(axis=2)
    e = (d2 * d2).sum(axis=2)
    f = (d2 * r).sum(axis=2)
    c = (d1 * r).sum(axis=2)
    b = (d1 * d2).sum(axis=2)
    denom = a * e - b * b
    tiny = 1e-300
    s = np.where(denom > 1e-12 * a * e, np.clip((b * f - c * e) / np.maximum(denom, tiny), 0.0, 1.0), 0.0)
    t = (b * s + f) / np.maximum(e, tiny)
    s = np.where(t < 0.0, np.clip(-c / np.maximum(a, tiny), 0.0, 1.0),
                 np.where(t > 1.0, np.clip((b - c) / np.maximum(a, tiny), 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    gap = r + s[:, :, None] * d1 - t[:, :, None] * d2
    return np.sqrt((gap * gap).sum(axis=2))


def inside_count(
    u: np.ndarray,
    h: np.ndarray,
    alpha: np.ndarray,
    beta: np.ndarray,
    gamma: np.ndarray,
    delta: np.ndarray,
    sign: np.ndarray,
) -> np.ndarray:
    """Signed count (N,) of projected triangles each point (u (N,2), h (N,)) lies behind.

    ``sign`` (F,) is +1 for a triangle facing along the projection axis, -1 against it:
    for a closed solid the count is 1 inside and 0 outside; for a one-sided surface it is 1
    in its shadow (behind it along the axis).
    """
    edges = np.einsum("nc,fec->nfe", u, alpha) + beta[None]
    within = (edges >= 0.0).all(axis=2)
    below = h[:, None] < u @ gamma.T + delta[None]
    return ((within & below) * sign[None]).sum(axis=1)
