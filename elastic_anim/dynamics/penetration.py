"""Exact volume and centroid of the part of a rigid mesh that lies inside a plane collider.

This is V and the contact centroid of equation (1): the undeformed (rest) mesh placed at its
current pose, clipped by the collider's half-space. The clipped solid is closed by the cap
polygon in the plane; taking signed tetrahedra from an apex ON the plane makes the cap's
contribution vanish, so only the clipped surface triangles are summed (exact for any closed
polyhedron, convex or not)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..blas import SMALL_WORK_THREADS, limited
from ..errors import ParameterError
from . import clip_cache, clip_kernels
from .clip_faces import DirectBand, FaceBlocks, FaceSet
from .clip_tree import TreeBand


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
        local_vertices = np.ascontiguousarray(local_vertices, dtype=np.float64)
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        #: The per-face data, shared with earlier meshes of the same content (``clip_cache``).
        #: Meshes above ``TREE_FACES`` faces clip through a ``FaceTree`` (``TreeClip``: every
        #: pose from the tree), smaller ones through a ``LocalClip``'s ``DirectBand``.
        self.prepared = clip_cache.prepared(local_vertices, faces, len(faces) > TREE_FACES)
        self.local_vertices, self.faces = self.prepared.vertices, self.prepared.faces
        self.tree = self.prepared.tree
        #: (n,) squared distances of the vertices from the centre of mass, m^2.
        self.norms2 = np.einsum("ij,ij->i", self.local_vertices, self.local_vertices)
        self.bounding_radius = float(np.linalg.norm(self.local_vertices, axis=1).max())

    @property
    def face_set(self) -> FaceSet:
        """The per-face constants (``FaceSet``) of a mesh clipped face by face."""
        return self.prepared.face_set

    @property
    def blocks(self) -> FaceBlocks:
        """The ``FaceBlocks`` a ``LocalClip`` finds its band with (built on first use)."""
        return self.prepared.blocks

    @limited(SMALL_WORK_THREADS)
    def lowest_height(self, rotation: np.ndarray, position: np.ndarray, plane: PlaneCollider) -> float:
        """Signed height (m) of the lowest vertex above ``plane``: negative means penetrating
        (a ``FaceTree`` mesh: from the leaves that can hold it)."""
        height = float((position - plane.point) @ plane.normal)
        if self.tree is not None:
            return self.tree.lowest(height, plane.normal @ rotation)[0]
        return height + float((self.local_vertices @ (plane.normal @ rotation)).min())

    @limited(SMALL_WORK_THREADS)
    def clip(self, rotation: np.ndarray, position: np.ndarray, plane: PlaneCollider) -> Penetration:
        """Volume and centroid of the body inside ``plane`` at pose (rotation (3,3), position (3,))."""
        height = float((position - plane.point) @ plane.normal)
        if height >= self.bounding_radius:
            return _EMPTY
        nb = plane.normal @ rotation                            # plane normal in the body frame
        if self.tree is not None:
            return _penetration(self.tree.sums(height, nb), height, nb, rotation, position, plane.normal)
        s = self.local_vertices @ nb + height
        if s.min() >= 0.0:
            return _EMPTY
        return _penetration(self.face_set.sums(s, height, nb), height, nb, rotation, position, plane.normal)

    def local(self, rotation: np.ndarray, position: np.ndarray, plane: PlaneCollider,
              margin: float) -> "LocalClip":
        """A clipper restricted to the faces within ``margin`` (m) of ``plane`` at this pose.

        It gives exactly the volume and centroid of ``clip`` (and the lowest height) at any
        pose close enough that no other face can reach the plane, and falls back to a rebuild
        at the current pose otherwise. For the poses of one contact phase. A ``FaceTree``
        mesh returns a ``TreeClip`` (no band: the margin is not needed).
        """
        if self.tree is not None:
            return TreeClip(self, plane)
        return LocalClip(self, plane, margin, rotation, position)



def _penetration(out, height, nb, rotation, position, normal) -> Penetration:
    """The Penetration of one pose from its sums [4 M, 3 V] (4,) about the apex."""
    three_v = float(out[3])
    if three_v <= 0.0:
        return _EMPTY
    # 4 M about the apex (the centre of mass projected on the plane), in the body frame.
    moment = out[:3] + (three_v * height) * nb
    centroid = position - height * normal + rotation @ (moment * (0.75 / three_v))
    return Penetration(three_v / 3.0, centroid)


def _penetration_batch(out, height, nb, rotation, position, normal, lowest):
    """Volumes (B,) and centroids (B,3) of B poses from their sums (B,4). Where nothing is
    inside, the "centroid" is the lowest vertex (``lowest()`` -> (B,3), the limit of the
    centroid as V -> 0 for a contact starting at a vertex), so quantities built on it do not
    jump at V = 0."""
    three_v = out[:, 3]
    moment = out[:, :3] + (three_v * height)[:, None] * nb
    inside = three_v > 0.0
    scale = np.where(inside, 0.75 / np.where(inside, three_v, 1.0), 0.0)
    local = np.matmul(rotation, (moment * scale[:, None])[:, :, None])[:, :, 0]
    if inside.all():
        return three_v / 3.0, position - height[:, None] * normal + local
    centroid = np.where(inside[:, None], position - height[:, None] * normal + local, lowest())
    return np.where(inside, three_v / 3.0, 0.0), centroid


def _one_pose(clipper, rotation: np.ndarray, position: np.ndarray):
    """A batch of one pose by the single-pose clip (half the cost): (volumes (1,), centroids
    (1,3)), or None where nothing is inside (the batch path then gives the lowest vertex)."""
    p = clipper._clip(rotation[0], position[0])
    return (np.array([p.volume]), p.centroid[None]) if p.volume > 0.0 else None


def _plane_pose(plane, rotation: np.ndarray, position: np.ndarray):
    """Heights (B,) m of the centres of mass above ``plane`` and its normal in each pose's
    body frame (B,3); for one pose (rotation (3,3), position (3,)) a float and (3,)."""
    h = (position - plane.point) @ plane.normal
    return (float(h) if np.ndim(h) == 0 else h), plane.normal @ rotation


class LocalClip:
    """``ClippingMesh.clip`` and ``lowest_height`` over the faces near a plane (see ``local``).

    Built at a reference pose with margin m: faces with every vertex at least m above the
    plane are left out (they stay outside while no vertex left out can have reached the
    plane, ``_clearances``); the others form a ``DirectBand``, clipped face by face with
    the whole mesh's arithmetic.
    """

    def __init__(self, mesh: ClippingMesh, plane: PlaneCollider, margin: float, rotation, position):
        self.mesh = mesh
        self.plane = plane
        self.fine = len(mesh.faces) > FINE_CLEARANCE_FACES
        self.margin = self.base_margin = float(margin) * (FINE_BAND_WIDTH if self.fine else 1.0)
        self.rebuilds = 0
        self._build(rotation, position)

    def _build(self, rotation, position):
        mesh, plane = self.mesh, self.plane
        h = float((position - plane.point) @ plane.normal)
        nb = plane.normal @ rotation
        # The band grows with the depth, so deep contacts do not rebuild at every step.
        s, faces, m = mesh.blocks.band(mesh.local_vertices, mesh.faces, nb, h, self.base_margin, BAND_PER_DEPTH,
                                       compiled=self.fine)
        self.h_ref, self.nb_ref, self.margin = h, nb, m
        self.band = DirectBand(mesh.face_set, faces)
        if self.fine:
            self._clearances(s, h, m)
        fine = (self.turns, self.clear) if self.fine else ()
        self.clearance_row = np.concatenate([[h, *nb.tolist(), m, mesh.bounding_radius], *fine])
        #: The band's vertices: every vertex below m (the lowest is among them while the
        #: clearance is positive).
        self.vertices = self.band.vertices
        self.count = len(self.band)
        self.rebuilds += 1

    def _clearances(self, s: np.ndarray, h: float, m: float):
        """Lower bounds ``self.clear`` (m) on the heights of the vertices left out (s >= m at
        the reference pose, heights s (n,) m) for body-frame normal changes |dn| up to
        ``self.turns`` (CLEAR_TURNS steps doubling from m / bounding radius).

        A vertex u moves by dh + u . dn with |u . dn| <= rho_u |dn| + |u . nb| |dn|^2 / 2
        (dn = nb - nb_ref, nb . dn = -|dn|^2 / 2 for unit vectors), rho_u its distance from
        the axis through the centre of mass along nb: near the plane's side
        of a round body rho_u is much smaller than the bounding radius R, so this allows
        several times the turn that the bound |dh| + R |dn| < m does (fewer rebuilds).
        Vertices above ``top`` are bounded with rho_u = |u . nb| = R."""
        radius = self.mesh.bounding_radius
        self.turns = (m / radius) * 2.0 ** np.arange(CLEAR_TURNS) if radius > 0.0 else np.zeros(CLEAR_TURNS)
        big = float(self.turns[-1])
        top = m + 2.0 * radius * (big + big * big)
        far = top - radius * (self.turns + 0.5 * self.turns ** 2)                   # (k,)
        if clip_kernels.ENABLED:
            near = np.empty(len(self.turns))
            clip_kernels.clearances(s, self.mesh.norms2, h, m, top, self.turns, near)
            self.clear = np.minimum(far, near)
            return
        pick = (s >= m) & (s < top)
        su = s[pick]
        along = su - h
        rho = np.sqrt(np.maximum(self.mesh.norms2[pick] - along * along, 0.0))
        if len(su):
            near = (su[None, :] - rho[None, :] * self.turns[:, None]
                    - 0.5 * np.abs(along)[None, :] * (self.turns ** 2)[:, None]).min(axis=1)
            far = np.minimum(far, near)
        self.clear = far

    def _clearance(self, h: float, nb: np.ndarray) -> float:
        """Lower bound (m) on the height above the plane of every vertex left out of the
        band, at the pose (h m, nb (3,)): margin - |dh| - R |dn| on a small mesh, else from
        ``_clearances`` (-inf when the pose turned beyond ``turns``; there only sinking
        counts: rising lifts every vertex)."""
        dn = nb - self.nb_ref
        dn = float(np.sqrt(dn @ dn))
        if not self.fine:
            return self.margin - (abs(h - self.h_ref) + self.mesh.bounding_radius * dn)
        k = int(np.searchsorted(self.turns, dn, side="left"))
        if k >= len(self.turns):
            return -np.inf
        return float(self.clear[k]) - max(0.0, self.h_ref - h)

    def rebuild(self, rotation: np.ndarray, position: np.ndarray, reach: float = 0.0) -> None:
        """Build the band again at the pose (rotation (3,3), position (3,) m); ``reach`` unused (grows with depth)."""
        self._build(rotation, position)

    def compiled_band(self):
        """The band for the compiled law (``rigid_kernel._rigid_plane``): ((corners (F,3,3)
        m, data (F,8), base (16,) zeros, vertices (k,3) m, leaf rows (0,26): none),
        clearance (6 + 2T,))."""
        return (*self.band.corner_data, NO_BASE, self.band.vertices, NO_LEAVES), self.clearance_row

    def _clip(self, rotation: np.ndarray, position: np.ndarray) -> Penetration:
        plane = self.plane
        h, nb = _plane_pose(plane, rotation, position)
        if h >= self.mesh.bounding_radius:
            return _EMPTY
        if self._clearance(h, nb) <= 0.0:
            self._build(rotation, position)
        if self.count == 0:
            return _EMPTY
        out = self.band.pose_sums(h, nb)
        return _EMPTY if out is None else _penetration(out, h, nb, rotation, position, plane.normal)

    clip = limited(SMALL_WORK_THREADS)(_clip)

    @limited(SMALL_WORK_THREADS)
    def clip_batch(self, rotation: np.ndarray, position: np.ndarray):
        """``clip`` for B poses (rotation (B,3,3), position (B,3)) -> volumes (B,), centroids (B,3).

        The band is rebuilt around pose 0 (widened to cover the others) when any pose has
        moved too far from where it was built. One pose takes the single-pose ``clip`` (half
        the cost). Where nothing is inside, the "centroid" is the lowest vertex: the limit of
        the centroid of a vanishing cap, where the contact terms act at touching (V = 0).
        """
        if len(position) == 1 and (one := _one_pose(self, rotation, position)) is not None:
            return one
        plane = self.plane
        h, nb = _plane_pose(plane, rotation, position)
        if len(position) == 1:
            return np.zeros(1), self._lowest_points(h, nb, rotation, position)
        if min(self._clearance(h[b], nb[b]) for b in range(len(h))) <= 0.0:
            spread = nb - nb[0]
            extra = float((np.abs(h - h[0]) + self.mesh.bounding_radius
                           * np.sqrt(np.einsum("ij,ij->i", spread, spread))).max())
            self.base_margin = max(self.base_margin, 4.0 * extra)
            self._build(rotation[0], position[0])
        if self.count == 0:
            return np.zeros(len(h)), self._lowest_points(h, nb, rotation, position)
        s = nb @ self.vertices.T + h[:, None]
        lowest = lambda: _lowest_points(s, self.vertices, rotation, position)  # noqa: E731
        if float(s.min()) >= 0.0:
            return np.zeros(len(h)), lowest()
        return _penetration_batch(self.band.sums_batch(s, h, nb), h, nb, rotation, position,
                                  plane.normal, lowest)

    def _lowest_points(self, h, nb, rotation, position):
        """World positions (B,3) of each pose's lowest vertex (h (B,) m, nb (B,3))."""
        vertices = self.vertices
        if len(vertices):
            s = nb @ vertices.T + h[:, None]
            low = s.min(axis=1)
            clear = np.array([self._clearance(h[b], nb[b]) for b in range(len(h))])
            if (low < clear).all():                     # no vertex outside the set is lower
                return _lowest_points(s, vertices, rotation, position)
        vertices = self.mesh.local_vertices
        return _lowest_points(nb @ vertices.T + h[:, None], vertices, rotation, position)

    @limited(SMALL_WORK_THREADS)
    def lowest_height(self, rotation: np.ndarray, position: np.ndarray) -> float:
        plane = self.plane
        h = float((position - plane.point) @ plane.normal)
        nb = plane.normal @ rotation
        if len(self.vertices):
            low = h + float((self.vertices @ nb).min())
            # Every other vertex is at least the clearance above the plane.
            if low < self._clearance(h, nb):
                return low
        return self.mesh.lowest_height(rotation, position, plane)


