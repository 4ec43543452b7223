"""Nearest surface of a static triangle-mesh collider: closest points, tangent planes, sides.

The squash presses each BEM node against the tangent plane of the collider surface nearest
to it (the closest point on the mesh, with the face normal there, or the direction to the
point at an edge or a corner). ``TriangleSurface.nearest`` answers that for many points at
once, exactly (not from sampled points): a k-d tree of face centroids per face-size class
gives, for every point, a bound on its distance, and only the faces whose centroid lies
within that bound plus the class's face radius are measured.

Sides follow the dynamics' mesh colliders: a closed part is a solid (inside = behind its
outward faces), an open part is one-sided (its solid lies behind its faces). The side of a
point is the sign of (point - closest point) . pseudo-normal (the face normal, the sum of
the two face normals at an edge, the angle-weighted normal at a vertex: Baerentzen and
Aanaes 2005), so it is exact on closed manifold parts. A point whose closest point is on the
boundary edge of an open part is outside (beyond the surface's edge, not behind it).
Lengths in metres; arrays float64.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..errors import ParameterError
from .geometry import closest_point_barycentric

#: faces whose bounding radii are within this factor share one k-d tree (size class)
SIZE_CLASS_FACTOR = 2.0
#: a face with area below this fraction of the squared mesh size has no normal: skipped
DEGENERATE_AREA = 1e-14
#: a barycentric coordinate below this is zero (the closest point is on an edge or corner)
BARY_ZERO = 1e-12
#: a size class with at most this many (point, face) pairs is searched without its k-d tree
BRUTE_FORCE_PAIRS = 400_000
#: the distance bound is widened by this factor (and ``ON_SURFACE`` of the size) so that
#: rounding cannot drop the closest face
BOUND_SLACK = 1.0 + 1e-9
#: a point closer than this fraction of the mesh size to the surface uses its pseudo-normal
ON_SURFACE = 1e-12


def _unit(a: np.ndarray) -> np.ndarray:
    """Rows of a (m, 3) scaled to length 1 (zero rows stay zero)."""
    length = np.linalg.norm(a, axis=1, keepdims=True)
    return np.divide(a, length, out=np.zeros_like(a), where=length > 0.0)


class TriangleSurface:
    """Closest-point queries on a static triangle mesh (a collider's world geometry).

    Args:
        vertices: (k, 3) world positions [m].
        faces: (f, 3) vertex indices (closed parts wound outwards, open parts with their
            normals towards the free side).

    Raises:
        ParameterError: wrong shapes, non-finite numbers, bad indices or no face with area.
    """

    def __init__(self, vertices, faces):
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ParameterError("collider", "vertices must be (k, 3) and faces (f, 3), f > 0")
        if not np.all(np.isfinite(v)):
            raise ParameterError("collider", "vertices contain non-finite values")
        if not np.issubdtype(f.dtype, np.integer) or f.min() < 0 or f.max() >= len(v):
            raise ParameterError("collider", "faces must index the vertices")
        f = f.astype(np.int64)
        self.size = float(np.ptp(v, axis=0).max())
        cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        keep = 0.5 * np.linalg.norm(cross, axis=1) > DEGENERATE_AREA * self.size ** 2
        if not np.any(keep):
            raise ParameterError("collider", "no face has an area")
        self.faces, cross = f[keep], cross[keep]
        self.vertices = v
        self.corners = v[self.faces]                                  # (f, 3, 3)
        self.face_normals = _unit(cross)
        self._edge_data()
        self._vertex_normals()
        self._index()

    def _edge_data(self) -> None:
        """Edge id of each face side (f, 3) (side s joins corners s and s+1), the edges'
        pseudo-normals (e, 3) and whether an edge bounds an open part (one face)."""
        f = self.faces
        pairs = np.sort(np.stack([f, np.roll(f, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
        edges, inverse, counts = np.unique(pairs, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.ravel()
        self.face_edges = inverse.reshape(-1, 3)
        normals = np.zeros((len(counts), 3))
        np.add.at(normals, inverse, np.repeat(self.face_normals, 3, axis=0))
        self.edge_normals = _unit(normals)
        self.boundary_edge = counts == 1
        boundary_vertex = np.zeros(len(self.vertices), dtype=bool)
        boundary_vertex[edges[self.boundary_edge].ravel()] = True
        self.boundary_vertex = boundary_vertex

    def _vertex_normals(self) -> None:
        """Angle-weighted pseudo-normals (k, 3) of the vertices."""
        c = self.corners
        acc = np.zeros((len(self.vertices), 3))
        for s in range(3):
            e1 = _unit(c[:, (s + 1) % 3] - c[:, s])
            e2 = _unit(c[:, (s + 2) % 3] - c[:, s])
            angle = np.arccos(np.clip(np.einsum("ij,ij->i", e1, e2), -1.0, 1.0))
            np.add.at(acc, self.faces[:, s], angle[:, None] * self.face_normals)
        self.vertex_normals = _unit(acc)

    def _index(self) -> None:
        """One k-d tree of face centroids per size class, with the class's largest radius."""
        centre = self.corners.mean(axis=1)
        radius = np.sqrt(((self.corners - centre[:, None]) ** 2).sum(axis=2)).max(axis=1)
        smallest = max(float(radius.min()), 1e-300)
        label = np.floor(np.log(np.maximum(radius, smallest) / smallest)
                         / np.log(SIZE_CLASS_FACTOR)).astype(np.int64)
        self.lo, self.hi = self.corners.min(axis=1), self.corners.max(axis=1)
        self.tiny = ON_SURFACE * max(self.size, 1e-300)
        self.classes = []
        for value in np.unique(label):
            members = np.flatnonzero(label == value)
            self.classes.append((members, float(radius[members].max()), cKDTree(centre[members])))

    def nearest(self, points, reach: float = np.inf):
        """Closest surface points of (p, 3) points within ``reach`` m.

        Returns:
            ``(found (p,) bool, closest (p, 3), normal (p, 3), signed (p,))``: for found
            points the closest surface point [m], the unit normal of the tangent plane there
            (pointing out of the solid), and the signed distance [m] (negative inside the
            solid). Points with no surface within ``reach`` have found False, closest and
            normal NaN, signed +inf.
        """
        x = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        p = len(x)
        found = np.zeros(p, dtype=bool)
        closest = np.full((p, 3), np.nan)
        normal = np.full((p, 3), np.nan)
        signed = np.full(p, np.inf)
        if p == 0:
            return found, closest, normal, signed
        point_ids, face_ids = self._candidates(x, reach)
        if len(point_ids) == 0:
            return found, closest, normal, signed
        c = self.corners[face_ids]
        bary = closest_point_barycentric(x[point_ids], c[:, 0], c[:, 1], c[:, 2])
        near = np.einsum("mk,mkd->md", bary, c)
        dist = np.linalg.norm(x[point_ids] - near, axis=1)
        order = np.lexsort((face_ids, dist, point_ids))      # per point: nearest, then lowest face
        first = order[np.r_[True, point_ids[order][1:] != point_ids[order][:-1]]]
        first = first[dist[first] <= reach]
        pts = point_ids[first]
        found[pts] = True
        closest[pts] = near[first]
        pseudo, open_edge = self._feature_normals(face_ids[first], bary[first])
        offset = x[pts] - near[first]
        side = np.einsum("ij,ij->i", offset, pseudo)
        inside = (side < 0.0) & ~open_edge
        d = dist[first]
        signed[pts] = np.where(inside, -d, d)
        toward = np.where(inside[:, None], -offset, offset)
        on_face = (bary[first] > BARY_ZERO).all(axis=1)
        use_pseudo = on_face | (d <= ON_SURFACE * max(self.size, 1e-300))
        normal[pts] = np.where(use_pseudo[:, None], pseudo, _unit(toward))
        return found, closest, normal, signed

    def _candidates(self, x: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
        """(point, face) pairs that may hold each point's closest face (flat int arrays)."""
        upper = np.full(len(x), np.inf)
        for members, _, tree in self.classes:
            _, j = tree.query(x)
            c = self.corners[members[j]]
            bary = closest_point_barycentric(x, c[:, 0], c[:, 1], c[:, 2])
            upper = np.minimum(upper, np.linalg.norm(x - np.einsum("mk,mkd->md", bary, c), axis=1))
        bound = np.minimum(upper, reach)
        point_ids, face_ids = [], []
        for members, radius, tree in self.classes:
            if len(members) * len(x) <= BRUTE_FORCE_PAIRS:
                pts, fcs = np.divmod(np.arange(len(members) * len(x)), len(members))
                fcs = members[fcs]
            else:
                lists = tree.query_ball_point(x, bound + radius)
                counts = np.fromiter((len(item) for item in lists), dtype=np.int64, count=len(x))
                if counts.sum() == 0:
                    continue
                pts = np.repeat(np.arange(len(x)), counts)
                fcs = members[np.concatenate([np.asarray(item, dtype=np.int64)
                                              for item in lists if len(item)])]
            # a face farther than the bound even from its bounding box cannot be the closest
            gap = np.maximum(np.maximum(self.lo[fcs] - x[pts], x[pts] - self.hi[fcs]), 0.0)
            keep = np.einsum("ij,ij->i", gap, gap) <= (bound[pts] * BOUND_SLACK + self.tiny) ** 2
            point_ids.append(pts[keep])
            face_ids.append(fcs[keep])
        if not point_ids:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        return np.concatenate(point_ids), np.concatenate(face_ids)

    def _feature_normals(self, faces: np.ndarray, bary: np.ndarray):
        """Pseudo-normals (m, 3) of the closest features (face, edge or vertex, from the
        barycentric zeros) and whether that feature bounds an open part (m,) bool."""
        zero = bary <= BARY_ZERO
        nzero = zero.sum(axis=1)
        pseudo = self.face_normals[faces].copy()
        open_edge = np.zeros(len(faces), dtype=bool)
        edge = nzero == 1
        if np.any(edge):
            # zero at corner s: the side opposite it joins corners s+1 and s+2 (side s+1)
            side = (np.argmax(zero[edge], axis=1) + 1) % 3
            eid = self.face_edges[faces[edge], side]
            pseudo[edge] = self.edge_normals[eid]
            open_edge[edge] = self.boundary_edge[eid]
        corner = nzero >= 2
        if np.any(corner):
            vid = self.faces[faces[corner], np.argmax(bary[corner], axis=1)]
            pseudo[corner] = self.vertex_normals[vid]
            open_edge[corner] = self.boundary_vertex[vid]
        return pseudo, open_edge
