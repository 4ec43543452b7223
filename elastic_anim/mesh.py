"""Closed triangle meshes as rigid solids: edges, validation and mass properties.

``ElasticBody`` is what every other part of the engine takes: a validated, consistently and
outward wound closed mesh with its volume, centre of mass and inertia. ``validate_mesh`` is
the one mesh check of the engine (the BEM calls it too, stricter: ``orient="reject"``,
``allow_loose=False``); ``mass_properties`` the one volume integral; ``edges_of`` /
``edge_index`` the one undirected-edge table; ``FollowerBody`` the user's vertices riding on a
closed physics proxy of a mesh that is not a closed solid itself.
"""

from __future__ import annotations

import collections
import hashlib

import numpy as np

from .errors import MeshError, ParameterError

#: fewest vertices and faces of a closed solid (a tetrahedron)
MIN_ELEMENTS = 4
#: a face is degenerate when |cross product| (twice its area) <= this * extent^2
DEGENERATE_AREA = 1e-12
#: a mesh encloses no volume when |volume| <= this * extent^3
ZERO_VOLUME = 1e-9
#: edges listed in an error message before "and k more"
REPORTED_EDGES = 3
#: ``validate_mesh(orient=...)``: flip an inward-wound mesh, or raise on it
ORIENTS = ("fix", "reject")
#: MeshError problems that a closed physics proxy of the mesh gets round
PROXY_PROBLEMS = ("open", "non_manifold", "inconsistent_winding", "degenerate_faces")


def face_edges(faces: np.ndarray) -> np.ndarray:
    """Directed edges (3F, 2) of (F, 3) triangles: all edges 01, then all 12, then all 20
    (row k F + i is edge k of face i)."""
    f = np.asarray(faces)
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def edge_keys(edges: np.ndarray, n: int) -> np.ndarray:
    """Integer keys (k,) ``min * n + max`` of (k, 2) vertex pairs, ``n`` > every index:
    the same key for both directions of an edge."""
    return np.minimum(edges[:, 0], edges[:, 1]) * n + np.maximum(edges[:, 0], edges[:, 1])


