"""Exact volume and centroid of the part of a rigid mesh that lies inside a plane collider.

This is V and the contact centroid of equation (1): the undeformed (rest) mesh placed at its
current pose, clipped by the collider's half-space. The clipped solid is closed by the cap
polygon in the plane; taking signed tetrahedra from an apex ON the plane makes the cap's
contribution vanish, so only the clipped surface triangles are summed (exact for any closed
polyhedron, convex or not).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError


class PlaneCollider:
    """Infinite plane; the collider is the half-space behind ``normal``.

    Args:
        point: (3,) a point on the plane, m.
        normal: (3,) outward normal (towards the free side); normalised here.
    """

    def __init__(self, point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0)):
        p = np.asarray(point, dtype=np.float64).reshape(-1)
        n = np.asarray(normal, dtype=np.float64).reshape(-1)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ParameterError("collider.point", f"must be 3 finite numbers, got {point!r}")
        length = np.linalg.norm(n) if n.shape == (3,) else 0.0
        if n.shape != (3,) or not np.isfinite(n).all() or length < 1e-12:
            raise ParameterError("collider.normal", f"must be a non-zero 3-vector, got {normal!r}")
        self.point = p
        self.normal = n / length

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m) of (..., 3) points from the plane, positive on the free side."""
        return (np.asarray(points) - self.point) @ self.normal

    def __repr__(self) -> str:
        return f"PlaneCollider(point={self.point.tolist()}, normal={self.normal.tolist()})"


@dataclass
class Penetration:
    """Result of clipping: ``volume`` m^3 and ``centroid`` (3,) m of the part inside."""

    volume: float
    centroid: np.ndarray


_EMPTY = Penetration(0.0, np.zeros(3))


class ClippingMesh:
    """A rest mesh prepared for repeated clipping at many poses (the integrator's hot path).

    Args:
        local_vertices: (n,3) rest vertices relative to the centre of mass, m.
        faces: (m,3) outward-wound triangles.
    """

    def __init__(self, local_vertices: np.ndarray, faces: np.ndarray):
        self.local_vertices = np.ascontiguousarray(local_vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        self.columns = [np.ascontiguousarray(self.faces[:, i]) for i in range(3)]
        self.bounding_radius = float(np.linalg.norm(self.local_vertices, axis=1).max())

    def lowest_height(self, rotation: np.ndarray, position: np.ndarray, plane: PlaneCollider) -> float:
        """Signed height (m) of the lowest vertex above ``plane``: negative means penetrating."""
        height = float((position - plane.point) @ plane.normal)
        return height + float((self.local_vertices @ (rotation.T @ plane.normal)).min())

    def clip(self, rotation: np.ndarray, position: np.ndarray, plane: PlaneCollider) -> Penetration:
        """Volume and centroid of the body inside ``plane`` at pose (rotation (3,3), position (3,))."""
        height = float((position - plane.point) @ plane.normal)
        if height >= self.bounding_radius:
            return _EMPTY
        # Heights of vertices: rotate the plane normal into the body frame instead of the mesh.
        s = height + self.local_vertices @ (rotation.T @ plane.normal)
        below = s < 0.0
        b0, b1, b2 = below[self.columns[0]], below[self.columns[1]], below[self.columns[2]]
        cand = np.flatnonzero(b0 | b1 | b2)
        if len(cand) == 0:
            return _EMPTY
        fc = self.faces[cand]                                   # (k,3)
        sc = s[fc]                                              # (k,3) corner heights
        inside = sc < 0.0
        k = inside.view(np.int8).sum(axis=1)
        # Apex on the plane (projection of the centre of mass): cap tetrahedra have zero volume,
        # so coordinates are taken relative to it and only clipped surface triangles are summed.
        offset = height * plane.normal                          # centre of mass minus apex
        pts = (self.local_vertices[fc.reshape(-1)] @ rotation.T + offset).reshape(-1, 3, 3)
        # A face with one corner inside contributes the small triangle at that corner; one with
        # two inside contributes the whole triangle minus the small triangle at its outside
        # corner; one with three inside contributes the whole triangle.
        partial = np.flatnonzero(k <= 2)
        kp = k[partial]
        odd = np.argmax(inside[partial] ^ (kp == 2)[:, None], axis=1)
        # Roll each partial face so its odd corner comes first (a cyclic shift keeps winding).
        flat = (partial * 3)[:, None] + (odd[:, None] + _SHIFT) % 3
        p = pts.reshape(-1, 3)[flat]                            # (kp,3,3)
        h = sc.reshape(-1)[flat]                                # (kp,3)
        w = h[:, :1] / (h[:, :1] - h[:, 1:])                    # (kp,2) edge parameters
        cuts = p[:, :1] + w[:, :, None] * (p[:, 1:] - p[:, :1])  # (kp,2,3)
        small = np.concatenate([p[:, :1], cuts], axis=1)
        whole = pts[k >= 2]
        t = np.concatenate([whole, small], axis=0)              # (K,3,3)
        det = _det(t)
        det[len(whole):] *= np.where(kp == 1, 1.0, -1.0)
        volume = det.sum() / 6.0
        if volume <= 0.0:
            return _EMPTY
        moment = (det @ t.reshape(-1, 9)).reshape(3, 3).sum(axis=0)
        centroid = position - offset + moment / (24.0 * volume)
        return Penetration(float(volume), centroid)


def penetration(local_vertices: np.ndarray, faces: np.ndarray, rotation: np.ndarray,
                position: np.ndarray, plane: PlaneCollider) -> Penetration:
    """One-off clip of a mesh at a pose; see ``ClippingMesh.clip`` (use that in loops)."""
    return ClippingMesh(local_vertices, faces).clip(rotation, position, plane)


_SHIFT = np.arange(3)[None, :]


def _det(t: np.ndarray) -> np.ndarray:
    """Determinants (K,) of (K,3,3) stacks of row vectors (6x signed tetrahedron volumes)."""
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    return (a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1])
            + a[:, 1] * (b[:, 2] * c[:, 0] - b[:, 0] * c[:, 2])
            + a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0]))
