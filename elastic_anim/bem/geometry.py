"""Surface-mesh geometry used by the BEM: the surface check, face data, closest points.

All lengths are in metres (or whatever unit the caller uses consistently); arrays are float64.
"""

from __future__ import annotations

import numpy as np

from ..mesh import validate_mesh
from . import geometry_kernel


def as_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """A BEM surface: :func:`elastic_anim.mesh.validate_mesh` with ``orient="reject"`` and
    ``allow_loose=False`` (every node carries unknowns; callers pass outward surfaces).

    Args: vertices (n, 3) [m]; faces (F, 3) int, counter-clockwise seen from outside.
    Returns (vertices float64 C-contiguous (n, 3), faces int64 (F, 3)).
    """
    return validate_mesh(vertices, faces, orient="reject", allow_loose=False)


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


def _dot3(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Row dot products (m,) of (m, 3) arrays, summed x, y, z in turn (einsum pairs the terms
    in an order of its own, which the compiled loop could not follow on every numpy)."""
    return x[..., 0] * y[..., 0] + x[..., 1] * y[..., 1] + x[..., 2] * y[..., 2]


def closest_point_barycentric(p: np.ndarray, a: np.ndarray, b: np.ndarray,
                              c: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (m, 3) of the closest point on triangles (a, b, c) to points p.

    All inputs (m, 3) (broadcastable). Region tests of the Voronoi diagram of the triangle
    (vertices, edges, face), evaluated for all rows at once (one compiled loop where numba
    is installed: ``geometry_kernel``, the same bits).
    """
    if geometry_kernel.closest is not None:
        arrays = [np.asarray(x, dtype=np.float64) for x in (p, a, b, c)]
        shape = np.broadcast_shapes(*(x.shape for x in arrays))
        if len(shape) == 2 and shape[1] == 3:
            # full-size strided views as they are (read in place), broadcast ones copied out
            rows = [x if x.shape == shape else np.ascontiguousarray(np.broadcast_to(x, shape))
                    for x in arrays]
            out = np.empty(shape)
            geometry_kernel.closest(*rows, out)
            return out
    ab, ac, ap = b - a, c - a, p - a
    bp, cp = p - b, p - c
    d1, d2, d3 = _dot3(ab, ap), _dot3(ac, ap), _dot3(ab, bp)
    d4, d5, d6 = _dot3(ac, bp), _dot3(ab, cp), _dot3(ac, cp)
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
