"""A closed physics proxy for a mesh that is not a closed solid (open, holed, loose parts).

The proxy is what the dynamics clip and the BEM solves on; the user's own vertices (the render
mesh) follow it: rigidly in flight, and through ``bem.interpolation_matrix`` in the squash.
This module holds the numpy side of it, whoever built the surface (Blender's voxel remesher,
or a closed mesh given in SCENE.json):

* ``cap_holes``: every hole closed by a fan (so a voxel remesher sees an inside);
* ``parts`` / ``struts``: loose parts of a proxy and closed prisms joining them, so that the
  loose parts become one connected body (the BEM's free-body solve needs one connected
  surface: each extra part would add six unconstrained rigid modes);
* ``outside_distance`` / ``hull_excess`` / ``enclose``: how far render vertices lie outside the
  proxy or its convex hull, and the proxy grown along its normals until its hull holds them
  all (a render vertex below the floor then means the proxy touches it, so the squash, which
  lifts every render vertex onto the floor, runs);
* ``check_fit``: a proxy given by hand lies on its mesh (same units, same placement).

All coordinates in metres, one frame for proxy and render vertices.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import ConvexHull, QhullError, cKDTree

from .bem import interpolation_matrix
from .errors import MeshError
from .mesh import edge_keys, edges_of, face_edges

#: sides of the prism that joins two loose parts
STRUT_SIDES = 8
#: a strut reaches this many radii into each part it joins, so the two overlap in the union
STRUT_OVERLAP = 2.0
#: most loose parts joined into one body (each pair distance is computed)
MAX_PARTS = 64
#: points per block of the convex-hull test (a block holds points x hull faces floats)
HULL_CHUNK = 2048
#: ``enclose`` grows the proxy at most this many times ...
ENCLOSE_ROUNDS = 8
#: ... within this many mean edge lengths (or its excesses, if more) of each mesh vertex
#: outside its hull
GROW_REACH = 3.0
#: ... until no render vertex is outside by more than this fraction of the proxy's size
ENCLOSE_TOLERANCE = 1e-5
#: ... adding this fraction of the size to each growth, so rounding cannot leave one out
ENCLOSE_MARGIN = 2e-4
#: a proxy fits its mesh when no mesh vertex is outside it by more than this fraction of the
#: proxy's size (a loose check: it catches other units or another placement, not voxel error)
FIT_FRACTION = 0.1
#: ... and the mesh spans at least this fraction of the proxy's size (not a far smaller mesh)
FIT_SPAN = 0.5


def vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (n, 3) of (n, 3) vertices and (F, 3) outward faces."""
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    acc = np.zeros((len(v), 3))
    for k in range(3):
        acc[:, k] = np.bincount(f.ravel(), weights=np.repeat(cr[:, k], 3), minlength=len(v))
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return acc / np.where(length > 0.0, length, 1.0)


def parts(faces: np.ndarray, n: int) -> np.ndarray:
    """Connected-part label (n,) int of every vertex of (F, 3) triangles over ``n`` vertices
    (vertices used by no face get their own label)."""
    e = edges_of(np.asarray(faces, dtype=np.int64), n)
    graph = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


#: ``part_count`` answers kept by the faces' content (a rebake asks again for the same mesh).
PART_COUNTS_KEPT = 8
_part_counts: OrderedDict = OrderedDict()


def part_count(faces: np.ndarray, n: int) -> int:
    """How many connected parts the (F, 3) triangles over ``n`` vertices form (vertices no
    face uses are not counted). Kept by the faces' content: the connected-components pass
    costs ~10 ms for 20k faces against ~1 ms for the digest, and every bake of the same mesh
    asks again."""
    f = np.ascontiguousarray(faces, dtype=np.int64)
    key = (int(n), f.shape, hashlib.blake2b(f.tobytes(), digest_size=16).digest())
    count = _part_counts.get(key)
    if count is None:
        count = _part_counts[key] = len(np.unique(parts(f, n)[np.unique(f)]))
        while len(_part_counts) > PART_COUNTS_KEPT:
            _part_counts.popitem(last=False)
    else:
        _part_counts.move_to_end(key)
    return count


