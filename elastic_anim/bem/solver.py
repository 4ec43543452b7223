"""ElastostaticBEM: Dirichlet and free-body Neumann solves on a closed triangle surface."""

from __future__ import annotations

import os

import numpy as np
import scipy.linalg as sla

from ..blas import limited
from ..errors import ParameterError
from .assembly import assemble
from .geometry import as_mesh
from .material import check_material
from .memory import zeroed
from .rigid import RigidBody
from .sharp import traction_layout

#: BLAS threads of the compliance's dense LU and back-substitutions: the machine's cores, at
#: most four, set exactly wherever the work is called from (a fixed count per machine, so the
#: compliance's bits do not depend on how many threads the library was started with, on the
#: load or on the caller: each count sums in its own order).
#: Measured on this project's 2-core machine at 2406 unknowns, min of 3: idle, LU 0.163 s on
#: one thread and 0.099 s on two, the rows of 141 nodes 0.099 s and 0.052 s; shared with
#: other jobs (load ~2.7) two threads were slower, LU 0.53-0.82 s against 0.24-0.43 s. A
#: bake mostly runs on an artist's machine with idle cores, so the idle case decides.
DENSE_THREADS = max(1, min(4, os.cpu_count() or 1))
#: rows and columns of the bordered system beyond H's: the six rigid modes
BORDER = 6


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

    Displacements are continuous and linear per triangle (one vector per vertex); tractions
    are linear per triangle and may jump across sharp edges and corners (a vertex there
    carries one traction copy per group of faces, see :mod:`.sharp`), so a linear field is
    reproduced exactly on any polyhedron. The public fields stay per vertex: tractions
    returned per vertex are the area-weighted mean of a vertex's copies
    (:meth:`copy_tractions_from_displacements` gives the copies), and tractions given per
    vertex load all copies of a vertex alike (or pass one value per copy).

    Args:
        vertices: (n, 3) node positions [m]; the nodes carry the unknowns.
        faces: (F, 3) outward (counter-clockwise) triangles, closed and manifold.
        youngs_modulus: E [Pa] > 0.
        poisson_ratio: nu in [0, NU_MAX] (see :mod:`.material`).

    Attributes:
        layout: :class:`.sharp.TractionLayout` (m copies; m = n on a smooth surface).
        H: (3m, 3n) double-layer matrix [-]; G1: (3m, 3m) single-layer matrix for E = 1 Pa
        [m/Pa]; ``H u = (G1 / E) t_copies`` (both Fortran-ordered). body: :class:`RigidBody`
        (volume, centroid, rigid modes).
    """

    def __init__(self, vertices, faces, youngs_modulus, poisson_ratio):
        self.youngs_modulus, self.poisson_ratio = check_material(youngs_modulus, poisson_ratio)
        self.vertices, self.faces = as_mesh(vertices, faces)
        self.n = len(self.vertices)
        self.layout = traction_layout(self.vertices, self.faces)
        self.m = self.layout.m
        self._expansion = self.layout.expansion()      # P (3m, 3n): copies take their vertex's value
        # nodal layout: H inside the bordered system's storage (factorised there, no copy)
        n3 = 3 * self.n
        storage = None if self.layout.split else zeroed((n3 + BORDER, n3 + BORDER))
        self.H, self.G1 = assemble(self.vertices, self.faces, self.poisson_ratio, self.layout,
                                   h_storage=storage)
        self._bordered = None if storage is None else storage.T     # Fortran-ordered
        self.body = RigidBody(self.vertices, self.faces)
        self._g_lu = None
        self._aug_lu = None

    # -- Dirichlet ---------------------------------------------------------------------
    def copy_tractions_from_displacements(self, u) -> np.ndarray:
        """Tractions (m, 3) [Pa] of every traction copy for nodal displacements u (n, 3) [m]
        (copy c belongs to vertex ``layout.vertex[c]``; copy j < n is vertex j's first)."""
        u = check_field(u, self.n, "u")
        if self._g_lu is None:
            self._g_lu = sla.lu_factor(self.G1, check_finite=False)
        t = sla.lu_solve(self._g_lu, self._h() @ u.ravel(), check_finite=False)
        return (self.youngs_modulus * t).reshape(self.m, 3)

    def tractions_from_displacements(self, u) -> np.ndarray:
        """Surface tractions t (n, 3) [Pa] for prescribed nodal displacements u (n, 3) [m]
        (at a vertex with several copies: their area-weighted mean)."""
        tc = self.copy_tractions_from_displacements(u)
        return self.layout.gather(tc) if self.layout.split else tc

    # -- free body (Neumann) -------------------------------------------------------------
    def _rows(self, a: np.ndarray) -> np.ndarray:
        """Sum the equations (rows, 3m) of each vertex's copies: (3m, k) -> (3n, k)."""
        return self._expansion.T @ a if self.layout.split else a

    def _augmented(self, consume_h: bool = False) -> np.ndarray:
        """[[H, R], [R^T, 0]] (3n+6, 3n+6) Fortran-ordered: H (its rows summed per vertex)
        bordered by scaled rigid modes (fixes the gauge). ``consume_h``: built in H's own
        storage where it has the border (the nodal layout), and H is gone afterwards."""
        n3 = 3 * self.n
        modes = self.body.modes / np.sqrt(self.n)
        modes = modes / np.linalg.norm(modes, axis=0)
        if consume_h and self._bordered is not None:
            aug, self._bordered, self.H = self._bordered, None, None
        else:
            aug = np.zeros((n3 + 6, n3 + 6), order="F")
            aug[:n3, :n3] = self._rows(self._h())
        aug[:n3, n3:] = modes
        aug[n3:, :n3] = modes.T
        aug[n3:, n3:] = 0.0
        return aug

    def _h(self) -> np.ndarray:
        """H, unless ``compliance_factors(consume_h=True)`` factorised it in place."""
        if self.H is None:
            raise ParameterError("H", "was factorised in place (compliance_factors(consume_h="
                                 "True)); build another ElastostaticBEM for the Dirichlet solve")
        return self.H

    def _copies(self, t) -> np.ndarray:
        """Copy tractions (3m,) from (n, 3) per-vertex or (m, 3) per-copy tractions [Pa]."""
        a = np.asarray(t, dtype=np.float64)
        if self.layout.split and a.shape == (self.m, 3):
            return check_field(a, self.m, "t").ravel()
        t = check_field(a, self.n, "t")
        return t[self.layout.vertex].ravel() if self.layout.split else t.ravel()

    def displacements_from_tractions(self, t, inertia_relief: bool = True) -> np.ndarray:
        """Displacements u (n, 3) [m] of the free body under surface tractions t [Pa]: (n, 3)
        per vertex (every copy of a vertex takes its value) or (m, 3) per traction copy.

        Rigid modes are removed (enclosed-volume centroid and mean rotation kept). With
        ``inertia_relief`` an unbalanced load is balanced by the d'Alembert body force of
        the rigid acceleration it causes; for a balanced load this changes nothing.
        """
        tc = self._copies(t)
        if self._aug_lu is None:
            self._aug_lu = sla.lu_factor(self._augmented(), overwrite_a=True, check_finite=False)
        lay = self.layout
        q = lay.load_operator(self.body) @ tc if inertia_relief else np.zeros(6)
        up = self.body.particular_fields(self.poisson_ratio)[0]
        tp = lay.particular_tractions(self.body, self.poisson_ratio)
        rhs = np.concatenate([self._rows(self.G1 @ (tc - tp @ q)), np.zeros(6)])
        u = sla.lu_solve(self._aug_lu, rhs, check_finite=False)[:3 * self.n] + up @ q
        return (self.body.remove_rigid(u) / self.youngs_modulus).reshape(self.n, 3)

    def compliance(self) -> np.ndarray:
        """Free-body compliance with inertia relief, for E = 1 Pa: (3n, 3n) [m/Pa].

        ``u = compliance() @ t.ravel() / E`` equals ``displacements_from_tractions(t)`` for
        per-vertex t (n, 3); column 3j+l is the displacement field of a unit nodal traction l
        at vertex j (on all its copies). One dense LU and 3n back-substitutions. (A
        Fortran-ordered view of :meth:`compliance_transposed`.)
        """
        return self.compliance_transposed().T

    def compliance_transposed(self) -> np.ndarray:
        """The transpose of :meth:`compliance`, C-contiguous: row 3j+l is the nodal displacement
        field (3n,) of a unit traction l at vertex j [m/Pa, E = 1 Pa]."""
        return self.compliance_factors().row_blocks(np.arange(self.n)).reshape(3 * self.n, -1)

    @limited(DENSE_THREADS, exact=True)
    def compliance_factors(self, consume_h: bool = False) -> "ComplianceFactors":
        """What any rows of :meth:`compliance_transposed` are computed from (one LU).
        ``consume_h``: factorise in H's own memory (no (3n+6)^2 copy; for a caller that needs
        nothing else of this object, as ``ContactDeformer``: the Dirichlet solve then fails)."""
        if self._aug_lu is None:
            self._aug_lu = sla.lu_factor(self._augmented(consume_h), overwrite_a=True,
                                         check_finite=False)
        lay = self.layout
        if lay.split:
            pmat = self._expansion
            gp = np.asfortranarray(pmat.T @ (pmat.T @ self.G1.T).T)      # P^T G P (3n, 3n)
            q = (pmat.T @ lay.load_operator(self.body).T).T               # (6, 3n)
        else:
            gp, q = self.G1, lay.load_operator(self.body)
        g_tp = self._rows(self.G1 @ lay.particular_tractions(self.body, self.poisson_ratio))
        return ComplianceFactors(self._aug_lu, gp, q, g_tp, self.body, self.poisson_ratio)


class ComplianceFactors:
    """The free-body compliance with inertia relief (E = 1 Pa), any columns on demand.

    A = Pi (C + D Q) with C = H^-1 G (bordered solve), D = u_p - C t_p, Pi = I - R (L R)^-1 L:
    a rank-12 update of C, so columns J of A need only the columns J of C (one
    back-substitution each) and the six of C t_p (solved here once).

    Args:
        lu: ``scipy.linalg.lu_factor`` of the bordered H (3n+6, 3n+6).
        gp: (3n, 3n) G with its copies summed per vertex (P^T G P); q: (6, 3n) load operator;
        g_tp: (3n, 6) G times the particular tractions, rows summed per vertex.
        body: the ``RigidBody``; nu: Poisson's ratio.
    """

    def __init__(self, lu, gp, q, g_tp, body, nu: float):
        self.lu, self.gp, self.q, self.body = lu, gp, q, body
        n3 = gp.shape[0]
        up = body.particular_fields(nu)[0]
        x6 = sla.lu_solve(lu, np.concatenate([g_tp, np.zeros((6, 6))]), check_finite=False)
        d = up - x6[:n3]                                                    # (3n, 6)
        self.left = np.concatenate([d, -body.modes], axis=1)                # (3n, 12)
        self.fd = body.functionals @ d                                      # (6, 6)

    @property
    def nbytes(self) -> int:
        return int(self.lu[0].nbytes + self.gp.nbytes + self.left.nbytes + self.q.nbytes)

    @limited(DENSE_THREADS, exact=True)
    def row_blocks(self, nodes: np.ndarray) -> np.ndarray:
        """Row blocks (k, 3, 3n) of the transposed compliance for ``nodes`` (k,) int."""
        n3 = self.gp.shape[0]
        cols = (3 * np.asarray(nodes, dtype=np.int64)[:, None] + np.arange(3)).ravel()
        rhs = zeroed((len(cols), n3 + 6)).T                                 # Fortran-ordered
        rhs[:n3] = self.gp[:, cols]
        c = sla.lu_solve(self.lu, rhs, check_finite=False, overwrite_b=True)[:n3]  # (3n, 3k)
        qj = self.q[:, cols]
        lc = self.body.functionals @ c + self.fd @ qj
        right = np.concatenate([qj, np.linalg.solve(self.body.mode_functionals, lc)])  # (12, 3k)
        at = right.T @ self.left.T                                          # (3k, 3n)
        at += c.T
        return at.reshape(len(cols) // 3, 3, n3)
