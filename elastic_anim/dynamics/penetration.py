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
        if not np.isfinite(length):
            # its square overflows (a 1e200 normal is a direction too): scale it down first
            n = n / np.abs(n).max()
            length = np.linalg.norm(n)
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

    The volume and first moment of the clipped solid come from the divergence theorem with
    the origin on the plane (the cap contributes nothing there): with ``y`` the position
    relative to that apex, ``V = 1/3 sum_f (y_f . a_f) frac_f`` and
    ``M = 1/4 sum_f (y_f . a_f) frac_f c_f`` over faces f, where ``a_f`` is the face's area
    vector, ``frac_f`` the fraction of its area inside the collider and ``c_f`` the centroid
    of that part (closed form for a triangle cut by a plane). Everything is evaluated in the
    body frame from per-face constants, so a clip is a few dozen small array operations.
    Exact for any closed polyhedron, convex or not.

    Args:
        local_vertices: (n,3) rest vertices relative to the centre of mass, m.
        faces: (m,3) outward-wound triangles.
    """

    def __init__(self, local_vertices: np.ndarray, faces: np.ndarray):
        self.local_vertices = np.ascontiguousarray(local_vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        self.columns = [np.ascontiguousarray(self.faces[:, i]) for i in range(3)]
        self.bounding_radius = float(np.linalg.norm(self.local_vertices, axis=1).max())
        self._all = _FaceSet(self.local_vertices, self.faces)

    def lowest_height(self, rotation: np.ndarray, position: np.ndarray, plane: PlaneCollider) -> float:
        """Signed height (m) of the lowest vertex above ``plane``: negative means penetrating."""
        height = float((position - plane.point) @ plane.normal)
        return height + float((self.local_vertices @ (plane.normal @ rotation)).min())

    def clip(self, rotation: np.ndarray, position: np.ndarray, plane: PlaneCollider) -> Penetration:
        """Volume and centroid of the body inside ``plane`` at pose (rotation (3,3), position (3,))."""
        height = float((position - plane.point) @ plane.normal)
        if height >= self.bounding_radius:
            return _EMPTY
        nb = plane.normal @ rotation                            # plane normal in the body frame
        s = self.local_vertices @ nb + height
        below = s < 0.0
        cand = np.flatnonzero(below[self.columns[0]] | below[self.columns[1]] | below[self.columns[2]])
        if len(cand) == 0:
            return _EMPTY
        return self._all.clip(cand, s, height, nb, rotation, position, plane.normal)

    def local(self, rotation: np.ndarray, position: np.ndarray, plane: PlaneCollider,
              margin: float) -> "LocalClip":
        """A clipper restricted to the faces within ``margin`` (m) of ``plane`` at this pose.

        It gives exactly the volume and centroid of ``clip`` (and the lowest height) at any
        pose close enough that no other face can reach the plane, and falls back to a rebuild
        at the current pose otherwise. For the poses of one contact phase.
        """
        return LocalClip(self, plane, margin, rotation, position)


class _FaceSet:
    """Per-face constants of the clip formula for a set of faces (vertex indices local)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        f0, f1, f2 = faces[:, 0], faces[:, 1], faces[:, 2]
        a, b, c = vertices[f0], vertices[f1], vertices[f2]
        self.vertices = vertices
        self.f0 = np.ascontiguousarray(faces)
        self.f1 = np.ascontiguousarray(faces[:, [1, 2, 0]])
        self.f2 = np.ascontiguousarray(faces[:, [2, 0, 1]])
        self.area = 0.5 * np.cross(b - a, c - a)                     # (F,3) area vectors
        centre = (a + b + c) / 3.0                                   # (F,3) face centroids
        self.offset = np.einsum("ij,ij->i", centre, self.area)       # (F,) centre . area
        corners = vertices[self.f0]                                  # (F,3 corners,3)
        edge_j = vertices[self.f1] - corners                         # corner i -> i+1
        edge_l = vertices[self.f2] - corners                         # corner i -> i+2
        # Products with these give the moment (x, y, z) and 3 V (last column) from the
        # weights: whole faces, and [small triangle at each corner, times t_j, times t_l].
        self.centre4 = np.concatenate([centre, np.ones((len(faces), 1))], axis=1)
        terms = np.zeros((3, len(faces), 3, 4))
        terms[0, :, :, :3], terms[0, :, :, 3] = corners, 1.0
        terms[1, :, :, :3] = edge_j / 3.0
        terms[2, :, :, :3] = edge_l / 3.0
        self.terms = terms

    @staticmethod
    def _weights(s0, s1, s2, offset, height_area):
        """Weights (...,3,k,3) of ``terms`` and (...,k) of ``centre4`` from corner heights."""
        code = (s0 < 0.0) @ _CODE_WEIGHTS
        coef = _CORNER_COEF.take(code, axis=0)                      # +-1 on the odd corner
        full = _FULL_COEF.take(code)                                # whole face inside
        odd = coef != 0.0
        tj = s0 / np.where(odd, s0 - s1, 1.0)                       # edge parameters
        tl = s0 / np.where(odd, s0 - s2, 1.0)
        d = offset + height_area                                    # (...,k) apex-relative y . a_f
        small = coef * tj * tl * d[..., None]                       # signed small triangles
        return np.stack([small, small * tj, small * tl], axis=-3), d * full

    def subset(self, cand):
        """Per-face arrays (f0, f1, f2, area, offset, terms, centre4) of faces ``cand``
        (index array), or of all faces when ``cand`` is None."""
        if cand is None:
            return self.f0, self.f1, self.f2, self.area, self.offset, self.terms, self.centre4
        return (self.f0[cand], self.f1[cand], self.f2[cand], self.area[cand], self.offset[cand],
                self.terms[:, cand], self.centre4[cand])

    def clip(self, cand, s, height, nb, rotation, position, normal) -> Penetration:
        """The clip over faces ``cand`` (None: all; every other face entirely outside), with
        ``s`` the heights of the vertices."""
        f0, f1, f2, area, offset, terms, centre4 = self.subset(cand)
        small, whole = self._weights(s[f0], s[f1], s[f2], offset, height * (area @ nb))
        out = small.reshape(-1) @ terms.reshape(-1, 4) + whole @ centre4
        three_v = float(out[3])
        if three_v <= 0.0:
            return _EMPTY
        # 4 M about the apex (the centre of mass projected on the plane), in the body frame.
        moment = out[:3] + (three_v * height) * nb
        centroid = position - height * normal + rotation @ (moment * (0.75 / three_v))
        return Penetration(three_v / 3.0, centroid)

    def clip_batch(self, s, height, nb, rotation, position, normal):
        """``clip`` over all faces of the set for B poses at once.

        s (B,n) vertex heights, height (B,), nb (B,3) plane normal in each body frame,
        rotation (B,3,3), position (B,3) -> volumes (B,), centroids (B,3). Where nothing is
        inside, the "centroid" is the lowest vertex (the limit of the centroid as V -> 0 for
        a contact starting at a vertex), so quantities built on it do not jump at V = 0.
        """
        b = len(height)
        small, whole = self._weights(s[:, self.f0], s[:, self.f1], s[:, self.f2], self.offset,
                                     height[:, None] * (nb @ self.area.T))
        out = small.reshape(b, -1) @ self.terms.reshape(-1, 4) + whole @ self.centre4   # (B,4)
        three_v = out[:, 3]
        moment = out[:, :3] + (three_v * height)[:, None] * nb
        inside = three_v > 0.0
        scale = np.where(inside, 0.75 / np.where(inside, three_v, 1.0), 0.0)
        local = np.matmul(rotation, (moment * scale[:, None])[:, :, None])[:, :, 0]
        if inside.all():
            return three_v / 3.0, position - height[:, None] * normal + local
        low = _lowest_points(s, self.vertices, rotation, position)
        centroid = np.where(inside[:, None], position - height[:, None] * normal + local, low)
        return np.where(inside, three_v / 3.0, 0.0), centroid


