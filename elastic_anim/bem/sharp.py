"""Traction nodes of a faceted surface: tractions that may jump across sharp edges and corners.

The displacement is continuous and linear on every triangle (one unknown vector per vertex).
The traction is linear on every triangle too, but a vertex on a sharp edge or corner carries
one traction *copy* per group of its faces: the faces around a vertex are grouped by walking
across its edges that are not sharp (the angle between the two face normals at most
:data:`SHARP_ANGLE`). A smooth vertex has one copy; a vertex on a cube's edge two, at a corner
three. Each copy's equation is collocated off the vertex, inside the group's face with the
largest angle at the vertex, at the barycentric point (1 - 2s/3, s/3, s/3) (s =
:data:`COLLOCATION_SHIFT`, weight 1 - 2s/3 on the vertex): the surface is smooth there, and
the copies' equations differ. Copy ``j`` of every vertex ``j`` is the vertex itself; further
copies are numbered from n on, so a surface without sharp edges has exactly the nodal
layout (m = n, every point a vertex).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .geometry import face_normals_areas
from .rigid import RigidBody, balancing_load, corner_first_moments, particular_solutions

#: an edge is sharp when its two face normals differ by more than this angle [rad]
#: (an icosphere of 42 nodes bends by ~24 degrees per edge and stays smooth; a box is split)
SHARP_ANGLE = np.radians(30.0)
#: how far the collocation point of a split copy moves from its vertex towards the centroid
#: of its face (0: at the vertex, 1: at the centroid); not 0.5, whose point (2/3, 1/6, 1/6)
#: is a point of the 3-point far rule (the kernel would be evaluated at r = 0)
COLLOCATION_SHIFT = 0.6


def offnode_bary(corner: int) -> np.ndarray:
    """(3,) barycentric coordinates of the collocation point of a copy at face corner ``corner``."""
    b = np.full(3, COLLOCATION_SHIFT / 3.0)
    b[corner] = 1.0 - 2.0 * COLLOCATION_SHIFT / 3.0
    return b


@dataclass(frozen=True)
class TractionLayout:
    """The traction copies of a surface of n vertices and F faces.

    Attributes:
        n: number of vertices; m: number of copies (m >= n).
        vertex: (m,) int64 vertex of each copy (vertex[j] = j for j < n).
        corner_copy: (F, 3) int64 copy carrying the traction at each face corner.
        points: (m, 3) collocation point of each copy [m].
        face: (m,) int64 face holding the collocation point, -1 for a point at its vertex.
        corner: (m,) int64 corner of ``face`` that is the copy's vertex (-1 at a vertex).
        area: (m,) ∫ N_c dS [m^2] over the copy's faces.
        normal: (m, 3) area-weighted unit normal of the copy's faces.
        moment: (m, 3) ∫ N_c x dS [m^3] over the copy's faces.
    """

    n: int
    m: int
    vertex: np.ndarray
    corner_copy: np.ndarray
    points: np.ndarray
    face: np.ndarray
    corner: np.ndarray
    area: np.ndarray
    normal: np.ndarray
    moment: np.ndarray

    @property
    def split(self) -> bool:
        """True when some vertex has more than one copy."""
        return self.m > self.n

    def expansion(self) -> sp.csr_matrix:
        """P (3m, 3n): every copy takes its vertex's value (t_copies = P t_vertices)."""
        rows = np.arange(3 * self.m)
        cols = (3 * self.vertex[:, None] + np.arange(3)).ravel()
        return sp.csr_matrix((np.ones(3 * self.m), (rows, cols)), shape=(3 * self.m, 3 * self.n))

    def gather(self, t_copies: np.ndarray) -> np.ndarray:
        """Per-vertex tractions (n, 3): area-weighted mean of the copies (m, 3) of each vertex
        (the nodal traction of the same resultant)."""
        acc = np.zeros((self.n, 3))
        np.add.at(acc, self.vertex, t_copies * self.area[:, None])
        return acc / np.bincount(self.vertex, weights=self.area, minlength=self.n)[:, None]

    def load_operator(self, body: RigidBody) -> np.ndarray:
        """(6, 3m) copy tractions [Pa] -> (b0, beta) of the balancing body force."""
        if not self.split:
            return body.load_operator()
        first = self.moment - self.area[:, None] * body.centre[None, :]
        return balancing_load(self.area, first, body.volume, body.inertia)

    def particular_tractions(self, body: RigidBody, nu: float) -> np.ndarray:
        """(3m, 6) copy tractions [Pa] of the particular solutions (see :mod:`.rigid`)."""
        if not self.split:
            return body.particular_fields(nu)[1]
        return particular_solutions(body.x[self.vertex], self.normal, nu)[1]


