"""Test and benchmark bodies with sharp edges: unions of unit cubes (boxes, L prisms)."""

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