class TreeClip:
    """``LocalClip``'s clips over a large mesh's ``FaceTree``: a pose takes the leaves near
    the plane from a ``TreeBand`` (the tree walked again when the body moved more than its
    margin), batches and lowest heights walk the tree at every pose."""

    def __init__(self, mesh: ClippingMesh, plane: PlaneCollider):
        self.rebuilds = 0
        self.mesh, self.plane, self.tree = mesh, plane, mesh.tree
        self.count = self.tree.faces
        #: The leaves near the plane at a recent pose (``TreeBand``), rebuilt when the body
        #: moved more than ``margin`` (m) from it.
        self.band = None
        self.margin = TREE_BAND_MARGIN * self.tree.radius

    def compiled_band(self):
        """``LocalClip.compiled_band`` of the current ``TreeBand`` (no vertices: the tree
        answers the lowest vertex), or None before the first clip built one."""
        b = self.band
        if b is None:
            return None
        return ((self.tree.face_corners, self.tree.face_rows, b.base, NO_VERTICES, b.leaf_rows),
                np.array([b.h_ref, *b.nb_ref, b.margin, self.tree.radius]))

    def _clip(self, rotation: np.ndarray, position: np.ndarray) -> Penetration:
        plane = self.plane
        h, nb = _plane_pose(plane, rotation, position)
        if h >= self.mesh.bounding_radius:
            return _EMPTY
        band = self.band
        if band is None or band.moved(h, nb, self.tree.radius) >= self.margin:
            band = self.band = TreeBand(self.tree, h, nb, self.margin)
            self.rebuilds += 1
        return _penetration(band.sums(h, nb), h, nb, rotation, position, plane.normal)

    clip = limited(SMALL_WORK_THREADS)(_clip)

    def rebuild(self, rotation: np.ndarray, position: np.ndarray, reach: float = 0.0) -> None:
        """The band built at the pose (rotation (3,3), position (3,) m) for the poses within
        ``reach`` (m; at least the clipper's margin) of it: a coming step's vertex motion."""
        self.band = TreeBand(self.tree, *_plane_pose(self.plane, rotation, position),
                             max(self.margin, float(reach)))
        self.rebuilds += 1

    @limited(SMALL_WORK_THREADS)
    def clip_batch(self, rotation: np.ndarray, position: np.ndarray):
        """``LocalClip.clip_batch``: volumes (B,), centroids (B,3) (the lowest vertex where
        nothing is inside)."""
        if len(position) == 1 and (one := _one_pose(self, rotation, position)) is not None:
            return one
        plane = self.plane
        h, nb = _plane_pose(plane, rotation, position)
        lowest = lambda: self._lowest_points(h, nb, rotation, position)  # noqa: E731
        if len(position) == 1:
            return np.zeros(1), lowest()
        return _penetration_batch(self.tree.sums_batch(h, nb), h, nb, rotation, position,
                                  plane.normal, lowest)

    def _lowest_points(self, h, nb, rotation, position):
        """World positions (B,3) of each pose's lowest vertex (h (B,) m, nb (B,3))."""
        low = np.array([self.tree.lowest(float(h[b]), nb[b])[1] for b in range(len(h))])
        return position + np.matmul(rotation, low[:, :, None])[:, :, 0]

    @limited(SMALL_WORK_THREADS)
    def lowest_height(self, rotation: np.ndarray, position: np.ndarray) -> float:
        plane = self.plane
        h = float((position - plane.point) @ plane.normal)
        return self.tree.lowest(h, plane.normal @ rotation)[0]


