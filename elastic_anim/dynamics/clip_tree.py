"""Exact plane clips of a large mesh through a two-level tree of face blocks (no band).

A 100k-vertex body has 2e5 faces, of which a contact's crossing ring is O(sqrt(F)) (a few
hundred to a couple of thousand). ``FaceTree`` keeps the faces in Z-order, grouped into
leaves of ``LEAF_FACES`` nearby faces and those into top blocks of ``LEAF_GROUP`` leaves,
each with a bounding sphere of its corners and the sums of its faces' whole-face constants
(``FaceSet.whole_const`` / ``whole_area``). At a pose (height h of the centre of mass,
body-frame plane normal nb) a block whose sphere is wholly below the plane adds its sums (a
face wholly inside is linear in h nb), one wholly above adds nothing, and only the faces of
leaves whose sphere meets the plane are classified one by one (``FaceSet.sums``' arithmetic:
the same terms, summed in another order, so equal to rounding). Nothing depends on an earlier
pose, so nothing is rebuilt while the body moves (a band of faces near the plane, sorted or
not, was rebuilt every ~30 clips on such a mesh at ~10 ms each: more than its clips).
``TreeBand``: the leaves near the plane at one pose, for the next poses of a contact.

Shapes: F faces, K2 leaves, K1 top blocks; sums are the 16 whole-face columns
[whole_const (4), whole_area (12)]; heights in m.
"""

from __future__ import annotations

import functools

import numpy as np

from . import clip_kernels
from .clip_faces import FaceSet, morton

#: Faces per leaf: a leaf meeting the plane is clipped face by face, so small leaves keep
#: few faces off the waterline; the leaf bounds of the top blocks met are a short array.
LEAF_FACES = 16
#: Leaves per top block (128 faces): the top level is 1/128 of the faces, one product.
LEAF_GROUP = 8
#: Bounding radii are widened by this fraction of the mesh's radius, so rounding in a
#: height computed from a block centre never classifies a corner on the wrong side.
RADIUS_SLACK = 1e-9
#: Corners i+1 and i+2 of corner i (index arrays: cheaper than lists in the hot path).
_NEXT, _LAST = np.array([1, 2, 0]), np.array([2, 0, 1])


