"""The squash at every contact frame: BEM on a proxy surface, interpolated to every vertex.

The body's own mesh (any resolution) is the render mesh. A proxy of at most ``node_budget``
nodes carries the BEM (``bem.ContactDeformer``: one precomputed compliance per proxy and
Poisson's ratio, then a contact-set-sized solve per frame); its displacements reach every
render vertex through a sparse barycentric interpolation matrix. Render vertices still below
a collider after interpolation are clamped onto it, so nothing ever sinks into the floor.
Displacements are returned in the body frame (the frame of the mesh at t = 0), so they do
not depend on the pose and can be stored as shape keys of the rest mesh.
"""

from __future__ import annotations

import numpy as np

from .. import rotation as rot
from ..errors import CancelledError
from .contact import ContactDeformer
from .proxy import build_proxy, interpolation_matrix

#: clamp candidates: render vertices within this times the largest proxy displacement
#: along the normal (a hair over 1, so rounding cannot leave one out)
CLAMP_REACH = 1.0000001


class Squash:
    """Contact deformation of one body.

    Args:
        body: ``ElasticBody`` (its vertices are the render vertices).
        colliders: list of ``PlaneCollider``.
        youngs_modulus: Pa (only scales reported pressures: displacements are prescribed).
        poisson_ratio: 0 .. NU_MAX (0.4999); near 0.5 the volume is kept (the bulge).
        node_budget: proxy size when the mesh is larger (or badly shaped).
        cache_dir: folder for the compliance cache (None: memory only).
        proxy: optional (vertices (p,3), faces (q,3)) in the frame of ``body.vertices``.
    """

    def __init__(self, body, colliders, youngs_modulus: float = 1e5, poisson_ratio: float = 0.45,
                 node_budget: int = 800, cache_dir: str | None = None, proxy=None):
        pv, pf = proxy if proxy is not None else build_proxy(body.vertices, body.faces, node_budget)
        pv = np.asarray(pv, dtype=np.float64)
        self.colliders = list(colliders)
        self.proxy_faces = np.asarray(pf, dtype=np.int64)
        self.proxy_local = pv - body.center_of_mass
        self.deformer = ContactDeformer(self.proxy_local, self.proxy_faces, youngs_modulus,
                                        poisson_ratio, cache_dir)
        self.weights = interpolation_matrix(pv, self.proxy_faces, body.vertices)
        self.render_local = body.local_vertices
        self.peak_pressure = 0.0

    @property
    def proxy_nodes(self) -> int:
        """Number of BEM nodes of the proxy."""
        return len(self.proxy_local)

    def displacement(self, x: np.ndarray, q: np.ndarray, out: np.ndarray | None = None
                     ) -> np.ndarray | None:
        """Body-frame displacements (n,3) m of the render vertices at pose (x, q), or None
        when the body touches no collider.

        Everything per render vertex is done in the body frame (the colliders are moved
        into it): one height per vertex and collider, one sparse interpolation product and
        the clamp. ``out`` is an optional (n, 3) array to write the result
        into (cast to its dtype).
        """
        r = rot.to_matrix(rot.normalize(np.asarray(q, dtype=np.float64)))
        x = np.asarray(x, dtype=np.float64)
        touching = []
        for c in self.colliders:
            nb = r.T @ c.normal                              # collider normal, body frame
            # einsum, not matmul: no BLAS thread pool for these long matrix-vector products
            # (on a loaded machine its spinning threads cost more than they gain)
            h0 = np.einsum("ij,j->i", self.render_local, nb)  # height - (x - point) . normal
            h0 += float((x - c.point) @ c.normal)
            if float(h0.min()) < 0.0:
                touching.append((c, nb, h0))
        if not touching:
            return None
        proxy_world = self.proxy_local @ r.T + x
        du = self.deformer.deform(proxy_world, np.array([c.point for c, _, _ in touching]),
                                  np.array([c.normal for c, _, _ in touching]))
        self.peak_pressure = max(self.peak_pressure, self.deformer.peak_pressure)
        du_body = du @ r
        d = self.weights @ du_body                           # body frame (n, 3)
        # clamp: a render vertex moves by a convex combination of proxy displacements, so
        # only those with h0 below the largest proxy displacement along the normal (and
        # those already clamped onto another collider) can end below
        clamped = np.zeros(0, dtype=np.int64)
        for _, nb, h0 in touching:
            reach = CLAMP_REACH * float(np.abs(du_body @ nb).max())
            cand = np.union1d(np.flatnonzero(h0 < reach), clamped)
            h = h0[cand] + d[cand] @ nb
            low = h < 0.0
            below = cand[low]
            if len(below):
                d[below] -= h[low, None] * nb
                clamped = np.union1d(clamped, below)
        if out is not None:
            out[...] = d
            return out
        return d

    def frames(self, trajectory, times, progress=None, dtype=np.float64):
        """Squash of every sampled time in contact.

        Returns (indices (k,) into ``times``, displacements (k, n, 3) body frame, of
        ``dtype``: float32 halves the memory, e.g. 1 GB instead of 2 for 100k vertices and
        900 contact frames; each frame is computed in float64). ``progress`` is called with
        the done fraction and may return True to cancel. The result array is allocated once
        (no per-frame copies held in a list).
        """
        pos, ori, contact = trajectory.sample(times)
        idx = np.flatnonzero(contact)
        n = len(self.render_local)
        out = np.empty((len(idx), n, 3), dtype=dtype)
        keep = np.zeros(len(idx), dtype=bool)
        for count, i in enumerate(idx):
            keep[count] = self.displacement(pos[i], ori[i], out=out[count]) is not None
            if progress is not None and progress((count + 1) / len(idx)):
                raise CancelledError("squash cancelled")
        if not np.all(keep):
            out = out[keep]
        return idx[keep].astype(np.int64), out

