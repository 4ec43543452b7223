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

from . import rotation as rot
from .bem import ContactDeformer, build_proxy, interpolation_matrix
from .errors import CancelledError, ParameterError


class Squash:
    """Contact deformation of one body.

    Args:
        body: ``ElasticBody`` (its vertices are the render vertices).
        colliders: list of ``PlaneCollider``.
        youngs_modulus: Pa (only scales reported pressures: displacements are prescribed).
        poisson_ratio: 0 .. 0.4999; near 0.5 the volume is kept (the bulge).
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
        return len(self.proxy_local)

    def displacement(self, x: np.ndarray, q: np.ndarray) -> np.ndarray | None:
        """Body-frame displacements (n,3) m of the render vertices at pose (x, q), or None
        when the body touches no collider."""
        r = rot.to_matrix(rot.normalize(np.asarray(q, dtype=np.float64)))
        x = np.asarray(x, dtype=np.float64)
        world = self.render_local @ r.T + x
        touching = [c for c in self.colliders if float(c.height(world).min()) < 0.0]
        if not touching:
            return None
        proxy_world = self.proxy_local @ r.T + x
        du = self.deformer.deform(proxy_world, np.array([c.point for c in touching]),
                                  np.array([c.normal for c in touching]))
        self.peak_pressure = max(self.peak_pressure, self.deformer.peak_pressure)
        moved = world + self.weights @ du
        for c in touching:
            h = c.height(moved)
            below = h < 0.0
            moved[below] -= h[below, None] * c.normal
        return (moved - x) @ r - self.render_local

    def frames(self, trajectory, times, progress=None):
        """Squash of every sampled time in contact.

        Returns (indices (k,) into ``times``, displacements (k, n, 3) body frame). ``progress``
        is called with the done fraction and may return True to cancel.
        """
        pos, ori, contact = trajectory.sample(times)
        idx = np.flatnonzero(contact)
        out = []
        keep = []
        for count, i in enumerate(idx):
            d = self.displacement(pos[i], ori[i])
            if d is not None:
                out.append(d)
                keep.append(i)
            if progress is not None and progress((count + 1) / len(idx)):
                raise CancelledError("squash cancelled")
        n = len(self.render_local)
        return np.array(keep, dtype=np.int64), (np.array(out) if out else np.zeros((0, n, 3)))


def check_material(youngs_modulus: float, poisson_ratio: float):
    """Typed errors for the material settings, named as the user sees them."""
    if not np.isfinite(youngs_modulus) or youngs_modulus <= 0:
        raise ParameterError("youngs_modulus", f"must be a positive number of Pa, got {youngs_modulus}")
    if not np.isfinite(poisson_ratio) or not 0.0 <= poisson_ratio <= 0.4999:
        raise ParameterError("poisson_ratio", f"must be within 0 .. 0.4999, got {poisson_ratio}")
