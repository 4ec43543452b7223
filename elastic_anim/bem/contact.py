"""One-sided frictionless contact squash of a free elastic body (inertia relief).

Precompute once per (proxy, nu): the LU factorisation behind the free-body compliance A
(3n, 3n), E = 1 Pa, with the contact load balanced by the d'Alembert body force of the rigid
acceleration it causes and the rigid modes removed (see :mod:`.rigid`); the rows of A of a
node are solved the first time it touches (:mod:`.compliance`), or all at once for the nodes
a whole bake can touch (:meth:`ContactDeformer.prefetch`). Per contact frame only a system the size of the
contact set is solved (capacitance-matrix form, as in James & Pai's ArtDefo): with unknown
normal pressures p_s at the active (node, plane) pairs s,

    K p = d,   K_st = n_s^T A_(node s, node t) n_t,   d_s = penetration depth,

so the active nodes land on their planes with zero tangential traction and every other node
is traction-free. The active set is iterated: pairs with p < 0 are released, nodes left below
a plane are added. Displacements are independent of E; pressures scale with E.
"""

from __future__ import annotations

import numpy as np

from ..blas import SMALL_WORK_THREADS, limited
from ..errors import ParameterError, SimulationError
from .cache import cached_compliance, compliance_key
from .geometry import as_mesh
from .material import check_material
from .rigid import RigidBody
from .solver import ElastostaticBEM

MAX_ACTIVE_SET_ITERATIONS = 100
#: deepest penetration accepted, as a fraction of the body's extent along the plane normal
MAX_DEPTH_FRACTION = 0.5
#: a node is through its plane when its gap exceeds this times the body size [m/m]
GAP_TOL = 1e-10
#: world vertices are a rigid motion of the proxy when they fit one within this * size
RIGID_MISFIT_TOL = 1e-5
#: a plane normal shorter than this is no direction
MIN_NORMAL_LENGTH = 1e-12
#: the gap is first checked on pairs within this times the deepest penetration of a plane
CANDIDATE_MARGIN = 2.0


def _planes(plane_point, plane_normal) -> tuple[np.ndarray, np.ndarray]:
    """Plane points (k, 3) [m] and unit normals (k, 3) from (3,) or (k, 3) inputs."""
    p = np.asarray(plane_point, dtype=np.float64)
    nrm = np.asarray(plane_normal, dtype=np.float64)
    p = p.reshape(1, 3) if p.shape == (3,) else p
    nrm = nrm.reshape(1, 3) if nrm.shape == (3,) else nrm
    if p.ndim != 2 or p.shape[1] != 3 or nrm.shape != p.shape:
        raise ParameterError("plane_point", "plane_point and plane_normal must be (3,) or (k, 3)")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(nrm))):
        raise ParameterError("plane_normal", "contains non-finite values")
    length = np.linalg.norm(nrm, axis=1)
    if np.any(length < MIN_NORMAL_LENGTH):
        raise ParameterError("plane_normal", "must be a non-zero vector")
    return p, nrm / length[:, None]


