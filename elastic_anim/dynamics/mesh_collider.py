"""``MeshCollider``: any static triangle mesh as a collider (stairs, ramps, walls, bowls, tables).

A closed component of the mesh is a solid; an open component is a one-sided surface whose
solid lies behind its faces (opposite their normals): a quad with its normal up is a floor.
Concave and multi-part meshes work; solids of different parts must not overlap (their
volumes would add). See ``mesh_sheets`` for the exact definition of each part's solid.

Per contact, ``MeshCollider.local(body, rotation, position, margin)`` returns a
``MeshClip`` (``mesh_clip``) with the plane clipper's interface plus the normal:
``clip_batch(R, X) -> (volume (B,), centroid (B,3), normal (B,3))`` and
``lowest_height(R, X)``. For the flight search, ``clearance(x, radius)`` is a lower bound on
the distance (m) from a sphere to the collider. Units: m, m^2, m^3.
"""

from __future__ import annotations

import numpy as np

from ..errors import MeshError, ParameterError
from .mesh_clip import MeshClip, face_lines
from .mesh_geometry import inside_count, point_triangle_distance
from .mesh_sheets import LARGE_FACE_FACTOR, Sheet, pick_axis

#: A face whose area is below this fraction of the mesh's squared size is degenerate.
DEGENERATE_AREA = 1e-14
#: An open part whose normals cancel to below this fraction of its area has no side.
MIN_SIDEDNESS = 1e-3
#: Open parts whose mean normals agree to this (cosine distance) share one sheet.
SAME_AXIS = 1e-12
#: ``local`` keeps the faces within at least this fraction of the body radius of the pose.
LOCAL_MARGIN_FRACTION = 0.25
#: Besides the closed sheet's own axis (tilted from z), axes tilted from x and from y
#: (rows: the tilt's two tangents, then the base): a wall is cheapest seen along x or y.
VIEW_FRAMES = (((0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)),
               ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)))


