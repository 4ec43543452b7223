"""The squash at every contact frame: BEM on a proxy surface, interpolated to every vertex.

The body's own mesh (any resolution) is the render mesh. A proxy of at most ``node_budget``
nodes carries the BEM (``bem.ContactDeformer``: one precomputed compliance per proxy and
Poisson's ratio, then a contact-set-sized solve per frame); its displacements reach every
render vertex through a sparse barycentric interpolation matrix. Render vertices still below
a collider after interpolation are clamped onto it, so nothing ever sinks into the floor.
Mesh colliders (``vertices`` (k, 3) and ``faces`` (f, 3), e.g. the dynamics' ``MeshCollider``)
press each BEM node against their tangent plane nearest to it (``collider_planes``), re-taken
at the squashed nodes until no node is inside; render vertices inside one after the
interpolation are moved to their closest point on it. Planes alone take the plane-only path.
Displacements are returned in the body frame (the frame of the mesh at t = 0), so they do
not depend on the pose and can be stored as shape keys of the rest mesh.
"""

from __future__ import annotations

import numpy as np

from .. import rotation as rot
from ..blas import SMALL_WORK_THREADS, Threads, limited
from ..errors import CancelledError
from . import spread_kernel
from .collider_planes import TriangleSurface
from .contact import ContactDeformer
from .proxy import build_proxy, interpolation_matrix
from .volume import VOLUME_NU_MIN, keep_volume

#: clamp candidates: render vertices within this times the largest proxy displacement
#: along the normal (a hair over 1, so rounding cannot leave one out)
CLAMP_REACH = 1.0000001
#: rounds of re-taking the mesh tangent planes at the squashed nodes (each round adds the
#: planes of the nodes still inside; flat faces need one)
MAX_PLANE_ROUNDS = 8
#: nodes within this times the deepest render-vertex penetration of a mesh get its plane
#: at the start (only those can be pushed through it by the squash of the others)
CANDIDATE_MARGIN_NODES = 2.0
#: a squashed node is inside a mesh collider when deeper than this times the body size
NODE_INSIDE_TOL = 1e-9
#: a node's new tangent plane replaces its old one when their normals' cosine exceeds this
#: (two nearly parallel planes on one node would make the contact system singular)
SAME_PLANE_COSINE = 0.999
#: the ``transform`` of a displacement that is not mapped anywhere
IDENTITY = np.eye(3)
#: rounds of clamping render vertices onto planes and meshes (a vertex moved onto one
#: collider may end inside another at a corner)
CLAMP_ROUNDS = 4


