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

import numpy as np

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
        # A face wholly inside adds (offset + h area.nb) centre4: linear in h nb, so the sum
        # over those faces is two matrix-vector products with these (F,4) and (F,12) arrays.
        self.whole_const = self.offset[:, None] * self.centre4
        self.whole_area = (self.centre4[:, :, None] * self.area[:, None, :]).reshape(-1, 12)
        self.cols = [np.ascontiguousarray(self.f0[:, i]) for i in range(3)]
        #: (16,F) the two whole-face constants as rows (for prefix sums along faces).
        self.whole_rows = np.ascontiguousarray(np.concatenate([self.whole_const, self.whole_area], axis=1).T)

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
    """A band of faces clipped face by face (every face takes the corner weights): for small
    meshes, where the sorted band's bookkeeping costs more than it saves, and where this
    keeps the published arithmetic (the same products in the same order) bit for bit.

    Args:
        mesh: the whole mesh's ``FaceSet``; faces: (F,) increasing indices of the band's faces.
    """

    def __init__(self, mesh: FaceSet, faces: np.ndarray):
        corners = mesh.f0[faces]
        keep, local = np.unique(corners, return_inverse=True)
        local = local.reshape(-1, 3)
        self.vertices = mesh.vertices[keep]                          # (n_band,3) m
        self.f0 = local
        self.f1 = np.ascontiguousarray(local[:, [1, 2, 0]])
        self.f2 = np.ascontiguousarray(local[:, [2, 0, 1]])
        self.area, self.offset = mesh.area[faces], mesh.offset[faces]
        # contiguous, so the products' reshape is a view (a gathered axis-1 copy is not)
        self.terms, self.centre4 = np.ascontiguousarray(mesh.terms[:, faces]), mesh.centre4[faces]

    def __len__(self) -> int:
        return len(self.f0)

    def sums(self, s, height, nb):
        """[4 M, 3 V] (4,) from the band vertices' heights s (n_band,) (``FaceSet.sums``)."""
        small, whole = FaceSet.weights(s[self.f0], s[self.f1], s[self.f2], self.offset,
                                       height * (self.area @ nb))
        return small.reshape(-1) @ self.terms.reshape(-1, 4) + whole @ self.centre4

    def sums_batch(self, s, height, nb):
        """``sums`` for B poses: s (B,n_band), height (B,), nb (B,3) -> (B,4)."""
        small, whole = FaceSet.weights(s[:, self.f0], s[:, self.f1], s[:, self.f2], self.offset,
                                       height[:, None] * (nb @ self.area.T))
        return small.reshape(len(height), -1) @ self.terms.reshape(-1, 4) + whole @ self.centre4