def _corner_groups(f: np.ndarray, normals: np.ndarray, sharp_angle: float) -> np.ndarray:
    """(3F,) component label of each face corner: corners of one vertex joined across its
    edges that are not sharp."""
    nf = len(f)
    tail, head = f.ravel(), f[:, [1, 2, 0]].ravel()          # half-edge 3e+a: f[e,a] -> f[e,a+1]
    key = np.minimum(tail, head) * (int(f.max()) + 1) + np.maximum(tail, head)
    order = np.argsort(key, kind="stable")
    first, second = order[0::2], order[1::2]                 # closed manifold: pairs of twins
    e1, e2 = first // 3, second // 3
    smooth = np.einsum("ij,ij->i", normals[e1], normals[e2]) >= np.cos(sharp_angle)
    first, second = first[smooth], second[smooth]
    nxt = lambda h: 3 * (h // 3) + (h % 3 + 1) % 3           # noqa: E731 (corner of the head)
    # the tail of one half-edge is the head of its twin
    a = np.concatenate([first, nxt(first)])
    b = np.concatenate([nxt(second), second])
    graph = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(3 * nf, 3 * nf))
    return connected_components(graph, directed=False)[1]


def _corner_angles(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(F, 3) interior angle of every face corner [rad]."""
    p = v[f]
    out = np.empty((len(f), 3))
    for a in range(3):
        d1 = p[:, (a + 1) % 3] - p[:, a]
        d2 = p[:, (a + 2) % 3] - p[:, a]
        cos = np.einsum("ij,ij->i", d1, d2) / (np.linalg.norm(d1, axis=1) * np.linalg.norm(d2, axis=1))
        out[:, a] = np.arccos(np.clip(cos, -1.0, 1.0))
    return out


def traction_layout(v: np.ndarray, f: np.ndarray, sharp_angle: float = SHARP_ANGLE) -> TractionLayout:
    """The traction copies of a closed surface (v (n, 3) [m], f (F, 3) outward, validated).

    ``sharp_angle`` [rad] >= pi keeps every vertex whole (the nodal layout).
    """
    n, nf = len(v), len(f)
    normals, areas = face_normals_areas(v, f)
    label = _corner_groups(f, normals, sharp_angle)
    vert = f.ravel()
    ncomp = int(label.max()) + 1
    comp_vertex = np.zeros(ncomp, dtype=np.int64)
    comp_vertex[label] = vert
    comp_first = np.full(ncomp, 3 * nf, dtype=np.int64)
    np.minimum.at(comp_first, label, np.arange(3 * nf))
    order = np.lexsort((comp_first, comp_vertex))             # components by vertex, then corner
    sv = comp_vertex[order]
    lead = np.ones(ncomp, dtype=bool)
    lead[1:] = sv[1:] != sv[:-1]
    copy_of_comp = np.empty(ncomp, dtype=np.int64)
    copy_of_comp[order[lead]] = sv[lead]
    copy_of_comp[order[~lead]] = n + np.arange(int((~lead).sum()))
    m = n + int((~lead).sum())
    corner_copy = copy_of_comp[label].reshape(nf, 3)
    cc = corner_copy.ravel()
    vertex = np.empty(m, dtype=np.int64)
    vertex[cc] = vert
    area = np.bincount(cc, weights=np.repeat(areas / 3.0, 3), minlength=m)
    nsum = np.stack([np.bincount(cc, weights=np.repeat(areas * normals[:, k], 3), minlength=m)
                     for k in range(3)], axis=1)
    normal = nsum / np.linalg.norm(nsum, axis=1, keepdims=True)
    g = corner_first_moments(v, f, areas).reshape(3 * nf, 3)
    moment = np.stack([np.bincount(cc, weights=g[:, k], minlength=m) for k in range(3)], axis=1)
    points = v[vertex].copy()
    face = np.full(m, -1, dtype=np.int64)
    corner = np.full(m, -1, dtype=np.int64)
    split_vertex = np.bincount(vertex, minlength=n) > 1
    offnode = np.flatnonzero(split_vertex[vert])               # corners of split vertices
    if len(offnode):
        angle = _corner_angles(v, f).ravel()[offnode]
        pick = offnode[np.lexsort((-angle, cc[offnode]))]
        keep = np.ones(len(pick), dtype=bool)
        keep[1:] = cc[pick][1:] != cc[pick][:-1]               # the widest corner of each copy
        pick = pick[keep]
        copies, e, a = cc[pick], pick // 3, pick % 3
        face[copies], corner[copies] = e, a
        for c in range(3):
            sel = a == c
            points[copies[sel]] = offnode_bary(c) @ v[f[e[sel]]]
    return TractionLayout(n, m, vertex, corner_copy, points, face, corner, area, normal, moment)