class Squash:
    """Contact deformation of one body.

    Args:
        body: ``ElasticBody`` (its vertices are the render vertices).
        colliders: list of ``PlaneCollider`` (``point``, ``normal``) and mesh colliders
            (``vertices`` (k, 3) m, ``faces`` (f, 3)).
        youngs_modulus: Pa (only scales reported pressures: displacements are prescribed).
        poisson_ratio: 0 .. NU_MAX (0.4999); near 0.5 the volume is kept (the bulge).
        node_budget: proxy size when the mesh is larger (or badly shaped).
        cache_dir: folder for the compliance cache (None: memory only).
        proxy: optional (vertices (p,3), faces (q,3)) in the frame of ``body.vertices``.
        defer_factors: a new compliance is factorised at its first row, not here
            (``ContactDeformer``).

    After :meth:`displacement` in contact, ``squashed_nodes`` holds the squashed BEM nodes
    (p, 3) in world space [m].
    """

    def __init__(self, body, colliders, youngs_modulus: float = 1e5, poisson_ratio: float = 0.45,
                 node_budget: int = 800, cache_dir: str | None = None, proxy=None,
                 defer_factors: bool = False):
        pv, pf = proxy if proxy is not None else build_proxy(body.vertices, body.faces, node_budget)
        pv = np.asarray(pv, dtype=np.float64)
        self.colliders = list(colliders)
        self.proxy_faces = np.asarray(pf, dtype=np.int64)
        self.proxy_local = pv - body.center_of_mass
        self.deformer = ContactDeformer(self.proxy_local, self.proxy_faces, youngs_modulus,
                                        poisson_ratio, cache_dir, defer_factors=defer_factors)
        self.weights = interpolation_matrix(pv, self.proxy_faces, body.vertices)
        self.render_local = body.local_vertices
        self.size = float(np.linalg.norm(np.ptp(self.render_local, axis=0)))
        self.peak_pressure = 0.0
        self.squashed_nodes = None

    @property
    def colliders(self) -> list:
        """The colliders (planes and meshes); setting them indexes the meshes once."""
        return self._colliders

    @colliders.setter
    def colliders(self, colliders) -> None:
        self._colliders = list(colliders)
        self.planes = [c for c in self._colliders if not hasattr(c, "faces")]
        self.surfaces = [TriangleSurface(c.vertices, c.faces) for c in self._colliders
                         if hasattr(c, "faces")]

    @property
    def proxy_nodes(self) -> int:
        """Number of BEM nodes of the proxy."""
        return len(self.proxy_local)

    @limited(SMALL_WORK_THREADS)       # small products and solves: one BLAS thread (see blas)
    def displacement(self, x: np.ndarray, q: np.ndarray, out: np.ndarray | None = None,
                     transform: np.ndarray | None = None) -> np.ndarray | None:
        """Body-frame displacements (n,3) m of the render vertices at pose (x, q), or None
        when the body touches no collider.

        Everything per render vertex is done in the body frame (the colliders are moved
        into it): one height per vertex and plane (a signed distance per vertex and mesh),
        one sparse interpolation product and the clamp (against planes only, one compiled
        pass: ``spread_kernel``). ``out`` is an optional (n, 3) array to write the result
        into (cast to its dtype); ``transform`` an optional (3, 3) matrix the result is
        multiplied by on the right, in float64 before the cast.
        """
        r = rot.to_matrix(rot.normalize(np.asarray(q, dtype=np.float64)))
        x = np.asarray(x, dtype=np.float64)
        touching = []
        for c in self.planes:
            nb = r.T @ c.normal                              # collider normal, body frame
            offset = float((x - c.point) @ c.normal)
            if spread_kernel.ENABLED:
                h0 = np.empty(len(self.render_local))
                low = spread_kernel.heights(self.render_local, nb, offset, h0)
            else:
                # einsum, not matmul: no BLAS thread pool for these long matrix-vector
                # products (on a loaded machine its spinning threads cost more than they gain)
                h0 = np.einsum("ij,j->i", self.render_local, nb)  # height - offset
                h0 += offset
                low = float(h0.min())
            if low < 0.0:
                touching.append((c, nb, h0))
        meshes = []
        if self.surfaces:
            world = self.render_local @ r.T + x
            for surface in self.surfaces:
                signed = surface.nearest(world, self.size)[3]
                if float(signed.min()) < 0.0:
                    meshes.append((surface, signed))
        if not touching and not meshes:
            return None
        proxy_world = self.proxy_local @ r.T + x
        points = np.array([c.point for c, _, _ in touching]).reshape(-1, 3)
        normals = np.array([c.normal for c, _, _ in touching]).reshape(-1, 3)
        if meshes:
            du, node_planes = self._mesh_deform(proxy_world, points, normals, meshes, r)
        else:
            du, node_planes = self.deformer.deform(proxy_world, points, normals, rotation=r), None
        if self.deformer.poisson_ratio >= VOLUME_NU_MIN:
            du = self._keep_volume(proxy_world, du, points, normals, node_planes)
        self.peak_pressure = max(self.peak_pressure, self.deformer.peak_pressure)
        self.squashed_nodes = proxy_world + du
        du_body = du @ r
        if not meshes and spread_kernel.ENABLED:
            return self._spread(du_body, touching, out, transform)
        d = self.weights @ du_body                           # body frame (n, 3)
        clamped = self._clamp_planes(d, touching, du_body, np.zeros(0, dtype=np.int64))
        if meshes:
            reach = CLAMP_REACH * float(np.linalg.norm(du_body, axis=1).max())
            for _ in range(CLAMP_ROUNDS):
                moved = self._clamp_meshes(d, r, x, meshes, reach)
                if not moved or not touching:
                    break
                clamped = self._clamp_planes(d, touching, du_body, clamped)
        if transform is not None:
            d = d @ transform
        if out is not None:
            out[...] = d
            return out
        return d

    def _spread(self, du_body, touching, out, transform) -> np.ndarray:
        """The compiled interpolation, clamp onto the touching planes and ``transform`` of
        the proxy's body-frame displacements du_body (p, 3) into ``out`` (n, 3) (a new float64
        array when None)."""
        n = len(self.render_local)
        if out is None:
            out = np.empty((n, 3))
        h0 = np.array([h for _, _, h in touching]).reshape(-1, n)
        nbs = np.array([nb for _, nb, _ in touching], dtype=np.float64).reshape(-1, 3)
        w = self.weights
        spread_kernel.spread(w.indptr, w.indices, w.data, du_body, h0, nbs,
                             IDENTITY if transform is None else transform, out)
        return out

    @staticmethod
    def _clamp_planes(d, touching, du_body, clamped):
        """Move render vertices below a touching plane onto it (d (n, 3) body frame, in
        place); returns the indices clamped so far.

        A render vertex moves by a convex combination of proxy displacements, so only those
        with h0 below the largest proxy displacement along the normal (and those already
        clamped onto another collider) can end below.
        """
        for _, nb, h0 in touching:
            reach = CLAMP_REACH * float(np.abs(du_body @ nb).max())
            cand = np.union1d(np.flatnonzero(h0 < reach), clamped)
            h = h0[cand] + d[cand] @ nb
            low = h < 0.0
            below = cand[low]
            if len(below):
                d[below] -= h[low, None] * nb
                clamped = np.union1d(clamped, below)
        return clamped

    def _clamp_meshes(self, d, r, x, meshes, reach) -> bool:
        """Move render vertices inside a mesh collider to their closest point on it (d in
        place); only vertices whose rest signed distance is below ``reach`` (the largest
        displacement, m) can be inside. Returns whether any moved."""
        moved = False
        for surface, signed0 in meshes:
            cand = np.flatnonzero(signed0 < reach)
            world = (self.render_local[cand] + d[cand]) @ r.T + x
            found, closest, _, signed = surface.nearest(world, self.size)
            inside = found & (signed < 0.0)
            if np.any(inside):
                d[cand[inside]] += (closest[inside] - world[inside]) @ r
                moved = True
        return moved

    def _mesh_deform(self, proxy_world, points, normals, meshes, r) -> np.ndarray:
        """World displacements (p, 3) of the proxy nodes against the planes and meshes (r (3, 3):
        the pose's rotation, ``proxy_world`` = proxy_local @ r.T + x).

        Each node near a mesh gets the tangent plane of its closest point; after a solve the
        squashed nodes still inside a mesh get the tangent plane at their new closest point
        (replacing a nearly parallel one of theirs), up to ``MAX_PLANE_ROUNDS`` solves.
        """
        deepest = max(float(-signed.min()) for _, signed in meshes)
        margin = CANDIDATE_MARGIN_NODES * deepest
        nodes, pts, nrms = [], [], []
        for surface, _ in meshes:
            found, closest, normal, signed = surface.nearest(proxy_world, self.size)
            near = np.flatnonzero(found & (signed < margin))
            nodes.append(near)
            pts.append(closest[near])
            nrms.append(normal[near])
        nodes, pts, nrms = np.concatenate(nodes), np.concatenate(pts), np.concatenate(nrms)
        tol = NODE_INSIDE_TOL * self.size
        du = None
        for _ in range(MAX_PLANE_ROUNDS):
            du = self.deformer.deform(proxy_world, points, normals, node_planes=(nodes, pts, nrms),
                                      rotation=r)
            squashed = proxy_world + du
            added = False
            for surface, _ in meshes:
                found, closest, normal, signed = surface.nearest(squashed, self.size)
                for i in np.flatnonzero(found & (signed < -tol)):
                    same = np.flatnonzero((nodes == i) & (nrms @ normal[i] > SAME_PLANE_COSINE))
                    if len(same):
                        pts[same[0]], nrms[same[0]] = closest[i], normal[i]
                    else:
                        nodes = np.append(nodes, i)
                        pts, nrms = np.vstack([pts, closest[i]]), np.vstack([nrms, normal[i]])
                    added = True
            if not added:
                break
        return du, (nodes, pts, nrms)

    def _keep_volume(self, proxy_world, du, points, normals, node_planes) -> np.ndarray:
        """``du`` (p, 3) corrected to the rest volume (nearly incompressible bodies: the linear
        squash loses volume like the depth cubed). The contact patch stays where the solve put
        it; the planes are the colliders' (k, 3) and, against meshes, the tangent planes of the
        nodes in contact (``node_planes``: nodes, points, normals)."""
        contact = np.zeros(len(proxy_world), dtype=bool)
        contact[self.deformer.contact_nodes] = True
        if node_planes is not None:
            nodes, pts, nrms = node_planes
            held = contact[nodes]
            points, normals = np.vstack([points, pts[held]]), np.vstack([normals, nrms[held]])
        if not len(points):
            return du
        return keep_volume(proxy_world, self.proxy_faces, proxy_world + du, points, normals,
                           contact=contact)

    def prefetch(self, positions, orientations) -> None:
        """Solve at once the compliance rows of the BEM nodes that start inside a plane
        collider at any of the poses (positions (k, 3) m, quaternions (k, 4)): the contact
        solves of those frames then find them computed (the few more an active set may
        add, and the nodes near mesh colliders, are solved when needed)."""
        if not self.planes or len(positions) == 0:
            return
        points = np.array([c.point for c in self.planes])              # (p, 3) world
        normals = np.array([c.normal for c in self.planes])            # (p, 3) world
        touched = np.zeros(self.proxy_nodes, dtype=bool)
        for x, q in zip(np.asarray(positions, dtype=np.float64), orientations):
            r = rot.to_matrix(rot.normalize(np.asarray(q, dtype=np.float64)))
            # height of node i over plane j: (local_i r^T + x - point_j) . normal_j
            height = self.proxy_local @ (normals @ r).T + ((x - points) * normals).sum(axis=1)
            touched |= (height < 0.0).any(axis=1)
        self.deformer.prefetch(np.flatnonzero(touched))

    def frames(self, trajectory, times, progress=None, dtype=np.float64, transform=None):
        """Squash of every sampled time in contact.

        Returns (indices (k,) into ``times``, displacements (k, n, 3) body frame, of
        ``dtype``: float32 halves the memory, e.g. 1 GB instead of 2 for 100k vertices and
        900 contact frames; each frame is computed in float64). ``transform``: an optional
        (3, 3) matrix each frame's displacements are multiplied by on the right, in float64
        before the cast (e.g. body frame -> mesh space). ``progress`` is called with
        the done fraction and may return True to cancel. The result array is allocated once
        (no per-frame copies held in a list).
        """
        pos, ori, contact = trajectory.sample(times)
        idx = np.flatnonzero(contact)
        self.prefetch(pos[idx], ori[idx])
        n = len(self.render_local)
        out = np.empty((len(idx), n, 3), dtype=dtype)
        keep = np.zeros(len(idx), dtype=bool)
        # one BLAS cap around every frame (each displacement's own is then a no-op: asking
        # the libraries for their counts costs ~0.1 ms a frame)
        with Threads(SMALL_WORK_THREADS):
            for count, i in enumerate(idx):
                keep[count] = self.displacement(pos[i], ori[i], out=out[count],
                                                transform=transform) is not None
                if progress is not None and progress((count + 1) / len(idx)):
                    raise CancelledError("squash cancelled")
        if not np.all(keep):
            out = out[keep]
        return idx[keep].astype(np.int64), out