class MeshCollider:
    """A static mesh collider.

    Args:
        vertices: (k,3) world positions, m.
        faces: (f,3) vertex indices; closed parts wound outwards, open parts with their
            normals towards the free side.
    Raises:
        ParameterError: arrays of the wrong shape or non-finite numbers.
        MeshError: bad indices, degenerate faces, non-manifold edges, inconsistent winding,
            an inside-out closed part, or an open part with no dominant side.
    """

    def __init__(self, vertices, faces):
        self.vertices, self.faces = _validated(vertices, faces)
        self.corners = self.vertices[self.faces]  # (f,3,3)
        self.sheets = _sheets(self.vertices, self.faces)
        #: The closed sheet along several axes (``MeshClip`` picks one per contact).
        self.views = _closed_views(self.vertices, self.faces, self.sheets)
        self._index()

    def _index(self):
        """k-d tree of face centroids (3-D) and the list of large faces, for distances."""
        centre = self.corners.mean(axis=1)
        radius = np.sqrt(((self.corners - centre[:, None]) ** 2).sum(axis=2)).max(axis=1)
        large = radius > LARGE_FACE_FACTOR * max(float(np.median(radius)), 1e-300)
        self.large = np.flatnonzero(large)
        self.small = np.flatnonzero(~large)
        self.small_radius = float(radius[self.small].max()) if len(self.small) else 0.0
        from scipy.spatial import cKDTree  # here: a scene without a mesh collider never loads scipy

        self.tree = cKDTree(centre[self.small]) if len(self.small) else None
        self.lo, self.hi = self.corners.min(axis=1), self.corners.max(axis=1)

    def near_faces(self, x: np.ndarray, radius: float) -> np.ndarray:
        """Sorted indices of the faces whose bounding box meets the ball (x (3,) m, radius m)."""
        found = [self.large]
        if self.tree is not None:
            found.append(
                self.small[
                    np.asarray(
                        self.tree.query_ball_point(x, radius + self.small_radius), dtype=np.int64
                    )
                ]
            )
        cand = np.concatenate(found).astype(np.int64)
        gap = np.maximum(np.maximum(self.lo[cand] - x, x - self.hi[cand]), 0.0)
        return np.sort(cand[(gap * gap).sum(axis=1) <= radius * radius])

    def distance(self, x: np.ndarray) -> float:
        """Exact distance (m) from point x (3,) to the collider surface."""
        x = np.asarray(x, dtype=np.float64).reshape(3)
        if self.tree is not None:
            _, i = self.tree.query(x)
            first = self.small[[int(i)]]
        else:
            first = self.large[:1]
        c = self.corners[first]
        upper = float(point_triangle_distance(x[None], c[:, 0], c[:, 1], c[:, 2])[0, 0])
        faces = np.concatenate([first, self.near_faces(x, upper)])
        c = self.corners[faces]
        return float(point_triangle_distance(x[None], c[:, 0], c[:, 1], c[:, 2]).min())

    def contains(self, x: np.ndarray) -> bool:
        """Whether point x (3,) m is inside the collider's solid."""
        x = np.asarray(x, dtype=np.float64).reshape(3)
        count = 0
        for sheet in self.sheets:
            frame = sheet.frames[0]
            u = np.array([x @ frame.e1, x @ frame.e2])
            faces = sheet.query(u, 0.0)
            count += int(inside_count(u[None], np.array([x @ frame.d]), *_lines(frame, faces))[0])
        return count > 0

    def clearance(self, x: np.ndarray, body_radius: float) -> float:
        """Lower bound (m) on the gap between the ball (x (3,) m, body_radius m) and the
        collider; negative when the ball may touch or is inside (then -distance - radius).

        Exact for the ball itself, so conservative for any body inside its bounding sphere:
        a flight search stepping by it (over a bound on the approach speed) never passes
        through a wall, however thin, at any speed.
        """
        dist = self.distance(x)
        return -dist - body_radius if self.contains(x) else dist - body_radius

    def local(self, body, rotation: np.ndarray, position: np.ndarray, margin: float) -> MeshClip:
        """A clipper of ``body`` (a ``ClippingMesh``: ``local_vertices`` (n,3) about its centre
        of mass, ``faces`` (m,3), ``bounding_radius``) restricted to the faces near the pose
        (rotation (3,3), position (3,) m) within ``margin`` m (at least
        ``LOCAL_MARGIN_FRACTION`` of the body radius); rebuilt when a pose leaves it."""
        del rotation  # the local face set is a ball
        margin = max(float(margin), LOCAL_MARGIN_FRACTION * float(body.bounding_radius))
        return MeshClip(self, body, np.asarray(position, dtype=np.float64), margin)

    def __repr__(self) -> str:
        counts = f"{len(self.vertices)} vertices, {len(self.faces)} faces"
        counts += f", {len(self.sheets)} sheets"
        return f"MeshCollider({counts})"


def _lines(frame, faces: np.ndarray):
    """Edge lines, height planes and signs of ``faces`` of ``frame`` (see ``mesh_geometry``)."""
    return face_lines(frame.uv[faces], frame.h[faces], frame.sign[faces])


def _validated(vertices, faces):
    """Checked float (k,3) vertices and int (f,3) faces (see ``MeshCollider`` for the errors)."""
    try:
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
    except (TypeError, ValueError) as err:
        raise ParameterError(
            "collider.mesh", f"vertices and faces must be numeric arrays ({err})"
        ) from None
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
        raise ParameterError("collider.vertices", f"must be (k,3) with k >= 3, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ParameterError("collider.faces", f"must be (f,3) triangles, got shape {f.shape}")
    if not np.isfinite(v).all():
        raise MeshError(
            "non_finite",
            "collider mesh has non-finite vertex coordinates",
            int((~np.isfinite(v)).any(axis=1).sum()),
        )
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.equal(np.mod(f, 1), 0)):
            raise ParameterError("collider.faces", "must be integer vertex indices")
    f = f.astype(np.int64)
    bad = np.flatnonzero(((f < 0) | (f >= len(v))).any(axis=1))
    if len(bad):
        raise MeshError(
            "bad_indices",
            f"collider faces {bad[:5].tolist()} index missing vertices (there are {len(v)})",
            len(bad),
            faces=bad,
        )
    c = v[f]
    area = 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)
    size = float(np.ptp(v, axis=0).max())
    bad = np.flatnonzero(area <= DEGENERATE_AREA * size * size)
    if len(bad):
        raise MeshError(
            "degenerate_faces",
            f"collider has {len(bad)} zero-area faces (e.g. {bad[:5].tolist()}); "
            "remove them (merge by distance, dissolve degenerate)",
            len(bad),
            faces=bad,
        )
    return v, f