def cap_holes(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """(n + h, 3) vertices and (F + b, 3) triangles: every hole of (n, 3) vertices and (F, 3)
    triangles closed by a fan from the centroid of its boundary (b boundary edges, h holes:
    the connected groups of boundary edges). Enough for a voxel remesher to tell inside from
    outside; the fans' winding is not made consistent (the remesher does not need it)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = len(v)
    directed = face_edges(f)
    key = edge_keys(directed, n)
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    boundary = directed[counts[inverse] == 1]
    if len(boundary) == 0:
        return v, f
    graph = sp.coo_matrix((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])), shape=(n, n))
    label = connected_components(graph, directed=False)[1]
    holes, hole_of_edge = np.unique(label[boundary[:, 0]], return_inverse=True)
    on_rim = np.unique(boundary.ravel())
    hole_of_vertex = np.searchsorted(holes, label[on_rim])
    centre = np.zeros((len(holes), 3))
    np.add.at(centre, hole_of_vertex, v[on_rim])
    centre /= np.bincount(hole_of_vertex, minlength=len(holes))[:, None]
    fans = np.stack([boundary[:, 1], boundary[:, 0], n + hole_of_edge], axis=1)
    return np.concatenate([v, centre]), np.concatenate([f, fans])


def _prism(a: np.ndarray, b: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed, outward-wound prism (2 s + 2 vertices, 4 s faces) of ``radius`` from (3,) a to b."""
    axis = (b - a) / np.linalg.norm(b - a)
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    angle = 2.0 * np.pi * np.arange(STRUT_SIDES) / STRUT_SIDES
    ring = radius * (np.cos(angle)[:, None] * u + np.sin(angle)[:, None] * w)
    v = np.concatenate([a + ring, b + ring, [a, b]])
    s, i = STRUT_SIDES, np.arange(STRUT_SIDES)
    j = (i + 1) % s
    faces = np.concatenate([np.stack([i, j, s + j], 1), np.stack([i, s + j, s + i], 1),
                            np.stack([np.full(s, 2 * s), j, i], 1),
                            np.stack([np.full(s, 2 * s + 1), s + i, s + j], 1)])
    return v, faces


def struts(vertices, faces, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed prisms (vertices (k, 3), faces (m, 3)) joining the loose parts of a surface.

    The parts are joined along a minimum spanning tree of their closest vertex distances; each
    prism of ``radius`` [m] runs between the two closest vertices and ``STRUT_OVERLAP`` radii
    beyond them, into both parts. Empty arrays when the surface is one part. Raises MeshError
    ``"too_many_parts"`` above ``MAX_PARTS`` parts.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    used = np.unique(f)
    label = parts(f, len(v))[used]
    names, label = np.unique(label, return_inverse=True)
    k = len(names)
    if k <= 1:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    if k > MAX_PARTS:
        raise MeshError("too_many_parts", f"the mesh has {k} loose parts, more than the "
                        f"{MAX_PARTS} one body can join; join the parts that touch", count=k)
    points = [v[used[label == i]] for i in range(k)]
    trees = [cKDTree(p) for p in points]
    dist = np.zeros((k, k))
    pair = {}
    for i in range(k):
        for j in range(i + 1, k):
            d, idx = trees[j].query(points[i])
            best = int(np.argmin(d))
            dist[i, j] = max(float(d[best]), np.finfo(float).tiny)
            pair[i, j] = (points[i][best], points[j][idx[best]])
    tree = minimum_spanning_tree(dist).tocoo()
    out_v, out_f = [], []
    for i, j in zip(tree.row, tree.col):
        a, b = pair[min(i, j), max(i, j)]
        gap = b - a
        length = float(np.linalg.norm(gap))
        axis = gap / length if length > 0.0 else np.array([0.0, 0.0, 1.0])
        pv, pf = _prism(a - STRUT_OVERLAP * radius * axis, b + STRUT_OVERLAP * radius * axis, radius)
        out_f.append(pf + sum(len(x) for x in out_v))
        out_v.append(pv)
    return np.concatenate(out_v), np.concatenate(out_f)


def outside_distance(proxy_vertices, proxy_faces, points) -> np.ndarray:
    """Signed distance (m,) [m] of (m, 3) points from the proxy surface, > 0 outside.

    The closest surface point and its normal come from the barycentric weights of
    ``bem.interpolation_matrix`` (the normal interpolated from the vertex normals): exact for
    points near a smooth part of the surface, which is where render vertices of a mesh lie.
    """
    pv = np.asarray(proxy_vertices, dtype=np.float64)
    pf = np.asarray(proxy_faces, dtype=np.int64)
    p = np.asarray(points, dtype=np.float64)
    w = interpolation_matrix(pv, pf, p)
    normal = w @ vertex_normals(pv, pf)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), np.finfo(float).tiny)
    return np.einsum("ij,ij->i", p - w @ pv, normal)