class ContactDeformer:
    """Squash of a proxy surface pressed against rigid planes.

    Args:
        vertices: (n, 3) proxy vertices in the body frame [m] (relative to the centre of mass).
        faces: (F, 3) outward triangles of the closed proxy.
        youngs_modulus: E [Pa] (only scales the pressures).
        poisson_ratio: nu in [0, NU_MAX] (see :mod:`.material`).
        cache_dir: folder for the .npz compliance cache, or None for memory-only caching.
        defer_factors: a compliance with no row known yet is factorised when its first row
            is needed, not here (:meth:`assemble` can take the assembly ahead of that).

    Attributes after :meth:`deform`: ``peak_pressure`` [Pa], ``pressures`` (n,) nodal contact
    pressure [Pa] (summed over planes), ``contact_nodes`` (m,) int, ``iterations``.
    ``cache_source`` is "memory", "disk" or "computed"; ``compliance`` the
    :class:`.compliance.Compliance` (shared by every deformer of the same proxy and nu).
    """

    def __init__(self, vertices, faces, youngs_modulus, poisson_ratio, cache_dir=None,
                 defer_factors: bool = False):
        self.youngs_modulus, self.poisson_ratio = check_material(youngs_modulus, poisson_ratio)
        self.vertices, self.faces = as_mesh(vertices, faces)
        self.n = len(self.vertices)
        self.body = RigidBody(self.vertices, self.faces)
        self.size = float(np.linalg.norm(np.ptp(self.vertices, axis=0)))
        key = compliance_key(self.vertices, self.faces, self.poisson_ratio)
        self._assembled = None
        self.compliance, self.cache_source = cached_compliance(
            key, self.n, self._factors, cache_dir, eager=not defer_factors)
        self.peak_pressure = 0.0
        self.pressures = np.zeros(self.n)
        self.contact_nodes = np.zeros(0, dtype=np.int64)
        self.iterations = 0
        self._response = None

    def _factors(self):
        """Assembly (unless :meth:`assemble` did it) and LU of the proxy's BEM: what its
        compliance rows are solved from."""
        bem, self._assembled = self._assembled, None
        if bem is None:
            bem = ElastostaticBEM(self.vertices, self.faces, 1.0, self.poisson_ratio)
        return bem.compliance_factors(consume_h=True)      # factorised in H's memory

    def assemble(self) -> None:
        """Assemble the BEM now (no LU: its BLAS threads are the caller's to choose) when
        the compliance was computed afresh and is not factorised yet; its factors are then
        only the LU. A bake runs this in a thread while the rigid motion is integrated.
        Memory: H and G, 2 x (3n)^2 float64, held until the factors are built."""
        if self.cache_source == "computed" and not self.compliance.has_factors \
                and self._assembled is None:
            self._assembled = ElastostaticBEM(self.vertices, self.faces, 1.0, self.poisson_ratio)

    def prefetch(self, nodes) -> None:
        """Solve the compliance rows of ``nodes`` (int array) not known yet in one batch
        (cheaper than node by node as contacts need them)."""
        self.compliance.ensure(nodes)

    def rigid_pose(self, world_vertices) -> tuple[np.ndarray, np.ndarray]:
        """Rotation (3, 3) and translation (3,) with world = body @ R.T + c (least squares)."""
        w = np.asarray(world_vertices, dtype=np.float64)
        if w.shape != (self.n, 3):
            raise ParameterError("world_vertices", f"expected shape ({self.n}, 3), got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise ParameterError("world_vertices", "contains non-finite values")
        cb, cw = self.vertices.mean(axis=0), w.mean(axis=0)
        u, _, vt = np.linalg.svd((self.vertices - cb).T @ (w - cw))
        d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
        rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
        c = cw - cb @ rot.T
        misfit = np.abs(self.vertices @ rot.T + c - w).max()
        if misfit > RIGID_MISFIT_TOL * self.size:
            raise ParameterError("world_vertices", "is not a rigid motion of the proxy vertices "
                                 f"(misfit {misfit:.3g} m)")
        return rot, c

    @limited(SMALL_WORK_THREADS)       # contact-set-sized systems: one BLAS thread (see blas)
    def deform(self, world_vertices, plane_point, plane_normal, node_planes=None,
               rotation=None) -> np.ndarray:
        """Displacements (n, 3) [m, world frame] squashing the body onto the plane(s).

        Args:
            world_vertices: (n, 3) proxy vertices at the current rigid pose [m].
            plane_point, plane_normal: (3,) or (k, 3) (k may be 0); normals point out of the
                collider. Every node is held in front of every plane.
            node_planes: optional ``(nodes (m,) int, points (m, 3), normals (m, 3))``: plane
                j holds only node ``nodes[j]`` (a mesh collider's tangent plane nearest to
                it); a node may have several.
            rotation: optional (3, 3): the pose's rotation when the caller placed
                ``world_vertices`` itself (vertices @ rotation.T + a translation); without it
                the pose is found by least squares and checked to be rigid (``rigid_pose``,
                about 1 ms at 800 nodes).
        """
        if rotation is None:
            rot, _ = self.rigid_pose(world_vertices)
        else:
            rot = np.asarray(rotation, dtype=np.float64)
        w = np.asarray(world_vertices, dtype=np.float64)
        points, normals = _planes(plane_point, plane_normal)
        k = len(points)
        depth = np.einsum("pd,pd->p", points, normals)[None, :] - w @ normals.T   # (n, k)
        extent = np.ptp(depth, axis=0) if len(depth) else np.zeros(k)
        too_deep = bool(np.any(depth.max(axis=0) > MAX_DEPTH_FRACTION * extent)) if k else False
        nodes, extra_depth, extra_normals = self._node_planes(w, node_planes)
        if len(nodes):
            extent = np.ptp(w @ extra_normals.T, axis=0)
            too_deep = too_deep or bool(np.any(extra_depth > MAX_DEPTH_FRACTION * extent))
        if too_deep:
            raise SimulationError(
                "the body penetrates a collider by more than half its size; a linear squash "
                "cannot resolve that (reduce the time step or raise the contact stiffness)")
        nb = normals @ rot                                  # plane normals in the body frame
        pairs = _Pairs(self.n, k, nb, nodes, extra_normals @ rot)
        flat = depth.ravel() if len(nodes) == 0 else np.concatenate([depth.ravel(), extra_depth])
        u, p, active, its = self._solve(flat, pairs)
        self.iterations = its
        pres = np.zeros(pairs.count)
        pres[active] = p * self.youngs_modulus
        self.pressures = pres[:self.n * k].reshape(self.n, k).sum(axis=1)
        if len(nodes):
            self.pressures += np.bincount(nodes, weights=pres[self.n * k:], minlength=self.n)
        self.contact_nodes = np.unique(pairs.node[active])
        self.peak_pressure = float(self.pressures.max()) if len(active) else 0.0
        return u.reshape(self.n, 3) @ rot.T

    def _node_planes(self, w: np.ndarray, node_planes):
        """Checked per-node planes: nodes (m,) int64, depths (m,) [m], unit normals (m, 3)."""
        if node_planes is None:
            return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 3))
        nodes, points, normals = node_planes
        nodes = np.asarray(nodes, dtype=np.int64).reshape(-1)
        points, normals = _planes(np.reshape(points, (-1, 3)), np.reshape(normals, (-1, 3)))
        if len(points) != len(nodes) or (len(nodes) and (nodes.min() < 0 or nodes.max() >= self.n)):
            raise ParameterError("node_planes", f"needs one point and normal per node index in [0, {self.n})")
        depth = np.einsum("md,md->m", points - w[nodes], normals)
        return nodes, depth, normals

    def _solve(self, flat_depth: np.ndarray, pairs: "_Pairs"):
        """Active-set solve of the contact LCP; flat_depth (P,) [m] of the (node, plane) pairs.

        Gaps are checked on the candidate pairs, those within ``CANDIDATE_MARGIN * max
        depth`` of their plane (only those can be pushed through it); the full field is
        checked once at the end and the candidate margin widened if anything else went
        through. The active set is always a subset of the candidates, so each iteration takes
        one block, the active pairs' normal response at every candidate (a, c), and both the
        system and the gaps are read from it.
        """
        n = self.n
        tol = GAP_TOL * self.size
        active = np.flatnonzero(flat_depth > 0.0)
        if len(active) == 0:
            return np.zeros(3 * n), np.zeros(0), active, 0
        if self._response is None or self._response.shape[0] < pairs.count:
            self._response = np.empty((pairs.count, 3 * n))    # rows computed on demand
            self._response.fill(0.0)                        # fault the pages in once, now
        response = self._response
        have = np.zeros(pairs.count, dtype=bool)
        margin = CANDIDATE_MARGIN * flat_depth.max()
        cand = np.flatnonzero(flat_depth > -margin)        # sorted, holds every active pair
        cols, cand_normals = pairs.columns(cand)
        p = np.zeros(0)
        its = 0
        for its in range(1, MAX_ACTIVE_SET_ITERATIONS + 1):
            need = active[~have[active]]
            if len(need):
                # response of a unit normal pressure at (node, plane): n . rows(node) -> (m, 3n)
                blocks = self.compliance.blocks(pairs.node[need])          # (m, 3, 3n)
                response[need] = np.einsum("md,mdc->mc", pairs.normal[need], blocks)
                have[need] = True
            sub = response[np.ix_(active, cols)].reshape(len(active), len(cand), 3)
            k_ac = np.einsum("acd,cd->ac", sub, cand_normals)           # (a, c) [m/Pa]
            at = np.searchsorted(cand, active)                          # active among cand
            try:
                p = np.linalg.solve(k_ac[:, at].T, flat_depth[active])
            except np.linalg.LinAlgError:
                p = np.full(len(active), np.nan)
            solved = active
            if not np.all(np.isfinite(p)):
                raise SimulationError("the contact system is singular (overlapping planes?)")
            if np.any(p < 0.0):
                active = active[p >= 0.0]
                if len(active) == 0:
                    return np.zeros(3 * n), np.zeros(0), active, its
                continue
            gap = flat_depth[cand] - p @ k_ac
            gap[at] = 0.0
            add = cand[gap > tol]
            if len(add) == 0:
                u = p @ response[active]
                full = flat_depth - pairs.normal_displacement(u.reshape(n, 3))
                full[active] = 0.0
                add = np.flatnonzero(full > tol)
                if len(add) == 0:
                    return u, p, active, its
                margin *= 2.0
                cand = np.union1d(np.flatnonzero(flat_depth > -margin), add)
                cols, cand_normals = pairs.columns(cand)
            active = np.union1d(active, add)
        # no convergence (cycling): keep the last solve without pulling pressures
        p = np.maximum(p, 0.0)
        return p @ response[solved], p, solved, its