def _edges(f: np.ndarray):
    """Undirected edge ids (3f,), their (e,2) vertex pairs and use counts (e,), for checks."""
    directed = np.stack([f, np.roll(f, -1, axis=1)], axis=2).reshape(-1, 2)
    key = np.sort(directed, axis=1)
    pairs, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    forward = directed[:, 0] < directed[:, 1]
    balance = np.bincount(inverse, weights=np.where(forward, 1.0, -1.0), minlength=len(pairs))
    bad = np.flatnonzero(counts > 2)
    if len(bad):
        raise MeshError(
            "non_manifold",
            f"collider has {len(bad)} edges shared by more than two faces; "
            "split the mesh into separate parts",
            len(bad),
            edges=pairs[bad],
        )
    bad = np.flatnonzero((counts == 2) & (balance != 0))
    if len(bad):
        raise MeshError(
            "inconsistent_winding",
            f"collider has {len(bad)} edges whose two faces are wound "
            "the same way; recalculate normals",
            len(bad),
            edges=pairs[bad],
        )
    return inverse, pairs, counts


def _sheets(v: np.ndarray, f: np.ndarray) -> list:
    """The sheets (``mesh_sheets.Sheet``) of a validated mesh: closed parts, then open ones."""
    from scipy.sparse import coo_matrix  # here: a scene without a mesh collider never loads scipy
    from scipy.sparse.csgraph import connected_components

    inverse, pairs, counts = _edges(f)
    n_faces = len(f)
    face_of_edge = np.repeat(np.arange(n_faces), 3)
    graph = coo_matrix(
        (np.ones(len(inverse)), (face_of_edge, inverse)), shape=(n_faces, len(pairs))
    ).tocsr()
    _, label = connected_components(graph @ graph.T, directed=False)
    open_face = (
        np.bincount(face_of_edge, weights=(counts[inverse] == 1).astype(float), minlength=n_faces)
        > 0
    )
    c = v[f]
    area = 0.5 * np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    closed, axes, groups = [], [], []
    for part in range(int(label.max()) + 1):
        members = np.flatnonzero(label == part)
        if not open_face[members].any():
            volume = (
                float(
                    np.einsum(
                        "ij,ij->i", c[members, 0], np.cross(c[members, 1], c[members, 2])
                    ).sum()
                )
                / 6.0
            )
            if volume <= 0.0:
                raise MeshError(
                    "inconsistent_winding",
                    f"closed collider part {part} is wound inwards "
                    "(negative volume); flip its normals",
                    len(members),
                    faces=members,
                )
            closed.append(members)
            continue
        total = area[members].sum(axis=0)
        length = float(np.linalg.norm(total))
        if length <= MIN_SIDEDNESS * float(np.linalg.norm(area[members], axis=1).sum()):
            raise MeshError(
                "open",
                f"open collider part {part} has no side (its normals cancel): close it "
                "into a solid or keep only the faces looking at the free side",
                len(members),
                faces=members,
            )
        d = total / length
        for i, axis in enumerate(axes):
            if 1.0 - float(axis @ d) < SAME_AXIS:
                groups[i].append(members)
                break
        else:
            axes.append(d)
            groups.append([members])
    sheets = []
    if closed:
        members = np.concatenate(closed)
        normals = area[members] / np.linalg.norm(area[members], axis=1)[:, None]
        sheets.append(Sheet(v, f, members, pick_axis(normals), closed=True))
    sheets += [Sheet(v, f, np.concatenate(g), d, closed=False) for d, g in zip(axes, groups)]
    return sheets


def _closed_views(v: np.ndarray, f: np.ndarray, sheets: list) -> list:
    """The closed sheet (if any) seen along axes near z, x and y (``VIEW_FRAMES``): any axis
    gives the same solid, and a clip looks along the one that pairs the fewest faces."""
    if not sheets or not sheets[0].closed:
        return []
    first = sheets[0]
    return [first] + [Sheet(v, f, first.faces, pick_axis(first.unit_normal, frame), closed=True)
                      for frame in VIEW_FRAMES]