def _lowest_points(s, vertices, rotation, position):
    """World positions (B,3) of each pose's lowest vertex (heights s (B,n) of ``vertices``)."""
    low = vertices[np.argmin(s, axis=1)]
    return position + np.matmul(rotation, low[:, :, None])[:, :, 0]


#: What one band kind has and the other has not: a ``DirectBand`` no whole-face sums below
#: it (it holds every face that may be inside) and no leaf rows (``TreeBand.leaf_rows``:
#: every face is classified); a ``TreeBand`` no vertices (its tree walk finds the lowest).
NO_BASE, NO_LEAVES, NO_VERTICES = np.zeros(16), np.zeros((0, clip_kernels.LEAF_COLUMNS)), np.zeros((0, 3))
#: A rebuilt band reaches this many times the current depth above the plane.
BAND_PER_DEPTH = 1.0
#: Meshes with more faces than this clip through a ``FaceTree`` (``TreeClip``), smaller ones
#: through a ``LocalClip``'s ``DirectBand``.
TREE_FACES = 100000
#: A ``TreeClip``'s band reaches at least this fraction of the mesh's radius R beyond the
#: plane (a compiled step rebuilds it to reach the step's motion: ``rigid_kernel.STEP_REACH``).
#: Wider: more leaves per clip (most skipped or added whole), fewer rebuilds (a tree walk and
#: a copy of the band's leaf rows). bench_scale's 1000-frame blob (R 1.3 m), this machine, when
#: a rebuild also copied the band's faces (~0.3 ms at 196608 faces): 0.005 4.33-4.47 s,
#: 0.01 4.49-4.51 s, 0.02 3.99-4.03 s, 0.04 4.23-4.25 s; after, 0.01 and 0.02 alike (noisy).
TREE_BAND_MARGIN = 0.02
#: Bands of meshes with more faces than this rebuild by the per-vertex clearances
#: (``LocalClip._clearances``: a 20480-face ball rolling on a floor rebuilt 207 times instead
#: of 357 in 10 s); smaller meshes keep the bound |dh| + R |dn| < m, so their clips (and
#: the published PAPER numbers) stay bit for bit (another band sums in another order).
FINE_CLEARANCE_FACES = 5000
#: A fine band (``FINE_CLEARANCE_FACES``) starts this many times wider than asked: compiled
#: clips (a few ns a face) cost less than the rebuilds saved (~0.5 ms at 20480 faces; a soft
#: 250-frame throw: 89 rebuilds at 1x, 0.115-0.118 s; 42 at 4x, 0.107 s). Twice the depth as
#: well tripled a refit's out-of-reach drag (its batches clip the whole band at every pose).
FINE_BAND_WIDTH = 4.0
#: Turns of the body-frame normal a band is checked for: m / R times 1, 2, 4, 8 (beyond
#: that it is rebuilt; more steps cost each rebuild more than they save).
CLEAR_TURNS = 4
