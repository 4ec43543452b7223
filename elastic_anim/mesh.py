"""Closed triangle meshes as rigid solids: validation and mass properties.

``ElasticBody`` is what every other part of the engine takes: a validated, consistently and
outward wound closed mesh with its volume, centre of mass and inertia.
"""

from __future__ import annotations

import numpy as np

from .errors import MeshError, ParameterError


def _edge_report(edges: np.ndarray, limit: int = 3) -> str:
    shown = ", ".join(f"({a},{b})" for a, b in edges[:limit])
    more = f" and {len(edges) - limit} more" if len(edges) > limit else ""
    return shown + more


def validate_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """Check that (vertices, faces) bound a solid; return float64 (n,3) and int64 (m,3) arrays.

    Faces come back wound so that normals point outwards (an inverted mesh is flipped
    silently). Raises ``MeshError`` naming the problem and where it is.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise MeshError("empty", f"mesh needs at least 4 vertices of 3 coordinates, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
        raise MeshError("empty", f"mesh needs at least 4 triangles (m,3), got shape {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise MeshError("bad_indices", "face indices must be integers")
    f = f.astype(np.int64)
    bad_v = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if len(bad_v):
        raise MeshError("non_finite", f"{len(bad_v)} vertices have NaN or infinite coordinates "
                        f"(first: vertex {bad_v[0]})", count=len(bad_v))
    n = len(v)
    if f.min() < 0 or f.max() >= n:
        bad = np.flatnonzero((f < 0).any(axis=1) | (f >= n).any(axis=1))
        raise MeshError("bad_indices", f"{len(bad)} faces index vertices outside 0..{n - 1} "
                        f"(first: face {bad[0]})", count=len(bad), faces=bad)

    size = float(np.ptp(v, axis=0).max())
    if size <= 0.0:
        raise MeshError("zero_volume", "all vertices coincide: the mesh has no extent")
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    degenerate = np.flatnonzero(repeated | (area2 <= 1e-12 * size * size))
    if len(degenerate):
        raise MeshError("degenerate_faces", f"{len(degenerate)} faces have zero area "
                        f"(first: face {degenerate[0]}); merge by distance or dissolve degenerate",
                        count=len(degenerate), faces=degenerate)

    directed = np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2)
    undirected = np.sort(directed, axis=1)
    ukey = undirected[:, 0] * n + undirected[:, 1]
    uniq, first, counts = np.unique(ukey, return_index=True, return_counts=True)
    boundary = undirected[first[counts == 1]]
    if len(boundary):
        raise MeshError("open", f"mesh is open: {len(boundary)} boundary edges, e.g. "
                        f"{_edge_report(boundary)}; fill the holes so the mesh is closed",
                        count=len(boundary), edges=boundary)
    nonmanifold = undirected[first[counts > 2]]
    if len(nonmanifold):
        raise MeshError("non_manifold", f"mesh is non-manifold: {len(nonmanifold)} edges shared by "
                        f"more than two faces, e.g. {_edge_report(nonmanifold)}",
                        count=len(nonmanifold), edges=nonmanifold)
    dkey = directed[:, 0] * n + directed[:, 1]
    d_uniq, d_first, d_counts = np.unique(dkey, return_index=True, return_counts=True)
    flipped = np.sort(directed[d_first[d_counts > 1]], axis=1)
    if len(flipped):
        raise MeshError("inconsistent_winding", f"{len(flipped)} edges join faces of opposite "
                        f"winding, e.g. {_edge_report(flipped)}; recalculate normals",
                        count=len(flipped), edges=flipped)

    signed = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    if abs(signed) <= 1e-9 * size ** 3:
        raise MeshError("zero_volume", f"mesh encloses no volume ({signed:.3g} m^3)")
    if signed < 0:
        f = f[:, [0, 2, 1]].copy()
    return v, f


def mass_properties(vertices: np.ndarray, faces: np.ndarray):
    """Volume (m^3), centre of volume (3,) and second moment about it (3,3) m^5 of a closed mesh."""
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
        self.vertices, self.faces = validate_mesh(vertices, faces)
        self.volume, self.center_of_mass, second_moment = mass_properties(self.vertices, self.faces)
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


def icosphere(radius: float = 1.0, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Icosphere vertices (n,3) and faces (m,3): 2 -> 162, 3 -> 642, 4 -> 2562, 5 -> 10242 vertices."""
    import trimesh  # local import: only this helper and file loading need trimesh

    m = trimesh.creation.icosphere(subdivisions=int(subdivisions), radius=float(radius))
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