class FaceTree:
    """The faces of ``face_set`` in leaves and top blocks with bounding spheres and sums.

    Args:
        face_set: the whole mesh's ``FaceSet`` (body-frame vertices relative to the centre
            of mass, m).
    """

    def __init__(self, face_set: FaceSet):
        vertices, faces = face_set.vertices, face_set.f0
        n_faces = len(faces)
        corners = vertices[faces]                                    # (F,3,3) m
        order = np.argsort(morton(corners.mean(axis=1)), kind="stable")
        per_top = LEAF_FACES * LEAF_GROUP
        k1 = -(-n_faces // per_top)
        k2 = k1 * LEAF_GROUP
        padded = k1 * per_top
        # Padding faces are points (a corner of the last face): zero area, so every one of
        # their terms is an exact zero; they only fill the last block.
        pad = padded - n_faces
        corner_rows = np.concatenate([corners[order], np.broadcast_to(corners[order[-1], :1], (pad, 3, 3))])
        whole = np.zeros((padded, 16))
        whole[:n_faces] = face_set.whole_rows.T[order]
        area, offset, centre4 = np.zeros((padded, 3)), np.zeros(padded), np.zeros((padded, 4))
        area[:n_faces], offset[:n_faces] = face_set.area[order], face_set.offset[order]
        centre4[:n_faces] = face_set.centre4[order]
        centre4[n_faces:, :3], centre4[n_faces:, 3] = corner_rows[n_faces:, 0], 1.0
        #: (K2, 3, 3*LEAF_FACES) the corners, coordinate-major and corner-major inside
        #: (``nb @`` it gives each leaf's corner heights as [corner 0 of its faces, 1, 2]).
        self.columns = np.ascontiguousarray(
            corner_rows.reshape(k2, LEAF_FACES, 3, 3).transpose(0, 3, 2, 1).reshape(k2, 3, 3 * LEAF_FACES))
        #: (Fp,3,3) corners and (K2, LEAF_FACES, 8) [area (3), offset, centre4 (4)] per face
        #: in tree order (a face wholly inside adds (offset + h area . nb) centre4).
        self.face_corners = np.ascontiguousarray(corner_rows)
        self.face_data = np.ascontiguousarray(
            np.concatenate([area, offset[:, None], centre4], axis=1).reshape(k2, LEAF_FACES, 8))
        #: (K2, LEAF_FACES*3, 3) each leaf's corners (face-major; a view of the above), m.
        self.corners = self.face_corners.reshape(k2, LEAF_FACES * 3, 3)
        slack = RADIUS_SLACK * float(np.sqrt((vertices * vertices).sum(axis=1).max())) if len(vertices) else 0.0
        leaf_area = area.reshape(k2, LEAF_FACES, 3).sum(axis=1)
        #: Leaves' and top blocks' bounds (``_slabs``): centres (K,3) m, unit normals (K,3),
        #: half thicknesses (K,) m along them and radii (K,) m across (slack included).
        self.leaf_centres, self.leaf_normals, self.leaf_thick, self.leaf_radii = _slabs(
            self.corners, leaf_area, slack)
        self.top_centres, self.top_normals, self.top_thick, self.top_radii = _slabs(
            self.corners.reshape(k1, -1, 3), leaf_area.reshape(k1, LEAF_GROUP, 3).sum(axis=1), slack)
        self.leaf_sums = whole.reshape(k2, LEAF_FACES, 16).sum(axis=1)            # (K2,16)
        self.top_sums = self.leaf_sums.reshape(k1, LEAF_GROUP, 16).sum(axis=1)     # (K1,16)
        #: (K2, 26) each leaf's bounds, sums and faces in one row (``clip_kernels.LEAF_COLUMNS``).
        first = np.arange(k2, dtype=np.float64)[:, None] * LEAF_FACES
        self.leaf_rows = np.ascontiguousarray(np.concatenate([
            self.leaf_centres, self.leaf_normals, self.leaf_thick[:, None], self.leaf_radii[:, None],
            self.leaf_sums, first, first + LEAF_FACES], axis=1))
        #: (Fp, 8) ``face_data`` by face (a view), for the compiled sums of the faces of any leaves.
        self.face_rows = self.face_data.reshape(-1, 8)
        self._group = np.arange(LEAF_GROUP)
        #: (m) the largest distance of a vertex from the centre of mass.
        self.radius = float(np.sqrt((vertices * vertices).sum(axis=1).max())) if len(vertices) else 0.0

    @functools.cached_property
    def walk_arrays(self) -> tuple:
        """The bounds ``contact_kernel._lowest_height``'s walk takes: top blocks' centres
        (K1,3), normals (K1,3), half thicknesses (K1,) and radii (K1,), the same of the leaves
        (K2,...), and the leaves' corners (K2,3L,3), all m; writable C-ordered float64 like
        ``contact_kernel.NO_TREE`` (one compiled signature for either mesh)."""
        return tuple(np.ascontiguousarray(a, dtype=np.float64) for a in (
            self.top_centres, self.top_normals, self.top_thick, self.top_radii, self.leaf_centres,
            self.leaf_normals, self.leaf_thick, self.leaf_radii, self.corners))

    @property
    def faces(self) -> int:
        """Number of faces (padding included)."""
        return self.corners.shape[0] * LEAF_FACES

    def _leaves(self, s_top: np.ndarray, reach: np.ndarray):
        """Leaves (k,) of the top blocks that may meet the plane: ``s_top`` the top centres'
        heights (K1,) or (B,K1), ``reach`` the same shape, True where a block may meet it."""
        met = np.flatnonzero(reach if reach.ndim == 1 else reach.any(axis=0))
        return (met[:, None] * LEAF_GROUP + self._group).reshape(-1)

    def sums(self, h: float, nb: np.ndarray) -> np.ndarray:
        """[4 M (3), 3 V] (4,) about the apex (``FaceSet.sums``) at one pose: h (m) the height
        of the centre of mass, nb (3,) the plane's unit normal in the body frame."""
        s1 = self.top_centres @ nb + h                               # (K1,) m
        r1 = slab_reach(self.top_normals @ nb, self.top_thick, self.top_radii)
        whole = (s1 < -r1).astype(np.float64) @ self.top_sums       # (16,) blocks wholly in
        leaves = self._leaves(s1, np.abs(s1) <= r1)
        if len(leaves):
            s2 = self.leaf_centres[leaves] @ nb + h
            r2 = slab_reach(self.leaf_normals[leaves] @ nb, self.leaf_thick[leaves], self.leaf_radii[leaves])
            whole += (s2 < -r2).astype(np.float64) @ self.leaf_sums[leaves]
            leaves = leaves[np.abs(s2) <= r2]
        out = whole[:4] + h * (whole[4:].reshape(4, 3) @ nb)
        if not len(leaves):
            return out
        s = (nb @ self.columns[leaves] + h).reshape(-1, 3, LEAF_FACES)       # (k,3,L) m
        b0, b1, b2 = s[:, 0] < 0.0, s[:, 1] < 0.0, s[:, 2] < 0.0            # (k,L) each
        full = b0 & b1 & b2
        data = self.face_data[leaves].reshape(-1, 8)
        d = data[:, 3] + h * (data[:, 0:3] @ nb)                             # (k*L,) m^3
        out += (full.reshape(-1) * d) @ data[:, 4:8]
        cross = np.flatnonzero((b0 | b1 | b2) & ~full)
        if len(cross):
            c = s.transpose(1, 0, 2).reshape(3, -1)[:, cross]                # (3,c) by corner
            q, r = np.divmod(cross, LEAF_FACES)
            out += crossing_terms(c[None], self.face_corners[leaves[q] * LEAF_FACES + r],
                                  d[cross][None], data[cross, 4:8])[0]
        return out

    def sums_batch(self, h: np.ndarray, nb: np.ndarray) -> np.ndarray:
        """``sums`` for B poses: h (B,) m, nb (B,3) -> (B,4). A block counts as wholly inside
        per pose (its faces then count at no other level for that pose); the faces of a leaf
        that may meet the plane at any pose are classified at every other pose (a face
        crossing at any pose takes the corner weights at all)."""
        b = len(h)
        s1 = nb @ self.top_centres.T + h[:, None]                    # (B,K1)
        r1 = slab_reach(nb @ self.top_normals.T, self.top_thick, self.top_radii)
        deep = s1 < -r1
        whole = deep.astype(np.float64) @ self.top_sums              # (B,16)
        met = np.flatnonzero((np.abs(s1) <= r1).any(axis=0))
        if len(met):
            leaves = (met[:, None] * LEAF_GROUP + self._group).reshape(-1)
            covered = np.repeat(deep[:, met], LEAF_GROUP, axis=1)   # (B,k) inside at the top
            s2 = nb @ self.leaf_centres[leaves].T + h[:, None]       # (B,k)
            r2 = slab_reach(nb @ self.leaf_normals[leaves].T, self.leaf_thick[leaves], self.leaf_radii[leaves])
            inside = (s2 < -r2) & ~covered
            whole += inside.astype(np.float64) @ self.leaf_sums[leaves]
            keep = (np.abs(s2) <= r2).any(axis=0)
            leaves, covered = leaves[keep], (covered | inside)[:, keep]
        else:
            leaves = met
        out = whole[:, :4] + h[:, None] * np.einsum("bij,bj->bi", whole[:, 4:].reshape(b, 4, 3), nb)
        if not len(leaves):
            return out
        s = (np.einsum("bx,kxn->bkn", nb, self.columns[leaves]) + h[:, None, None]).reshape(b, -1, 3, LEAF_FACES)
        b0, b1, b2 = s[:, :, 0] < 0.0, s[:, :, 1] < 0.0, s[:, :, 2] < 0.0   # (B,k,L)
        free = ~covered[:, :, None]                                  # not counted above
        full = b0 & b1 & b2
        cross = ((b0 | b1 | b2) & ~full & free).reshape(b, -1).any(axis=0)
        full = (full & free).reshape(b, -1) & ~cross                 # (B,k*L)
        data = self.face_data[leaves].reshape(-1, 8)
        d = data[:, 3] + h[:, None] * (nb @ data[:, 0:3].T)          # (B,k*L) m^3
        out += (full * d) @ data[:, 4:8]
        cross = np.flatnonzero(cross)
        if len(cross):
            c = s.transpose(0, 2, 1, 3).reshape(b, 3, -1)[:, :, cross]    # (B,3,c) by corner
            # a face counted wholly inside above, at a pose: all outside there (adds nothing)
            c = np.where(free.repeat(LEAF_FACES, axis=2).reshape(b, 1, -1)[:, :, cross], c, 1.0)
            q, r = np.divmod(cross, LEAF_FACES)
            out += crossing_terms(c, self.face_corners[leaves[q] * LEAF_FACES + r], d[:, cross],
                                  data[cross, 4:8])
        return out

    def lowest(self, h: float, nb: np.ndarray) -> tuple[float, np.ndarray]:
        """Height (m) above the plane of the lowest corner at one pose, and that corner (3,)
        in the body frame: only leaves whose sphere reaches below the lowest leaf top."""
        if clip_kernels.ENABLED:
            low, k = clip_kernels.tree_lowest(
                self.top_centres, self.top_normals, self.top_thick, self.top_radii,
                self.leaf_centres, self.leaf_normals, self.leaf_thick, self.leaf_radii,
                LEAF_GROUP, self.corners, h, nb[0], nb[1], nb[2])
            return low, self.corners.reshape(-1, 3)[k]
        s1 = self.top_centres @ nb + h
        r1 = slab_reach(self.top_normals @ nb, self.top_thick, self.top_radii)
        tops = np.flatnonzero(s1 - r1 <= (s1 + r1).min())
        leaves = (tops[:, None] * LEAF_GROUP + self._group).reshape(-1)
        s2 = self.leaf_centres[leaves] @ nb + h
        r2 = slab_reach(self.leaf_normals[leaves] @ nb, self.leaf_thick[leaves], self.leaf_radii[leaves])
        leaves = leaves[s2 - r2 <= (s2 + r2).min()]
        corners = self.corners[leaves].reshape(-1, 3)
        s = corners @ nb
        k = int(np.argmin(s))
        return h + float(s[k]), corners[k]


class TreeBand:
    """The leaves of a ``FaceTree`` near the plane at a reference pose, for the poses within
    ``margin`` of it: ``FaceTree.sums`` without walking the tree (consecutive clips of a
    contact move the body by far less than a leaf).

    At the reference pose (h m, nb (3,)) blocks more than ``margin`` (m) below the plane
    beyond their reach are summed once (``base``); leaves within margin of it are copied
    out contiguously and classified face by face at every pose. Valid while every vertex
    moved by less than the margin: |dh| + R |dn| < margin (``moved``), R the largest
    vertex distance from the centre of mass.
    """

    def __init__(self, tree: FaceTree, h: float, nb: np.ndarray, margin: float):
        self.h_ref, self.nb_ref, self.margin = h, nb, margin
        self._tree = tree
        if clip_kernels.ENABLED:      # the walk in one compiled pass (~20 us instead of ~250)
            self.base = np.empty(16)
            found = np.empty(len(tree.leaf_centres), dtype=np.int64)
            count = clip_kernels.tree_band(
                tree.top_centres, tree.top_normals, tree.top_thick, tree.top_radii, tree.top_sums,
                tree.leaf_centres, tree.leaf_normals, tree.leaf_thick, tree.leaf_radii,
                tree.leaf_sums, LEAF_GROUP, h, nb[0], nb[1], nb[2], margin, self.base, found)
            leaves = found[:count]
        else:
            s1 = tree.top_centres @ nb + h
            r1 = slab_reach(tree.top_normals @ nb, tree.top_thick, tree.top_radii) + margin
            base = (s1 < -r1).astype(np.float64) @ tree.top_sums
            leaves = tree._leaves(s1, np.abs(s1) <= r1)
            s2 = tree.leaf_centres[leaves] @ nb + h
            r2 = slab_reach(tree.leaf_normals[leaves] @ nb, tree.leaf_thick[leaves],
                            tree.leaf_radii[leaves]) + margin
            self.base = base + (s2 < -r2).astype(np.float64) @ tree.leaf_sums[leaves]   # (16,)
            leaves = leaves[np.abs(s2) <= r2]
        #: The band's leaves (k,) int.
        self.leaf_ids = leaves
        #: (k, 26) the band's leaves' rows (``FaceTree.leaf_rows``): a leaf off the plane at
        #: a pose is skipped or added whole, the others' faces are read from the tree's arrays
        #: (``clip_kernels.face_sums``): a rebuild copies these rows only, not the faces.
        self.leaf_rows = tree.leaf_rows[leaves]
        self.leaves = len(leaves)

    @functools.cached_property
    def corners(self) -> np.ndarray:
        """The band's leaves' corners (k L,3,3) by face, contiguous (the numpy clip's copy)."""
        return self._tree.face_corners.reshape(-1, LEAF_FACES, 3, 3)[self.leaf_ids].reshape(-1, 3, 3)

    @functools.cached_property
    def data(self) -> np.ndarray:
        """The band's leaves' face data (k L,8) [area (3), offset, centre4 (4)], contiguous."""
        return self._tree.face_data[self.leaf_ids].reshape(-1, 8)

    @functools.cached_property
    def columns(self) -> np.ndarray:
        """The band's leaves' corners (k,3,3L) by coordinate (the numpy clip's layout)."""
        return self._tree.columns[self.leaf_ids]

    def moved(self, h: float, nb: np.ndarray, radius: float) -> float:
        """Bound (m) on how far any vertex moved from the reference pose (radius R, m)."""
        dn = nb - self.nb_ref
        return abs(h - self.h_ref) + radius * float(np.sqrt(dn @ dn))

    def sums(self, h: float, nb: np.ndarray) -> np.ndarray:
        """``FaceTree.sums`` (4,) at a pose that ``moved`` less than the margin."""
        base = self.base
        out = base[:4] + h * (base[4:].reshape(4, 3) @ nb)
        if not self.leaves:
            return out
        if clip_kernels.ENABLED:
            return clip_kernels.face_sums(self.leaf_rows, self._tree.face_corners, self._tree.face_rows, h, nb,
                                          out)
        s = (nb @ self.columns + h).reshape(-1, 3, LEAF_FACES)               # (k,3,L) m
        b0, b1, b2 = s[:, 0] < 0.0, s[:, 1] < 0.0, s[:, 2] < 0.0
        full = b0 & b1 & b2
        data = self.data
        d = data[:, 3] + h * (data[:, 0:3] @ nb)                             # (k*L,) m^3
        out += (full.reshape(-1) * d) @ data[:, 4:8]
        cross = np.flatnonzero((b0 | b1 | b2) & ~full)
        if len(cross):
            c = s.transpose(1, 0, 2).reshape(3, -1)[:, cross]
            out += crossing_terms(c[None], self.corners[cross], d[cross][None], data[cross, 4:8])[0]
        return out


def crossing_terms(s: np.ndarray, corners: np.ndarray, d: np.ndarray, centre4: np.ndarray) -> np.ndarray:
    """[4 M, 3 V] (B,4) of faces that may cross the plane at B poses (``FaceSet.weights``'
    closed form, arranged by corner).

    s (B,3,k) corner heights (m, by corner), corners (k,3,3) m, d (B,k) m^3 each face's
    offset + h area . nb (its apex-relative y . a_f), centre4 (k,4) [centroid, 1]. A face
    with every corner inside adds its whole term d centre4. One with a corner P alone on
    its side adds the small triangle at P, signed + when P is inside, - when it is outside
    (then the whole face counts too): with J, L the next corners and edge parameters
    t_j = s_P / (s_P - s_J), t_l = s_P / (s_P - s_L), its 3 V is t_j t_l d and its 4 M is
    3 V times the mean of P and the two crossing points, i.e. corner weights
    (3 - t_j - t_l) / 3 on P, t_j / 3 on J and t_l / 3 on L."""
    below = s < 0.0
    odd = (below != below[:, _NEXT]) & (below != below[:, _LAST])    # alone on its side
    tj = s / np.where(odd, s - s[:, _NEXT], 1.0)
    tl = s / np.where(odd, s - s[:, _LAST], 1.0)
    volume = tj * tl * d[:, None, :]
    small = np.where(odd, np.where(below, volume, -volume), 0.0)      # (B,3,k) signed 3 V
    third_j, third_l = small * tj / 3.0, small * tl / 3.0
    weight = small - third_j - third_l + third_j[:, _LAST] + third_l[:, _NEXT]   # per corner
    whole = (odd & ~below).any(axis=1) | below.all(axis=1)            # (B,k) whole face counts
    out = (whole * d) @ centre4
    out[:, :3] += weight.transpose(0, 2, 1).reshape(len(s), -1) @ corners.reshape(-1, 3)
    out[:, 3] += small.sum(axis=(1, 2))
    return out


def _slabs(groups: np.ndarray, area: np.ndarray, slack: float):
    """Bounds of point groups (K,p,3) m, each a disc-shaped slab about its faces' summed
    area vector ``area`` (K,3): centres (K,3) m, unit normals n (K,3), half thicknesses t (K,)
    m along n and radii rho (K,) m across it, both widened by ``slack`` (m). A point p of a
    group is within t |n . u| + rho sqrt(1 - (n . u)^2) of the centre along any unit u
    (``slab_reach``): for a patch nearly facing the plane far less than its bounding sphere."""
    length = np.sqrt((area * area).sum(axis=1))
    normal = np.where(length[:, None] > 0.0, area / np.where(length > 0.0, length, 1.0)[:, None], [[0.0, 0.0, 1.0]])
    middle = 0.5 * (groups.min(axis=1) + groups.max(axis=1))
    along = np.einsum("kpi,ki->kp", groups - middle[:, None, :], normal)      # (K,p)
    mid = 0.5 * (along.min(axis=1) + along.max(axis=1))
    centres = middle + mid[:, None] * normal
    thick = 0.5 * (along.max(axis=1) - along.min(axis=1))
    gap = groups - centres[:, None, :]
    across = np.maximum((gap * gap).sum(axis=2) - (along - mid[:, None]) ** 2, 0.0)
    return centres, normal, thick + slack, np.sqrt(across.max(axis=1)) + slack


def slab_reach(cos: np.ndarray, thick: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Largest distance (m) along the plane normal from a slab's centre to its points:
    t |cos| + rho sin, with cos (...,K) the cosines between the slab and plane normals."""
    return thick * np.abs(cos) + radius * np.sqrt(np.maximum(1.0 - cos * cos, 0.0))