def edges_of(faces: np.ndarray, n: int | None = None) -> np.ndarray:
    """Unique undirected edges (E, 2) of (F, 3) triangles, a < b, sorted by (a, b).

    ``n``: vertex count (default: largest index + 1)."""
    n = int(np.max(faces)) + 1 if n is None else int(n)
    key = np.unique(edge_keys(face_edges(faces), n))
    return np.stack([key // n, key % n], axis=1)


def edge_index(faces: np.ndarray, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`edges_of` (E, 2) and, per face, the ids (F, 3) of its edges 01, 12, 20."""
    n = int(np.max(faces)) + 1 if n is None else int(n)
    key, inverse = np.unique(edge_keys(face_edges(faces), n), return_inverse=True)
    return np.stack([key // n, key % n], axis=1), inverse.reshape(3, len(faces)).T


def edge_problems(faces: np.ndarray, n: int) -> dict[str, np.ndarray]:
    """The edges that keep (F, 3) triangles over ``n`` vertices from being a closed,
    consistently wound 2-manifold, as sorted vertex pairs (k, 2) in key order:
    ``boundary`` (one face), ``non_manifold`` (more than two faces) and ``flipped`` (two faces
    running it the same way: opposite winding)."""
    directed = face_edges(faces)
    undirected = np.sort(directed, axis=1)
    _, first, counts = np.unique(edge_keys(directed, n), return_index=True, return_counts=True)
    _, d_first, d_counts = np.unique(directed[:, 0] * n + directed[:, 1], return_index=True,
                                     return_counts=True)
    return {"boundary": undirected[first[counts == 1]],
            "non_manifold": undirected[first[counts > 2]],
            "flipped": undirected[d_first[d_counts > 1]]}


def _edge_report(edges: np.ndarray, limit: int = REPORTED_EDGES) -> str:
    """The first ``limit`` of (k, 2) vertex pairs as "(a,b), ... and k more"."""
    shown = ", ".join(f"({a},{b})" for a, b in edges[:limit])
    more = f" and {len(edges) - limit} more" if len(edges) > limit else ""
    return shown + more


def _arrays(vertices, faces, allow_loose: bool) -> tuple[np.ndarray, np.ndarray]:
    """Shapes, integer and in-range indices, finite coordinates (see :func:`validate_mesh`)."""
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64))
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ParameterError("vertices", f"expected an (n, 3) array, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ParameterError("faces", f"expected an (F, 3) integer array, got shape {f.shape}")
    if len(v) < MIN_ELEMENTS or len(f) < MIN_ELEMENTS:
        raise MeshError("empty", f"mesh needs at least {MIN_ELEMENTS} vertices and "
                        f"{MIN_ELEMENTS} triangles, got {len(v)} and {len(f)}")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise MeshError("bad_indices", "face indices must be integers")
    f = np.ascontiguousarray(f.astype(np.int64))
    bad_v = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if len(bad_v):
        raise MeshError("non_finite", f"{len(bad_v)} vertices have NaN or infinite coordinates "
                        f"(first: vertex {bad_v[0]})", count=len(bad_v))
    n = len(v)
    if f.min() < 0 or f.max() >= n:
        bad = np.flatnonzero((f < 0).any(axis=1) | (f >= n).any(axis=1))
        raise MeshError("bad_indices", f"{len(bad)} faces index vertices outside 0..{n - 1} "
                        f"(first: face {bad[0]})", count=len(bad), faces=bad)
    if not allow_loose:
        unused = np.setdiff1d(np.arange(n), f.ravel())
        if len(unused):
            raise MeshError("non_manifold", f"{len(unused)} vertices are not used by any face "
                            "(delete loose vertices)", count=len(unused))
    return v, f


def check_arrays(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """The checks of :func:`validate_mesh` that any mesh must pass, closed or not: shapes,
    at least ``MIN_ELEMENTS`` vertices and triangles, integer in-range indices, finite
    coordinates. Returns float64 (n, 3) and int64 (F, 3) arrays; raises like it."""
    return _arrays(vertices, faces, allow_loose=True)


def _check_edges(f: np.ndarray, n: int) -> None:
    """Raise MeshError on the first of: boundary, non-manifold, flipped edges."""
    found = edge_problems(f, n)
    boundary, nonmanifold, flipped = found["boundary"], found["non_manifold"], found["flipped"]
    if len(boundary):
        raise MeshError("open", f"mesh is open: {len(boundary)} boundary edges, e.g. "
                        f"{_edge_report(boundary)}; fill the holes so the mesh is closed",
                        count=len(boundary), edges=boundary)
    if len(nonmanifold):
        raise MeshError("non_manifold", f"mesh is non-manifold: {len(nonmanifold)} edges shared by "
                        f"more than two faces, e.g. {_edge_report(nonmanifold)}",
                        count=len(nonmanifold), edges=nonmanifold)
    if len(flipped):
        raise MeshError("inconsistent_winding", f"{len(flipped)} edges join faces of opposite "
                        f"winding, e.g. {_edge_report(flipped)}; recalculate normals",
                        count=len(flipped), edges=flipped)


def validate_mesh(vertices, faces, orient: str = "fix",
                  allow_loose: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Check that (vertices, faces) bound a solid; return C-contiguous float64 (n, 3) [m] and
    int64 (F, 3) arrays, the faces wound so that their normals point outwards.

    Args:
        vertices: (n, 3) coordinates [m]; faces: (F, 3) vertex indices.
        orient: ``"fix"`` flips an inward-wound (clockwise seen from outside) mesh silently
            (``ElasticBody``: a user's mesh); ``"reject"`` raises MeshError
            ``"inconsistent_winding"`` on it (the BEM: its callers pass outward surfaces).
        allow_loose: accept vertices used by no face (a render mesh may have them); the BEM
            passes False, since every node there carries unknowns.

    Raises ``ParameterError`` on arrays of the wrong shape and ``MeshError`` naming the
    problem and where it is.
    """
    if orient not in ORIENTS:
        raise ValueError(f"orient must be one of {ORIENTS}, got {orient!r}")
    v, f = _arrays(vertices, faces, allow_loose)
    size = float(np.ptp(v, axis=0).max())
    if size <= 0.0:
        raise MeshError("zero_volume", "all vertices coincide: the mesh has no extent")
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    degenerate = np.flatnonzero(repeated | (area2 <= DEGENERATE_AREA * size * size))
    if len(degenerate):
        raise MeshError("degenerate_faces", f"{len(degenerate)} faces have zero area "
                        f"(first: face {degenerate[0]}); merge by distance or dissolve degenerate",
                        count=len(degenerate), faces=degenerate)
    _check_edges(f, len(v))
    signed = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    if abs(signed) <= ZERO_VOLUME * size ** 3:
        raise MeshError("zero_volume", f"mesh encloses no volume ({signed:.3g} m^3)")
    if signed < 0:
        if orient == "reject":
            raise MeshError("inconsistent_winding",
                            "faces are wound clockwise (normals point inwards); flip the normals")
        f = f[:, [0, 2, 1]].copy()
    return v, f


def mass_properties(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Volume integrals of a closed, outward-wound mesh: the one implementation in the engine.

    Args:
        vertices: (n, 3) [m]; faces: (F, 3) outward triangles.

    Returns:
        (volume [m^3], centre of volume (3,) [m], central second moment
        ``integral of (x - c)(x - c)^T dV`` (3, 3) [m^5]), summed over signed tetrahedra
        (origin, a, b, c): exact for a closed polyhedron.
    """
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    # Shift to a point near the body so the sums stay well conditioned far from the origin.
    origin = vertices.mean(axis=0)
    a, b, c = a - origin, b - origin, c - origin
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    volume = det.sum() / 6.0
    s = a + b + c
    centre = (det[:, None] * s).sum(axis=0) / 24.0 / volume
    # Integral of x x^T over tetrahedron (0,a,b,c) = det/120 (s s^T + a a^T + b b^T + c c^T)
    cov = np.einsum("i,ij,ik->jk", det, s, s) + np.einsum("i,ij,ik->jk", det, a, a) \
        + np.einsum("i,ij,ik->jk", det, b, b) + np.einsum("i,ij,ik->jk", det, c, c)
    cov = cov / 120.0 - volume * np.outer(centre, centre)
    return float(volume), centre + origin, cov


#: The checked solids of the last few meshes, by content (``_solid``): a rebake or a refit
#: builds the body of the same mesh again (the check and the mass properties: ~20 ms at
#: 10242 vertices, the hash ~1 ms).
_SOLIDS: collections.OrderedDict = collections.OrderedDict()
SOLID_CACHE_SIZE = 8


def _solid(vertices, faces):
    """``validate_mesh`` and ``mass_properties`` of a mesh: (vertices (n,3), faces (F,3),
    volume m^3, centre of mass (3,) m, second moment (3,3)), new arrays on every call;
    kept by content for float64 / integer arrays (anything else is checked every time)."""
    key = None
    if (isinstance(vertices, np.ndarray) and isinstance(faces, np.ndarray)
            and vertices.dtype == np.float64 and faces.dtype.kind in "iu"):
        digest = hashlib.blake2b(np.ascontiguousarray(vertices).tobytes(), digest_size=16)
        digest.update(np.ascontiguousarray(faces).tobytes())
        key = (vertices.shape, faces.shape, faces.dtype.str, digest.digest())
    hit = _SOLIDS.get(key) if key is not None else None
    if hit is None:
        v, f = validate_mesh(vertices, faces)
        hit = (v, f, *mass_properties(v, f))
        if key is not None:
            _SOLIDS[key] = tuple(x.copy() if isinstance(x, np.ndarray) else x for x in hit)
            while len(_SOLIDS) > SOLID_CACHE_SIZE:
                _SOLIDS.popitem(last=False)
        return hit
    _SOLIDS.move_to_end(key)
    return tuple(x.copy() if isinstance(x, np.ndarray) else x for x in hit)


class ElasticBody:
    """A closed mesh as a rigid body of uniform density.

    Args:
        vertices: (n, 3) metres, in the frame the simulation starts in.
        faces: (m, 3) vertex indices (triangles).
        mass: kg, or ``density`` in kg/m^3 (exactly one of the two).

    Attributes:
        vertices (n,3), faces (m,3) outward wound, volume m^3, mass kg,
        center_of_mass (3,) m, inertia (3,3) kg m^2 about the centre of mass,
        local_vertices (n,3) vertices relative to the centre of mass,
        bounding_radius m (largest distance of a vertex from the centre of mass).
    """

    def __init__(self, vertices, faces, mass: float | None = None, density: float | None = None):
        self.vertices, self.faces, self.volume, self.center_of_mass, second_moment = _solid(vertices, faces)
        if (mass is None) == (density is None):
            raise ParameterError("mass", "give exactly one of mass (kg) or density (kg/m^3)")
        if mass is not None:
            if not np.isfinite(mass) or mass <= 0:
                raise ParameterError("mass", f"must be a positive number of kg, got {mass}")
            self.mass = float(mass)
        else:
            if not np.isfinite(density) or density <= 0:
                raise ParameterError("density", f"must be a positive kg/m^3, got {density}")
            self.mass = float(density) * self.volume
        self.density = self.mass / self.volume
        self.inertia = self.density * (np.trace(second_moment) * np.eye(3) - second_moment)
        self.local_vertices = self.vertices - self.center_of_mass
        self.bounding_radius = float(np.linalg.norm(self.local_vertices, axis=1).max())


class FollowerBody:
    """The user's own vertices riding on a physics body (a closed proxy of an open mesh).

    What the squash displaces: the ``Squash`` takes it in place of the ``ElasticBody``, with
    the proxy's BEM surface given explicitly (it has no ``faces``: the render mesh is not a
    surface the BEM may solve on).

    Args:
        body: the ``ElasticBody`` of the proxy (the dynamics' body).
        vertices: (n, 3) render vertices [m], in the frame of ``body.vertices``.

    Attributes:
        body, vertices (n, 3), mass kg, center_of_mass (3,) m (the proxy's),
        local_vertices (n, 3) relative to it, bounding_radius m (of the render vertices).
    """

    def __init__(self, body: ElasticBody, vertices):
        v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64))
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise ParameterError("vertices", f"expected an (n, 3) array, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ParameterError("vertices", "contains NaN or infinite coordinates")
        self.body = body
        self.vertices = v
        self.mass = body.mass
        self.center_of_mass = body.center_of_mass
        self.local_vertices = v - body.center_of_mass
        self.bounding_radius = float(np.linalg.norm(self.local_vertices, axis=1).max())


#: The golden ratio: the icosahedron's vertices are the cyclic permutations of (+-1, +-PHI, 0).
PHI = (1.0 + 5.0 ** 0.5) / 2.0
_ICOSAHEDRON_VERTICES = np.array([
    [-1, PHI, 0], [1, PHI, 0], [-1, -PHI, 0], [1, -PHI, 0], [0, -1, PHI], [0, 1, PHI],
    [0, -1, -PHI], [0, 1, -PHI], [PHI, 0, -1], [PHI, 0, 1], [-PHI, 0, -1], [-PHI, 0, 1]],
    dtype=np.float64) / np.sqrt(1.0 + PHI * PHI)
_ICOSAHEDRON_FACES = np.array([
    [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
    [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
    [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)


def _onto_sphere(v: np.ndarray, radius: float) -> np.ndarray:
    """Vertices (n,3) moved along their directions to the sphere of ``radius`` (m)."""
    length = np.sqrt(np.dot(v ** 2, [1.0, 1.0, 1.0]))
    return v + (v / length[:, None]) * (radius - length)[:, None]


def icosphere(radius: float = 1.0, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Icosphere vertices (n,3) and faces (m,3): 2 -> 162, 3 -> 642, 4 -> 2562, 5 -> 10242 vertices.

    Each level splits every triangle into four at its edge midpoints and pushes the vertices
    onto the sphere. Vertex and face order equal trimesh's ``creation.icosphere`` bit for bit
    (midpoints numbered by (higher, lower) end index), so results do not depend on which made
    the mesh; built here because importing trimesh costs a CLI run about half a second.
    """
    v, f = _ICOSAHEDRON_VERTICES, _ICOSAHEDRON_FACES
    for _ in range(int(subdivisions)):
        e = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        _, first, inverse = np.unique(e[:, 1] * len(v) + e[:, 0], return_index=True, return_inverse=True)
        mid = inverse.reshape(-1, 3) + len(v)
        f = np.column_stack([f[:, 0], mid[:, 0], mid[:, 2], mid[:, 0], f[:, 1], mid[:, 1],
                             mid[:, 2], mid[:, 1], f[:, 2], mid[:, 0], mid[:, 1], mid[:, 2]]).reshape(-1, 3)
        v = _onto_sphere(np.vstack([v, v[e[first]].mean(axis=1)]), float(radius))
    if int(subdivisions) <= 0:
        v = _onto_sphere(v, float(radius))
    return v.copy(), f.copy()
