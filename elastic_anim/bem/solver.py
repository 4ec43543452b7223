"""ElastostaticBEM: Dirichlet and free-body Neumann solves on a closed triangle surface."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from ..errors import ParameterError
from .assembly import assemble
from .geometry import as_mesh
from .material import check_material
from .rigid import RigidBody


def check_field(values, n: int, name: str) -> np.ndarray:
    """Validate a finite nodal field of shape (n, 3); returns it as float64."""
    a = np.asarray(values, dtype=np.float64)
    if a.shape != (n, 3):
        raise ParameterError(name, f"expected shape ({n}, 3), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(name, "contains non-finite values")
    return a


class ElastostaticBEM:
    """Collocation BEM of a homogeneous isotropic linear-elastic solid bounded by a closed surface.

    Args:
        vertices: (n, 3) node positions [m]; the nodes carry the unknowns.
        faces: (F, 3) outward (counter-clockwise) triangles, closed and manifold.
        youngs_modulus: E [Pa] > 0.
        poisson_ratio: nu in [0, NU_MAX] (see :mod:`.material`).

    Attributes:
        H: (3n, 3n) double-layer matrix [-]; G1: (3n, 3n) single-layer matrix for E = 1 Pa
        [m/Pa]; ``H u = (G1 / E) t`` (both Fortran-ordered). body: :class:`RigidBody`
        (volume, centroid, rigid modes).
    """

    def __init__(self, vertices, faces, youngs_modulus, poisson_ratio):
        self.youngs_modulus, self.poisson_ratio = check_material(youngs_modulus, poisson_ratio)
        self.vertices, self.faces = as_mesh(vertices, faces)
        self.n = len(self.vertices)
        self.H, self.G1 = assemble(self.vertices, self.faces, self.poisson_ratio)
        self.body = RigidBody(self.vertices, self.faces)
        self._g_lu = None
        self._aug_lu = None

    # -- Dirichlet ---------------------------------------------------------------------
    def tractions_from_displacements(self, u) -> np.ndarray:
        """Surface tractions t (n, 3) [Pa] for prescribed nodal displacements u (n, 3) [m]."""
        u = check_field(u, self.n, "u")
        if self._g_lu is None:
            self._g_lu = sla.lu_factor(self.G1, check_finite=False)
        t = sla.lu_solve(self._g_lu, self.H @ u.ravel(), check_finite=False)
        return (self.youngs_modulus * t).reshape(self.n, 3)

    # -- free body (Neumann) -------------------------------------------------------------
    def _augmented(self) -> np.ndarray:
        """[[H, R], [R^T, 0]] (3n+6, 3n+6): H bordered by scaled rigid modes (fixes the gauge)."""
        n3 = 3 * self.n
        modes = self.body.modes / np.sqrt(self.n)
        modes = modes / np.linalg.norm(modes, axis=0)
        aug = np.zeros((n3 + 6, n3 + 6), order="F")
        aug[:n3, :n3] = self.H
        aug[:n3, n3:] = modes
        aug[n3:, :n3] = modes.T
        return aug

    def displacements_from_tractions(self, t, inertia_relief: bool = True) -> np.ndarray:
        """Displacements u (n, 3) [m] of the free body under surface tractions t (n, 3) [Pa].

        Rigid modes are removed (enclosed-volume centroid and mean rotation kept). With
        ``inertia_relief`` an unbalanced load is balanced by the d'Alembert body force of
        the rigid acceleration it causes; for a balanced load this changes nothing.
        """
        t = check_field(t, self.n, "t").ravel()
        if self._aug_lu is None:
            self._aug_lu = sla.lu_factor(self._augmented(), overwrite_a=True, check_finite=False)
        q = self.body.load_operator() @ t if inertia_relief else np.zeros(6)
        up, tp = self.body.particular_fields(self.poisson_ratio)
        rhs = np.concatenate([self.G1 @ (t - tp @ q), np.zeros(6)])
        u = sla.lu_solve(self._aug_lu, rhs, check_finite=False)[:3 * self.n] + up @ q
        return (self.body.remove_rigid(u) / self.youngs_modulus).reshape(self.n, 3)

    def compliance(self) -> np.ndarray:
        """Free-body compliance with inertia relief, for E = 1 Pa: (3n, 3n) [m/Pa].

        ``u = compliance() @ t.ravel() / E`` equals ``displacements_from_tractions(t)``; column
        3j+l is the displacement field of a unit nodal traction l at node j. One dense LU
        and 3n back-substitutions. (A Fortran-ordered view of :meth:`compliance_transposed`.)
        """
        return self.compliance_transposed().T

    def compliance_transposed(self) -> np.ndarray:
        """The transpose of :meth:`compliance`, C-contiguous: row 3j+l is the nodal displacement
        field (3n,) of a unit traction l at node j [m/Pa, E = 1 Pa]."""
        n3 = 3 * self.n
        rhs = np.zeros((n3 + 6, n3), order="F")
        rhs[:n3] = self.G1
        if self._aug_lu is not None:
            x = sla.lu_solve(self._aug_lu, rhs, check_finite=False, overwrite_b=True)
        else:
            x = sla.solve(self._augmented(), rhs, overwrite_a=True, overwrite_b=True,
                          check_finite=False)
        c = x[:n3]                                   # H-bordered solve of H u = G t
        # A = Pi (C + D Q), D = u_p - C t_p, Pi = I - R (L R)^-1 L: a rank-12 update of C
        body = self.body
        q = body.load_operator()
        up, tp = body.particular_fields(self.poisson_ratio)
        d = up - c @ tp
        lc = body.functionals @ c + (body.functionals @ d) @ q
        left = np.concatenate([d, -body.modes], axis=1)                     # (3n, 12)
        right = np.concatenate([q, np.linalg.solve(body.mode_functionals, lc)], axis=0)  # (12, 3n)
        at = right.T @ left.T                                               # (3n, 3n)
        at += c.T
        return at
