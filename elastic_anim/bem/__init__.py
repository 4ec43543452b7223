"""Boundary-element elasticity: Kelvin-kernel collocation BEM, free-body compliance,
one-sided contact squash, surface proxy and vertex interpolation.

Public API::

    bem = ElastostaticBEM(vertices, faces, youngs_modulus=E, poisson_ratio=nu)
    t = bem.tractions_from_displacements(u)      # (n, 3) m -> (n, 3) Pa
    u = bem.displacements_from_tractions(t)      # (n, 3) Pa -> (n, 3) m, rigid modes removed
    deformer = ContactDeformer(proxy_v, proxy_f, E, nu, cache_dir=None)
    du = deformer.deform(world_vertices, plane_point, plane_normal)   # (n, 3) m, world frame
    pv, pf = build_proxy(vertices, faces, node_budget=800)
    W = interpolation_matrix(pv, pf, render_vertices)  # csr (n_render, n_proxy)
"""

from .contact import ContactDeformer
from .proxy import build_proxy, interpolation_matrix
from .solver import ElastostaticBEM
from .squash import Squash, check_material

__all__ = ["ElastostaticBEM", "ContactDeformer", "Squash", "build_proxy", "check_material", "interpolation_matrix"]