class SortedBand:
    """The faces of a mesh near a plane, sorted by their highest corner's height at a
    reference pose, for exact clips at poses that moved less than the band's margin.

    At a pose whose vertex heights differ from the reference ones by at most ``shift`` (m),
    the faces whose highest corner was below -shift are wholly inside (a prefix of the
    order: its whole-face sums are cumulative sums, O(1)), the faces whose highest corner was
    above shift + ``spread`` (the largest corner height span of a face) are wholly outside
    (a suffix); only the window between is classified at the pose, from its corners' heights.

    Args:
        mesh: the whole mesh's ``FaceSet``.
        faces: (F,) indices of the band's faces in ``mesh``.
        corner_heights: (F,3) their corners' heights at the reference pose, m.
        nb: (3,) the plane's unit normal in the body frame at the reference pose.

    A vertex v's height changes by ``dh + v . dn`` when the centre's height changes by dh
    and the body-frame normal by dn; with ``nb . dn = -|dn|^2 / 2`` (both unit vectors),
    ``|v . dn| <= reach |dn| + |v . nb| |dn|^2 / 2``, ``reach`` the largest distance of a band
    vertex from the axis through the centre of mass along nb (``shift``).
    """

    def __init__(self, mesh: FaceSet, faces: np.ndarray, corner_heights: np.ndarray, nb: np.ndarray):
        top = corner_heights.max(axis=1)
        order = np.argsort(top, kind="stable")
        idx = faces[order]
        self.top = top[order]                                        # (F,) sorted, m
        self.spread = float((top - corner_heights.min(axis=1)).max()) if len(idx) else 0.0
        self.corners = mesh.vertices[mesh.f0[idx]]                   # (F,3,3) m
        #: Each corner's positions (F,3), contiguous: their heights are matrix-vector products.
        self.corner = [np.ascontiguousarray(self.corners[:, c]) for c in range(3)]
        self.offset, self.area, self.centre4 = mesh.offset[idx], mesh.area[idx], mesh.centre4[idx]
        self.whole_const, self.whole_area = mesh.whole_const[idx], mesh.whole_area[idx]
        flat = self.corners.reshape(-1, 3)
        along = flat @ nb
        #: (m) largest distance of a band vertex from the axis; largest |v . nb| (m).
        if len(idx):
            self.reach = float(np.sqrt(np.maximum((flat * flat).sum(axis=1) - along * along, 0.0).max()))
            self.depth = float(np.abs(along).max())
        else:
            self.reach = self.depth = 0.0
        # (F+1,16) prefix sums of [whole_const, whole_area]; summed along contiguous rows.
        whole = np.ascontiguousarray(mesh.whole_rows[:, idx])        # (16,F)
        cumulative = np.zeros((16, len(idx) + 1))
        np.cumsum(whole, axis=1, out=cumulative[:, 1:])
        self.cumulative = cumulative.T

    def __len__(self) -> int:
        return len(self.top)

    def shift(self, dh, dn_norm):
        """Bound (m) on the height change of any band vertex: dh (m) the centre's height
        change, dn_norm the length of the body-frame normal's change (float or arrays)."""
        return np.abs(dh) + self.reach * dn_norm + 0.5 * self.depth * dn_norm * dn_norm

    def window(self, shift: float) -> tuple[int, int]:
        """[k0, k1): faces possibly crossing at a pose moved by at most ``shift`` (m)."""
        k0 = int(np.searchsorted(self.top, -shift, side="left"))
        k1 = int(np.searchsorted(self.top, shift + self.spread, side="right"))
        return k0, max(k0, k1)

    def sums(self, shift: float, height: float, nb: np.ndarray) -> np.ndarray:
        """[4 M (3), 3 V] (4,) about the apex at one pose (``FaceSet.sums``): ``shift`` its
        bound on the vertex height change (m), ``height`` (m) of the centre of mass, nb (3,)."""
        k0, k1 = self.window(shift)
        head = self.cumulative[k0]
        out = head[:4] + height * (head[4:].reshape(4, 3) @ nb)
        if k1 == k0:
            return out
        s0, s1, s2 = (corner[k0:k1] @ nb + height for corner in self.corner)   # (w,) each
        b0, b1, b2 = s0 < 0.0, s1 < 0.0, s2 < 0.0
        full = b0 & b1 & b2
        weight = full.astype(np.float64)
        out += weight @ self.whole_const[k0:k1] + height * ((weight @ self.whole_area[k0:k1]).reshape(4, 3) @ nb)
        cross = np.flatnonzero((b0 | b1 | b2) & ~full)
        if len(cross):
            c, f = np.stack([s0[cross], s1[cross], s2[cross]], axis=1), cross + k0
            small, whole = FaceSet.weights(c, c[:, _NEXT], c[:, _LAST], self.offset[f],
                                           height * (self.area[f] @ nb))
            out += self._small_terms(small, f) + whole @ self.centre4[f]
        return out

    def _small_terms(self, small: np.ndarray, f: np.ndarray) -> np.ndarray:
        """``FaceSet.terms`` (of faces f) contracted with the weights ``small`` (...,3,k,3)
        -> (...,4), the terms built here from the corners (only the crossing faces')."""
        corners = self.corners[f]                                    # (k,3,3)
        edge_j = corners[:, _NEXT] - corners
        edge_l = corners[:, _LAST] - corners
        lead = small.shape[:-3]
        out = np.empty(lead + (4,))
        out[..., :3] = (np.einsum("...kc,kcx->...x", small[..., 0, :, :], corners)
                        + np.einsum("...kc,kcx->...x", small[..., 1, :, :], edge_j) / 3.0
                        + np.einsum("...kc,kcx->...x", small[..., 2, :, :], edge_l) / 3.0)
        out[..., 3] = small[..., 0, :, :].sum(axis=(-2, -1))
        return out

    def sums_batch(self, shift: float, height: np.ndarray, nb: np.ndarray) -> np.ndarray:
        """``sums`` for B poses: shift the largest bound (m), height (B,), nb (B,3) -> (B,4)."""
        b = len(height)
        k0, k1 = self.window(shift)
        head = self.cumulative[k0]
        out = head[:4] + height[:, None] * (nb @ head[4:].reshape(4, 3).T)
        if k1 == k0:
            return out
        s0, s1, s2 = (nb @ corner[k0:k1].T + height[:, None] for corner in self.corner)   # (B,w)
        b0, b1, b2 = s0 < 0.0, s1 < 0.0, s2 < 0.0
        full = b0 & b1 & b2
        cross = ((b0 | b1 | b2) & ~full).any(axis=0)
        weight = (full & ~cross).astype(np.float64)  # a face crossing in any pose takes the weights
        linear = (weight @ self.whole_area[k0:k1]).reshape(b, 4, 3)
        out += weight @ self.whole_const[k0:k1] + height[:, None] * np.einsum("bij,bj->bi", linear, nb)
        cross = np.flatnonzero(cross)
        if len(cross):
            c, f = np.stack([s0[:, cross], s1[:, cross], s2[:, cross]], axis=2), cross + k0
            small, whole = FaceSet.weights(c, c[..., _NEXT], c[..., _LAST], self.offset[f],
                                           height[:, None] * (nb @ self.area[f].T))
            out += self._small_terms(small, f) + whole @ self.centre4[f]
        return out


class FaceBlocks:
    """The faces of a mesh in blocks of ``BLOCK_FACES`` nearby faces, each block with a
    bounding sphere of its corners, to find the faces near a plane quickly.

    Args:
        vertices: (n,3) m; faces: (F,3) vertex indices.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        corners = vertices[faces]                                    # (F,3,3)
        order = np.argsort(_morton(corners.mean(axis=1)), kind="stable")
        k = -(-len(faces) // BLOCK_FACES)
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
        return np.sort(hit[hit >= 0])


def _morton(points: np.ndarray) -> np.ndarray:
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
