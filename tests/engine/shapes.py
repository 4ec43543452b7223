"""Test and benchmark bodies: unions of unit cubes with sharp edges (boxes, L prisms) and a
bumpy, dented blob (non-convex, star-shaped)."""

import numpy as np


def voxel_surface(cells, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed outward surface of a union of unit cubes ``cells`` ((i, j, l) triples), each
    cube face a k x k grid of squares split into two triangles; centred on the origin."""
    cells = set(map(tuple, cells))
    quads = []
    for c in cells:
        for ax in range(3):
            for s in (-1, 1):
                nb = list(c)
                nb[ax] += s
                if tuple(nb) in cells:
                    continue
                a1, a2 = ((ax + 1) % 3, (ax + 2) % 3) if s > 0 else ((ax + 2) % 3, (ax + 1) % 3)
                base = np.array(c, float)
                base[ax] += s > 0
                for i in range(k):
                    for j in range(k):
                        corners = []
                        for di, dj in ((0, 0), (1, 0), (1, 1), (0, 1)):
                            p = base.copy()
                            p[a1] += (i + di) / k
                            p[a2] += (j + dj) / k
                            corners.append(p)
                        quads.append(corners)
    pts = np.array(quads).reshape(-1, 3)
    _, idx, inv = np.unique(np.round(pts * 2 * k).astype(np.int64), axis=0,
                            return_index=True, return_inverse=True)
    q = inv.reshape(-1, 4)
    v = pts[idx]
    return v - v.mean(axis=0), np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


def bumpy_blob(subdivisions: int):
    """A non-convex blob of radius ~1 m and 1 kg: an icosphere with radial bumps and a dent
    (``ElasticBody``; 20 * 4**subdivisions faces)."""
    from elastic_anim.mesh import ElasticBody, icosphere
    v, f = icosphere(1.0, subdivisions)
    d = v / np.linalg.norm(v, axis=1, keepdims=True)
    r = 1.0 + 0.25 * d[:, 0] * d[:, 1] + 0.05 * np.sin(5.0 * d[:, 1]) \
        - 0.18 * np.exp(-((d[:, 2] - 0.7) ** 2 + d[:, 0] ** 2) / 0.08)
    return ElasticBody(d * r[:, None], f, mass=1.0)
