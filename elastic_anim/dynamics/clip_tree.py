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
pose, so nothing is rebuilt while the body moves (the sorted band's rebuilds cost more than
its clips on such a mesh).

Shapes: F faces, K2 leaves, K1 top blocks; sums are the 16 whole-face columns
[whole_const (4), whole_area (12)]; heights in m.
"""

from __future__ import annotations

import numpy as np

from .clip_faces import FaceSet, _LAST, _NEXT, _morton

#: Faces per leaf: a leaf meeting the plane is clipped face by face, so small leaves keep
#: few faces off the waterline; the leaf bounds of the top blocks met are a short array.
LEAF_FACES = 16
#: Leaves per top block (128 faces): the top level is 1/128 of the faces, one product.
LEAF_GROUP = 8
#: Bounding radii are widened by this fraction of the mesh's radius, so rounding in a
#: height computed from a block centre never classifies a corner on the wrong side.
RADIUS_SLACK = 1e-9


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
        order = np.argsort(_morton(corners.mean(axis=1)), kind="stable")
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
        #: (K2, LEAF_FACES*3, 3) each leaf's corners (face-major), m.
        self.corners = np.ascontiguousarray(corner_rows.reshape(k2, LEAF_FACES * 3, 3))
        #: (K2, LEAF_FACES, 24) per face [whole (16), area (3), offset, centre4 (4)].
        self.data = np.ascontiguousarray(np.concatenate(
            [whole, area, offset[:, None], centre4], axis=1).reshape(k2, LEAF_FACES, 24))
        slack = RADIUS_SLACK * float(np.sqrt((vertices * vertices).sum(axis=1).max())) if len(vertices) else 0.0
        self.leaf_centres, self.leaf_radii = _spheres(self.corners, slack)        # (K2,3), (K2,)
        self.top_centres, self.top_radii = _spheres(self.corners.reshape(k1, -1, 3), slack)
        self.leaf_sums = whole.reshape(k2, LEAF_FACES, 16).sum(axis=1)            # (K2,16)
        self.top_sums = self.leaf_sums.reshape(k1, LEAF_GROUP, 16).sum(axis=1)     # (K1,16)
        self._group = np.arange(LEAF_GROUP)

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
        r1 = self.top_radii
        whole = (s1 < -r1).astype(np.float64) @ self.top_sums       # (16,) blocks wholly in
        leaves = self._leaves(s1, np.abs(s1) <= r1)
        if len(leaves):
            s2 = self.leaf_centres[leaves] @ nb + h
            r2 = self.leaf_radii[leaves]
            whole += (s2 < -r2).astype(np.float64) @ self.leaf_sums[leaves]
            leaves = leaves[np.abs(s2) <= r2]
        out = whole[:4] + h * (whole[4:].reshape(4, 3) @ nb)
        if not len(leaves):
            return out
        corners = self.corners[leaves].reshape(-1, 3)                # (k*L*3, 3)
        s = (corners @ nb + h).reshape(-1, 3)                        # (k*L, 3) corner heights
        data = self.data[leaves].reshape(-1, 24)
        inside = (s < 0.0).sum(axis=1)
        full = (inside == 3).astype(np.float64)
        w = full @ data[:, :16]
        out += w[:4] + h * (w[4:].reshape(4, 3) @ nb)
        cross = np.flatnonzero((inside > 0) & (inside < 3))
        if len(cross):
            c = s[cross]
            d = data[cross]
            small, whole_w = FaceSet.weights(c, c[:, _NEXT], c[:, _LAST], d[:, 19], h * (d[:, 16:19] @ nb))
            out += small_terms(small, corners.reshape(-1, 3, 3)[cross]) + whole_w @ d[:, 20:24]
        return out

    def sums_batch(self, h: np.ndarray, nb: np.ndarray) -> np.ndarray:
        """``sums`` for B poses: h (B,) m, nb (B,3) -> (B,4). A block counts as wholly inside
        per pose; the faces of a leaf that may meet the plane at any pose are classified
        at every pose (a face crossing at any pose takes the corner weights at all)."""
        b = len(h)
        s1 = nb @ self.top_centres.T + h[:, None]                    # (B,K1)
        r1 = self.top_radii
        whole = (s1 < -r1).astype(np.float64) @ self.top_sums        # (B,16)
        leaves = self._leaves(s1, np.abs(s1) <= r1)
        if len(leaves):
            s2 = nb @ self.leaf_centres[leaves].T + h[:, None]       # (B,k)
            r2 = self.leaf_radii[leaves]
            whole += (s2 < -r2).astype(np.float64) @ self.leaf_sums[leaves]
            leaves = leaves[(np.abs(s2) <= r2).any(axis=0)]
        out = whole[:, :4] + h[:, None] * np.einsum("bij,bj->bi", whole[:, 4:].reshape(b, 4, 3), nb)
        if not len(leaves):
            return out
        corners = self.corners[leaves].reshape(-1, 3)
        s = (nb @ corners.T + h[:, None]).reshape(b, -1, 3)          # (B,k*L,3)
        data = self.data[leaves].reshape(-1, 24)
        inside = (s < 0.0).sum(axis=2)                               # (B,k*L)
        cross = ((inside > 0) & (inside < 3)).any(axis=0)
        full = ((inside == 3) & ~cross).astype(np.float64)
        w = full @ data[:, :16]                                      # (B,16)
        out += w[:, :4] + h[:, None] * np.einsum("bij,bj->bi", w[:, 4:].reshape(b, 4, 3), nb)
        cross = np.flatnonzero(cross)
        if len(cross):
            c = s[:, cross]                                          # (B,k,3)
            d = data[cross]
            small, whole_w = FaceSet.weights(c, c[..., _NEXT], c[..., _LAST], d[:, 19],
                                             h[:, None] * (nb @ d[:, 16:19].T))
            out += small_terms(small, corners.reshape(-1, 3, 3)[cross]) + whole_w @ d[:, 20:24]
        return out

    def lowest(self, h: float, nb: np.ndarray) -> tuple[float, np.ndarray]:
        """Height (m) above the plane of the lowest corner at one pose, and that corner (3,)
        in the body frame: only leaves whose sphere reaches below the lowest leaf top."""
        s1 = self.top_centres @ nb + h
        r1 = self.top_radii
        tops = np.flatnonzero(s1 - r1 <= (s1 + r1).min())
        leaves = (tops[:, None] * LEAF_GROUP + self._group).reshape(-1)
        s2 = self.leaf_centres[leaves] @ nb + h
        r2 = self.leaf_radii[leaves]
        leaves = leaves[s2 - r2 <= (s2 + r2).min()]
        corners = self.corners[leaves].reshape(-1, 3)
        s = corners @ nb
        k = int(np.argmin(s))
        return h + float(s[k]), corners[k]


def small_terms(small: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """``FaceSet.terms`` of faces with corners (k,3,3) contracted with their weights
    ``small`` (...,3,k,3) -> (...,4): the terms built from the corners (only crossing faces')."""
    edge_j = corners[:, _NEXT] - corners
    edge_l = corners[:, _LAST] - corners
    lead = small.shape[:-3]
    out = np.empty(lead + (4,))
    out[..., :3] = (np.einsum("...kc,kcx->...x", small[..., 0, :, :], corners)
                    + np.einsum("...kc,kcx->...x", small[..., 1, :, :], edge_j) / 3.0
                    + np.einsum("...kc,kcx->...x", small[..., 2, :, :], edge_l) / 3.0)
    out[..., 3] = small[..., 0, :, :].sum(axis=(-2, -1))
    return out


def _spheres(groups: np.ndarray, slack: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounding spheres of point groups (K,p,3) m: centres (K,3) (box middles) and radii (K,)
    widened by ``slack`` (m)."""
    lo, hi = groups.min(axis=1), groups.max(axis=1)
    centres = 0.5 * (lo + hi)
    gap = groups - centres[:, None, :]
    return centres, np.sqrt((gap * gap).sum(axis=2).max(axis=1)) + slack
