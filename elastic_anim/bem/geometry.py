"""Surface-mesh geometry used by the BEM: checks, face data, volume moments, closest points.

All lengths are in metres (or whatever unit the caller uses consistently); arrays are float64.
"""

from __future__ import annotations

import numpy as np

from ..errors import MeshError, ParameterError


def as_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """Validate a closed, manifold, outward-wound triangle surface.

    Args:
        vertices: (n, 3) float coordinates.
        faces: (F, 3) int vertex indices, counter-clockwise seen from outside.

    Returns:
        (vertices float64 C-contiguous (n, 3), faces int64 (F, 3)).

    Raises:
        ParameterError if the arrays have the wrong shape; MeshError if the surface is not a
        closed, consistently wound, outward-facing 2-manifold or has loose vertices.
    """
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64))
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise ParameterError("vertices",
                             f"expected an (n, 3) array with n >= 4, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
        raise ParameterError("faces", f"expected an (F, 3) integer array, got shape {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise ParameterError("faces", "face indices must be integers")
    f = np.ascontiguousarray(f.astype(np.int64))
    if not np.all(np.isfinite(v)):
        bad = np.flatnonzero(~np.all(np.isfinite(v), axis=1))
        raise MeshError("non_finite", f"{len(bad)} vertices have non-finite coordinates",
                        count=len(bad))
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError("bad_indices", "face indices out of range of the vertex array",
                        count=int(np.sum((f < 0) | (f >= len(v)))))
    unused = np.setdiff1d(np.arange(len(v)), f.ravel())
    if len(unused):
        raise MeshError("non_manifold", f"{len(unused)} vertices are not used by any face "
                        "(delete loose vertices)", count=len(unused))
    normals, areas = face_normals_areas(v, f)
    scale = float(np.ptp(v, axis=0).max())
    degenerate = np.flatnonzero(areas <= 1e-14 * scale * scale)
    if len(degenerate):
        raise MeshError("degenerate_faces", f"{len(degenerate)} faces have zero area",
                        count=len(degenerate), faces=degenerate)
    n = len(v)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = directed[:, 0] * n + directed[:, 1]
    uniq, counts = np.unique(key, return_counts=True)
    if np.any(counts > 1):
        dup = uniq[counts > 1]
        edges = np.stack([dup // n, dup % n], axis=1)
        raise MeshError("inconsistent_winding",
                        f"{len(dup)} edges are used twice in the same direction "
                        "(inconsistent winding or non-manifold)", count=len(dup), edges=edges)
    rev = directed[:, 1] * n + directed[:, 0]
    missing = ~np.isin(rev, uniq)
    if np.any(missing):
        edges = directed[missing]
        raise MeshError("open", f"{int(missing.sum())} boundary edges: the surface is not closed",
                        count=int(missing.sum()), edges=edges)
    vol = volume_moments(v, f)[0]
    if abs(vol) <= 1e-12 * scale ** 3:
        raise MeshError("zero_volume", "the surface encloses no volume")
    if vol < 0:
        raise MeshError("inconsistent_winding",
                        "faces are wound clockwise (normals point inwards); flip the normals")
    return v, f


def face_normals_areas(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals (F, 3) and face areas (F,) [length^2]."""
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    dbl = np.linalg.norm(cr, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        nrm = cr / dbl[:, None]
    return nrm, 0.5 * dbl


def vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (n, 3)."""
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    acc = np.zeros((len(v), 3))
    for k in range(3):
        acc[:, k] = np.bincount(f.ravel(), weights=np.repeat(cr[:, k], 3), minlength=len(v))
    return acc / np.linalg.norm(acc, axis=1, keepdims=True)


def lumped_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Nodal areas (n,): a third of the area of every incident face [length^2]."""
    _, areas = face_normals_areas(v, f)
    return np.bincount(f.ravel(), weights=np.repeat(areas / 3.0, 3), minlength=len(v))


def volume_moments(v: np.ndarray, f: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Volume [L^3], centroid (3,) [L] and second moment ∫ x x^T dV (3, 3) [L^5] about the origin.

    Sums signed tetrahedra (origin, a, b, c); exact for a closed polyhedron.
    """
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    vol6 = np.einsum("ij,ij->i", a, np.cross(b, c))
    vol = vol6.sum() / 6.0
    s = a + b + c
    centroid = (vol6[:, None] * s).sum(axis=0) / 24.0 / vol
    outer = (np.einsum("i,ij,ik->jk", vol6, a, a) + np.einsum("i,ij,ik->jk", vol6, b, b)
             + np.einsum("i,ij,ik->jk", vol6, c, c) + np.einsum("i,ij,ik->jk", vol6, s, s))
    return float(vol), centroid, outer / 120.0


def closest_point_barycentric(p: np.ndarray, a: np.ndarray, b: np.ndarray,
                              c: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (m, 3) of the closest point on triangles (a, b, c) to points p.

    All inputs (m, 3) (broadcastable). Region tests of the Voronoi diagram of the triangle
    (vertices, edges, face), evaluated for all rows at once.
    """
    ab, ac, ap = b - a, c - a, p - a
    bp, cp = p - b, p - c
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        den = 1.0 / (va + vb + vc)
    conds = [
        (d1 <= 0) & (d2 <= 0),
        (d3 >= 0) & (d4 <= d3),
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (d6 >= 0) & (d5 <= d6),
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),
    ]
    m = len(d1)
    one, zero = np.ones(m), np.zeros(m)
    bv = np.select(conds, [zero, one, t_ab, zero, zero, 1 - t_bc], default=vb * den)
    bw = np.select(conds, [zero, zero, zero, one, t_ac, t_bc], default=vc * den)
    bary = np.stack([1.0 - bv - bw, bv, bw], axis=1)
    return np.nan_to_num(bary, nan=1.0 / 3.0)
