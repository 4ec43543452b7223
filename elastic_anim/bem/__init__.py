"""Boundary-element elasticity: Kelvin-kernel collocation BEM, free-body compliance,
one-sided contact squash, surface proxy and vertex interpolation, their caches, the
material check and the squash driver.

Public API (outside code imports these names from ``elastic_anim.bem``, nothing else)::

    bem = ElastostaticBEM(vertices, faces, youngs_modulus=E, poisson_ratio=nu)
    t = bem.tractions_from_displacements(u)      # (n, 3) m -> (n, 3) Pa (mean of a vertex's copies)
    tc = bem.copy_tractions_from_displacements(u)   # (n, 3) m -> (m, 3) Pa, one per traction copy
    u = bem.displacements_from_tractions(t)      # (n, 3) or (m, 3) Pa -> (n, 3) m, rigid modes removed
    H, G = assemble(vertices, faces, nu)         # (3n, 3n) nodal-layout BEM matrices (E = 1 Pa)
    # bem.layout: tractions may jump across sharp edges (bem.H (3m, 3n), bem.G1 (3m, 3m))
    deformer = ContactDeformer(proxy_v, proxy_f, E, nu, cache_dir=None)
    du = deformer.deform(world_vertices, plane_point, plane_normal)   # (n, 3) m, world frame
    pv, pf = build_proxy(vertices, faces, node_budget=800)
    pv, pf = cached_proxy(vertices, faces, budget, build_proxy, cache_dir)  # key: proxy_key
    W = interpolation_matrix(pv, pf, render_vertices)  # csr (n_render, n_proxy)
    squash = Squash(body, colliders, youngs_modulus, poisson_ratio, node_budget, cache_dir)
    E, nu = check_material(E, nu)                # ParameterError outside E > 0, 0 <= nu <= NU_MAX
    clear_memory_cache()                         # forget cached compliances and proxies
    flush_cache_writes()                         # wait for the compliance files written in the background
    compliance_key(v, f, nu)                     # name of a compliance cache entry
    triangle_quality(v, f); closest_point_barycentric(p, a, b, c)   # mesh measures
    du = keep_volume(rest_v, f, squashed_v, plane_point, plane_normal)  # (n, 3) m, volume kept
    VOLUME_NU_MIN                                # keep_volume is meant for nu >= this
"""

from .assembly import assemble
from .cache import cached_proxy, clear_memory_cache, compliance_key, proxy_key
from .cache import flush_writes as flush_cache_writes
from .contact import ContactDeformer
from .decimate import triangle_quality
from .geometry import closest_point_barycentric
from .material import NU_MAX, check_material
from .proxy import build_proxy, interpolation_matrix
from .solver import ElastostaticBEM
from .squash import Squash
from .volume import VOLUME_NU_MIN, keep_volume

__all__ = ["ElastostaticBEM", "ContactDeformer", "Squash", "NU_MAX", "assemble",
           "build_proxy", "cached_proxy", "check_material", "clear_memory_cache",
           "closest_point_barycentric", "compliance_key", "flush_cache_writes",
           "interpolation_matrix", "proxy_key", "triangle_quality", "VOLUME_NU_MIN", "keep_volume"]