class LocalClip:
    """``ClippingMesh.clip`` and ``lowest_height`` over the faces near a plane (see ``local``)."""

    def __init__(self, mesh: ClippingMesh, plane: PlaneCollider, margin: float, rotation, position):
        self.mesh = mesh
        self.plane = plane
        self.margin = self.base_margin = float(margin)
        self.rebuilds = 0
        self._build(rotation, position)

    def _build(self, rotation, position):
        mesh, plane = self.mesh, self.plane
        h = float((position - plane.point) @ plane.normal)
        nb = plane.normal @ rotation
        s = mesh.local_vertices @ nb + h
        # The band grows with the depth, so deep contacts do not rebuild at every step.
        self.margin = max(self.base_margin, BAND_PER_DEPTH * -float(s.min()))
        near = s < self.margin
        faces = mesh.faces[near[mesh.columns[0]] | near[mesh.columns[1]] | near[mesh.columns[2]]]
        used, inverse = np.unique(faces, return_inverse=True)
        self.h_ref, self.nb_ref = h, nb
        self.vertices = mesh.local_vertices[used]
        self.set = _FaceSet(self.vertices, inverse.reshape(-1, 3))
        self.count = len(faces)
        self.rebuilds += 1

    def _shift(self, h: float, nb: np.ndarray) -> float:
        dn = nb - self.nb_ref
        return abs(h - self.h_ref) + self.mesh.bounding_radius * float(np.sqrt(dn @ dn))

    def clip(self, rotation: np.ndarray, position: np.ndarray) -> Penetration:
        plane = self.plane
        h = float((position - plane.point) @ plane.normal)
        if h >= self.mesh.bounding_radius:
            return _EMPTY
        nb = plane.normal @ rotation
        if self._shift(h, nb) >= self.margin:
            self._build(rotation, position)
        if self.count == 0:
            return _EMPTY
        s = self.vertices @ nb + h
        if s.min() >= 0.0:
            return _EMPTY
        return self.set.clip(None, s, h, nb, rotation, position, plane.normal)

    def clip_batch(self, rotation: np.ndarray, position: np.ndarray):
        """``clip`` for B poses (rotation (B,3,3), position (B,3)) -> volumes (B,), centroids (B,3).

        The band is rebuilt around pose 0 (widened to cover the others) when any pose has
        moved too far from where it was built. One pose takes the single-pose ``clip`` (half
        the cost). Where nothing is inside, the "centroid" is the lowest vertex: the limit of
        the centroid of a vanishing cap, where the contact terms act at touching (V = 0).
        """
        plane = self.plane
        h = (position - plane.point) @ plane.normal
        nb = plane.normal @ rotation                                # (B,3)
        if len(position) == 1:
            p = self.clip(rotation[0], position[0])
            if p.volume > 0.0:
                return np.array([p.volume]), p.centroid[None]
            s = nb @ self.mesh.local_vertices.T + h[:, None]
            return np.zeros(1), _lowest_points(s, self.mesh.local_vertices, rotation, position)
        dn = nb - self.nb_ref
        shift = np.abs(h - self.h_ref) + self.mesh.bounding_radius * np.sqrt((dn * dn).sum(axis=1))
        if float(shift.max()) >= self.margin:
            spread = nb - nb[0]
            extra = float((np.abs(h - h[0]) + self.mesh.bounding_radius
                           * np.sqrt(np.einsum("ij,ij->i", spread, spread))).max())
            self.base_margin = max(self.base_margin, 4.0 * extra)
            self._build(rotation[0], position[0])
        if self.count == 0:
            s = nb @ self.mesh.local_vertices.T + h[:, None]
            return np.zeros(len(h)), _lowest_points(s, self.mesh.local_vertices, rotation, position)
        s = nb @ self.vertices.T + h[:, None]
        if float(s.min()) >= 0.0:
            return np.zeros(len(h)), _lowest_points(s, self.vertices, rotation, position)
        return self.set.clip_batch(s, h, nb, rotation, position, plane.normal)

    def lowest_height(self, rotation: np.ndarray, position: np.ndarray) -> float:
        plane = self.plane
        h = float((position - plane.point) @ plane.normal)
        nb = plane.normal @ rotation
        shift = self._shift(h, nb)
        if shift < self.margin and len(self.vertices):
            low = h + float((self.vertices @ nb).min())
            # Every other vertex is at least margin - shift above the plane.
            if low < self.margin - shift:
                return low
        return self.mesh.lowest_height(rotation, position, plane)


def _lowest_points(s, vertices, rotation, position):
    """World positions (B,3) of each pose's lowest vertex (heights s (B,n) of ``vertices``)."""
    low = vertices[np.argmin(s, axis=1)]
    return position + np.matmul(rotation, low[:, :, None])[:, :, 0]


#: A rebuilt band reaches this many times the current depth above the plane.
BAND_PER_DEPTH = 1.0


# Which corners are inside, as a code b0 + 2 b1 + 4 b2 -> coefficient of the small triangle
# at each corner (+1: the one inside corner; -1: the one outside corner, subtracted from the
# whole face) and whether the whole face counts.
_CODE_WEIGHTS = np.array([1, 2, 4])
_CORNER_COEF = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, -1],
                         [0, 0, 1], [0, -1, 0], [-1, 0, 0], [0, 0, 0]], dtype=np.float64)
_FULL_COEF = np.array([0, 0, 0, 1, 0, 1, 1, 1], dtype=np.float64)
