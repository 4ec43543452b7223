"""Per-face constants and sums of the exact plane clip (``penetration``), and face blocks.

With ``y`` positions relative to an apex on the plane, the clipped solid's ``3 V`` and
``4 M`` are sums over faces of closed-form terms (``penetration.ClippingMesh``). A face is
either outside (adds nothing), wholly inside (adds ``(offset + h area.nb) centre4``, linear
in ``h nb``, so a set of such faces adds two precomputed sums), or crossing the plane (corner
weights from the three vertex heights). Only the crossing faces take the per-face weights.

``FaceBlocks``: the faces in spatially compact blocks with bounding spheres, so the faces
near a plane are found without visiting the whole mesh (a 100k-vertex body has 2e5 faces;
a contact band a few thousand).
"""

from __future__ import annotations

import functools

import numpy as np

from . import clip_kernels

#: Faces per block of ``FaceBlocks``: small enough that a band's blocks hold few faces
#: outside it, large enough that the block bounds are a short array.
BLOCK_FACES = 128


class FaceSet:
    """Per-face constants of the clip formula for a set of faces (vertex indices local).

    Args:
        vertices: (n,3) body-frame vertices, m.
        faces: (F,3) outward-wound triangles (indices into ``vertices``).
    """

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
        #: (F,4) [centroid, 1]: a whole face's moment and 3 V per unit of its y . a_f.
        self.centre4 = np.concatenate([centre, np.ones((len(faces), 1))], axis=1)
        # A face wholly inside adds (offset + h area.nb) centre4: linear in h nb, so the sum
        # over those faces is two matrix-vector products with these (F,4) and (F,12) arrays.
        self.whole_const = self.offset[:, None] * self.centre4
        self.whole_area = (self.centre4[:, :, None] * self.area[:, None, :]).reshape(-1, 12)
        self.cols = [np.ascontiguousarray(self.f0[:, i]) for i in range(3)]
        #: (16,F) the two whole-face constants as rows (for prefix sums along faces).
        self.whole_rows = np.ascontiguousarray(np.concatenate([self.whole_const, self.whole_area], axis=1).T)

    @functools.cached_property
    def corner_data(self) -> tuple[np.ndarray, np.ndarray]:
        """Every face's corners (F,3,3) m and [area (3), offset, centre4 (4)] (F,8), contiguous:
        the compiled law's layout, gathered by each ``DirectBand``."""
        corners = np.ascontiguousarray(self.vertices[self.f0])
        data = np.ascontiguousarray(np.concatenate([self.area, self.offset[:, None], self.centre4], axis=1))
        return corners, data

    @functools.cached_property
    def terms(self) -> np.ndarray:
        """(3,F,3,4) products with the corner weights giving the moment (x, y, z) and 3 V
        (last column): [small triangle at each corner, times t_j, times t_l]. Built on first
        use (a ``FaceTree`` mesh never needs them: 3 MB per 10^4 faces)."""
        corners = self.vertices[self.f0]                             # (F,3 corners,3)
        edge_j = self.vertices[self.f1] - corners                    # corner i -> i+1
        edge_l = self.vertices[self.f2] - corners                    # corner i -> i+2
        terms = np.zeros((3, len(self.f0), 3, 4))
        terms[0, :, :, :3], terms[0, :, :, 3] = corners, 1.0
        terms[1, :, :, :3] = edge_j / 3.0
        terms[2, :, :, :3] = edge_l / 3.0
        return terms

    @staticmethod
    def weights(s0, s1, s2, offset, height_area):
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

    def sums(self, s, height, nb):
        """[4 M (3), 3 V] (4,) about the apex for one pose: s (n,) vertex heights (m),
        height (m, float) of the centre of mass, nb (3,) the plane normal in the body frame.

        Faces wholly inside come from the whole-face constants; only the faces crossing the
        plane take the corner weights (the same terms, summed in another order)."""
        below = s < 0.0
        b0, b1, b2 = below[self.cols[0]], below[self.cols[1]], below[self.cols[2]]
        full = b0 & b1 & b2
        cross = np.flatnonzero((b0 | b1 | b2) & ~full)
        weight = full.astype(np.float64)
        out = weight @ self.whole_const + height * ((weight @ self.whole_area).reshape(4, 3) @ nb)
        if len(cross):
            f0, f1, f2 = self.f0[cross], self.f1[cross], self.f2[cross]
            small, whole = self.weights(s[f0], s[f1], s[f2], self.offset[cross],
                                        height * (self.area[cross] @ nb))
            out += small.reshape(-1) @ self.terms[:, cross].reshape(-1, 4) + whole @ self.centre4[cross]
        return out