def hull_excess(proxy_vertices, points) -> np.ndarray:
    """How far (m,) [m] each of the (m, 3) ``points`` lies outside the convex hull of the (p, 3)
    proxy vertices, along the hull face plane it violates most (<= 0: inside the hull)."""
    eq = ConvexHull(np.asarray(proxy_vertices, dtype=np.float64)).equations    # unit normals
    p = np.asarray(points, dtype=np.float64)
    out = np.empty(len(p))
    for start in range(0, len(p), HULL_CHUNK):
        part = p[start:start + HULL_CHUNK]
        out[start:start + HULL_CHUNK] = (part @ eq[:, :3].T + eq[:, 3]).max(axis=1)
    return out


def hull_points(points) -> np.ndarray:
    """The (k, 3) points of (m, 3) ``points`` on their own convex hull (all of them when they
    span no volume): a hull holds every point when it holds these."""
    p = np.asarray(points, dtype=np.float64)
    try:
        return p[ConvexHull(p).vertices]
    except QhullError:           # flat or too few points: keep them all
        return p


def enclose(proxy_vertices, proxy_faces, points) -> tuple[np.ndarray, float]:
    """The proxy vertices (p, 3) [m] grown along their normals, where needed, until their
    convex hull holds every one of the (m, 3) ``points`` to ``ENCLOSE_TOLERANCE`` of the size;
    and the largest growth of a vertex [m].

    The hull is what matters for contact with a plane: a point below a plane means a hull
    vertex, a proxy vertex, below it, so the proxy touches no later than the mesh does. Only
    the points on their own hull are tested (``hull_points``). Each
    round lifts the proxy near every point still outside: a vertex within ``GROW_REACH`` mean
    edges (or excesses, if more) of such a point moves out by its excess (plus ``ENCLOSE_MARGIN`` of the size) times
    a hat falling to 0 at that reach; the rest of the proxy does not move. Later rounds test
    the points still outside, and all points once more when none is. Raises MeshError
    ``"proxy_misfit"`` when ``ENCLOSE_ROUNDS`` rounds do not do it.
    """
    pv = np.array(proxy_vertices, dtype=np.float64)
    pf = np.asarray(proxy_faces, dtype=np.int64)
    p = hull_points(points)
    size = float(np.ptp(pv, axis=0).max())
    edges = edges_of(pf, len(pv))
    reach = GROW_REACH * float(np.linalg.norm(pv[edges[:, 0]] - pv[edges[:, 1]], axis=1).mean())
    total = np.zeros(len(pv))
    everyone = np.arange(len(p))
    test, growths, worst = everyone, 0, 0.0
    while True:
        excess = hull_excess(pv, p[test])
        outside = excess > ENCLOSE_TOLERANCE * size
        if not np.any(outside):
            if len(test) == len(p):
                return pv, float(total.max())
            test = everyone                   # the points fixed so far: check them all once
            continue
        if growths == ENCLOSE_ROUNDS:
            worst = float(excess.max())
            break
        out, excess = test[outside], excess[outside]
        bump = np.zeros(len(pv))
        radius = np.maximum(reach, GROW_REACH * excess)
        for k, e, r, near in zip(out, excess, radius, cKDTree(pv).query_ball_point(p[out], radius)):
            near = np.asarray(near, dtype=np.int64)
            hat = 1.0 - np.linalg.norm(pv[near] - p[k], axis=1) / r
            bump[near] = np.maximum(bump[near], (e + ENCLOSE_MARGIN * size) * hat)
        pv += bump[:, None] * vertex_normals(pv, pf)
        total += bump
        growths += 1
        test = out                            # growing elsewhere does not shrink the hull here
    raise MeshError("proxy_misfit", f"the proxy's hull still leaves mesh vertices "
                    f"{worst:.3g} m outside after {ENCLOSE_ROUNDS} rounds of "
                    "growth; use a finer proxy")


def check_fit(proxy_vertices, proxy_faces, points) -> float:
    """The largest distance [m] of (m, 3) mesh ``points`` outside the proxy surface.

    MeshError ``"proxy_misfit"`` when it exceeds ``FIT_FRACTION`` of the proxy's size, or when
    the mesh spans less than ``FIT_SPAN`` of it: the proxy is not one of this mesh (other
    units, another placement or another object).
    """
    pv = np.asarray(proxy_vertices, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    size = float(np.ptp(pv, axis=0).max())
    span = float(np.ptp(p, axis=0).max())
    far = float(outside_distance(pv, proxy_faces, p).max(initial=0.0))
    if far > FIT_FRACTION * size or span < FIT_SPAN * size:
        raise MeshError("proxy_misfit", f"the proxy (size {size:.3g} m) does not fit the mesh "
                        f"(size {span:.3g} m, vertices up to {far:.3g} m outside the proxy): the "
                        "proxy must be a closed surface around the same mesh, in the same units "
                        "and place")
    return far