class _Pairs:
    """The (node, plane) pairs of a contact solve: first every node with each of the k
    planes (pair ``node * k + plane``), then the m per-node planes.

    ``node`` (P,) int64 and ``normal`` (P, 3) body-frame unit normals of every pair.
    """

    def __init__(self, n: int, k: int, nb: np.ndarray, nodes: np.ndarray, extra_nb: np.ndarray):
        self.n, self.k, self.nb = n, k, nb
        self.extra_nodes, self.extra_nb = nodes, extra_nb
        self.node = np.concatenate([np.repeat(np.arange(n), k), nodes]).astype(np.int64)
        self.normal = np.concatenate([np.tile(nb, (n, 1)), extra_nb]) if len(nodes) else np.tile(nb, (n, 1))
        self.count = n * k + len(nodes)

    def columns(self, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Displacement columns (3 len(pairs),) of the nodes of ``pairs`` (x, y, z of each in
        turn) and their normals (len(pairs), 3)."""
        nodes = self.node[pairs]
        return (3 * nodes[:, None] + np.arange(3)).ravel(), self.normal[pairs]

    def normal_displacement(self, u: np.ndarray) -> np.ndarray:
        """(P,) displacement along each pair's normal for node displacements u (n, 3)."""
        grid = (u @ self.nb.T).ravel()
        if len(self.extra_nodes) == 0:
            return grid
        return np.concatenate([grid, np.einsum("md,md->m", u[self.extra_nodes], self.extra_nb)])