class DirectBand:
    """A band of faces clipped face by face (every face takes the corner weights): for meshes
    up to ``penetration.TREE_FACES`` faces, where a tree's bookkeeping costs more than it
    saves. Its numpy loops keep the published arithmetic (the same products in the same
    order) bit for bit; where numba is installed the clips run ``clip_kernels``' compiled
    loops instead (the same terms face by face: equal to rounding, 10-14 times faster).

    Args:
        mesh: the whole mesh's ``FaceSet``; faces: (F,) increasing indices of the band's faces.
    """

    def __init__(self, mesh: FaceSet, faces: np.ndarray):
        corners = np.take(mesh.f0, faces, axis=0)        # (np.take: 3x an index's speed here)
        # np.unique(corners, return_inverse=True) by a mark per mesh vertex: the same sorted
        # vertices and local indices without sorting the band's corners at every rebuild.
        used = np.zeros(len(mesh.vertices), dtype=bool)
        used[corners] = True
        keep = np.flatnonzero(used)
        slot = np.empty(len(mesh.vertices), dtype=np.intp)
        slot[keep] = np.arange(len(keep))
        self.vertices = np.take(mesh.vertices, keep, axis=0)        # (n_band,3) m
        self.f0 = np.take(slot, corners)                             # (F,3) local indices
        self._mesh, self._faces = mesh, faces

    # The rest is built at first use: a contact with the compiled law reads only the
    # vertices and ``corner_data`` of its bands (rebuilt a few times per contact).
    @functools.cached_property
    def f1(self) -> np.ndarray:
        return np.ascontiguousarray(self.f0[:, [1, 2, 0]])

    @functools.cached_property
    def f2(self) -> np.ndarray:
        return np.ascontiguousarray(self.f0[:, [2, 0, 1]])

    @functools.cached_property
    def area(self) -> np.ndarray:
        return self._mesh.area[self._faces]

    @functools.cached_property
    def offset(self) -> np.ndarray:
        return self._mesh.offset[self._faces]

    @functools.cached_property
    def centre4(self) -> np.ndarray:
        return self._mesh.centre4[self._faces]

    @functools.cached_property
    def corner_data(self) -> tuple[np.ndarray, np.ndarray]:
        """The band's faces in ``FaceTree``'s layout for the compiled law (``rigid_kernel``):
        corners (F,3,3) m and (F,8) [area (3), offset, centre4 (4)], contiguous (rows of the
        whole mesh's ``FaceSet.corner_data``)."""
        corners, data = self._mesh.corner_data
        return np.take(corners, self._faces, axis=0), np.take(data, self._faces, axis=0)

    @functools.cached_property
    def terms(self) -> np.ndarray:
        """The band's ``FaceSet.terms`` (3,F,3,4), contiguous (so the products' reshape is a
        view); only the numpy loops use them, built at their first clip."""
        return np.ascontiguousarray(self._mesh.terms[:, self._faces])

    def __len__(self) -> int:
        return len(self.f0)

    def pose_sums(self, height: float, nb: np.ndarray):
        """[4 M, 3 V] (4,) at one pose (h m, nb (3,)), or None when no band vertex is below
        the plane (then nothing is inside)."""
        if clip_kernels.ENABLED:
            return clip_kernels.band_sums(self.vertices, self.f0, self.area, self.offset,
                                          self.centre4, height, nb)
        s = self.vertices @ nb + height
        return None if s.min() >= 0.0 else self.sums(s, height, nb)

    def sums(self, s, height, nb):
        """[4 M, 3 V] (4,) from the band vertices' heights s (n_band,) (``FaceSet.sums``)."""
        small, whole = FaceSet.weights(s[self.f0], s[self.f1], s[self.f2], self.offset,
                                       height * (self.area @ nb))
        return small.reshape(-1) @ self.terms.reshape(-1, 4) + whole @ self.centre4

    def sums_batch(self, s, height, nb):
        """``sums`` for B poses: s (B,n_band), height (B,), nb (B,3) -> (B,4)."""
        if clip_kernels.ENABLED:
            return clip_kernels.band_sums_batch(s, self.vertices, self.f0, self.area, self.offset,
                                                self.centre4, height, nb)
        small, whole = FaceSet.weights(s[:, self.f0], s[:, self.f1], s[:, self.f2], self.offset,
                                       height[:, None] * (nb @ self.area.T))
        return small.reshape(len(height), -1) @ self.terms.reshape(-1, 4) + whole @ self.centre4


class FaceBlocks:
    """The faces of a mesh in blocks of ``BLOCK_FACES`` nearby faces, each block with a
    bounding sphere of its corners, to find the faces near a plane quickly.

    Args:
        vertices: (n,3) m; faces: (F,3) vertex indices.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        corners = vertices[faces]                                    # (F,3,3)
        order = np.argsort(morton(corners.mean(axis=1)), kind="stable")
        k = -(-len(faces) // BLOCK_FACES)
        self.face_count = len(faces)
        #: (K, BLOCK_FACES) face indices per block, -1 padding the last block.
        self.members = np.full(k * BLOCK_FACES, -1, dtype=np.int64)
        self.members[:len(faces)] = order
        self.members = self.members.reshape(k, BLOCK_FACES)
        padded = corners[np.where(self.members >= 0, self.members, order[-1])]   # (K,bf,3,3)
        lo, hi = padded.min(axis=(1, 2)), padded.max(axis=(1, 2))
        self.centres = 0.5 * (lo + hi)                               # (K,3) m
        gap = padded - self.centres[:, None, None, :]
        self.radii = np.sqrt((gap * gap).sum(axis=3).max(axis=(1, 2)))   # (K,) m

    def below(self, s_centres: np.ndarray, level: float) -> np.ndarray:
        """Faces (index array, increasing) of the blocks that may reach below ``level``
        (m), given the signed heights (K,) of the block centres."""
        hit = self.members[s_centres - self.radii < level].reshape(-1)
        # a face is in one block only: marking them gives them in increasing order unsorted
        mark = np.zeros(self.face_count, dtype=bool)
        mark[hit[hit >= 0]] = True
        return np.flatnonzero(mark)

    def band(self, vertices: np.ndarray, faces: np.ndarray, nb: np.ndarray, h: float, base: float,
             per_depth: float, compiled: bool = True):
        """A plane's band at a pose (h m, body-frame normal nb (3,)): (heights (n,) m of the
        vertices (n,3) m, increasing indices of the faces (F,3) with a corner below the margin,
        the margin m: ``base``, or ``per_depth`` times the deepest vertex's depth where that is
        more). ``compiled``: in one compiled pass where numba is (a 20480-face ball: 0.07
        against 0.2 ms in numpy; a small mesh gains less than loading the loop costs once)."""
        if compiled and clip_kernels.ENABLED:
            s, out = np.empty(len(vertices)), np.empty(len(faces), dtype=np.int64)
            count, m = clip_kernels.band_faces(vertices, faces, self.centres, self.radii, self.members,
                                               float(nb[0]), float(nb[1]), float(nb[2]), h, base,
                                               per_depth, s, out)
            return s, out[:count], m
        s = vertices @ nb + h
        m = max(base, per_depth * -float(s.min()))
        cand = self.below(self.centres @ nb + h, m)
        h0, h1, h2 = (s[faces[cand, i]] for i in range(3))                  # corner heights (F,)
        return s, cand[np.minimum(np.minimum(h0, h1), h2) < m], m


def morton(points: np.ndarray) -> np.ndarray:
    """Z-order keys (n,) of points (n,3): 10 bits per axis over their bounding box."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    q = ((points - lo) / np.maximum(hi - lo, 1e-300) * 1023.0).astype(np.int64)
    key = np.zeros(len(points), dtype=np.int64)
    for bit in range(10):
        for axis in range(3):
            key |= ((q[:, axis] >> bit) & 1) << (3 * bit + axis)
    return key


# Which corners are inside, as a code b0 + 2 b1 + 4 b2 -> coefficient of the small triangle
# at each corner (+1: the one inside corner; -1: the one outside corner, subtracted from the
# whole face) and whether the whole face counts.
_CODE_WEIGHTS = np.array([1, 2, 4])
_NEXT, _LAST = [1, 2, 0], [2, 0, 1]      # corners i+1, i+2 of corner i
_CORNER_COEF = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, -1],
                         [0, 0, 1], [0, -1, 0], [-1, 0, 0], [0, 0, 0]], dtype=np.float64)
_FULL_COEF = np.array([0, 0, 0, 1, 0, 1, 1, 1], dtype=np.float64)
