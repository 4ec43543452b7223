"""The free-body compliance of a proxy, computed row block by row block when first needed.

A contact squash only ever reads the compliance rows of the nodes that touch a collider (a
few hundred of the proxy's n nodes over a whole bake: the contact patches), so the dense
solve is one LU factorisation of the bordered H (``ElastostaticBEM.compliance_factors``) and
back-substitutions for those nodes' right-hand sides only, instead of all 3n of them: at
800 nodes that is about a third of the back-substitutions of the full matrix. The rows are
exact (the full matrix's, to rounding) and are kept: a row is computed once per
:class:`Compliance` and then read from memory (or from the disk cache, :mod:`.cache`).

Row block ``j`` (3, 3n) is rows 3j .. 3j+2 of the transposed compliance: the nodal
displacement field (3n,) [m/Pa, E = 1 Pa] of a unit traction along x, y, z at node j.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..errors import ParameterError
from .memory import lazy_zeros


class Compliance:
    """Row blocks of the (3n, 3n) transposed free-body compliance [m/Pa for E = 1 Pa].

    Args:
        n: number of nodes.
        factors: a callable returning the ``ComplianceFactors`` of the body (assembly and
            LU factorisation: called once, when the first row block not yet known is needed).
        rows: optional (n, 3, 3n) float64 row blocks already known (their ``known`` entries).
        known: optional (n,) bool, which row blocks of ``rows`` are valid.
        on_new_rows: optional callable ``(compliance)`` run after new row blocks were
            computed (the disk cache writes them).

    ``known`` (n,) bool and ``rows`` (n, 3, 3n) are read-only outside this class;
    ``computed_blocks`` counts the blocks solved here, ``batches`` the batches they took.
    """

    def __init__(self, n: int, factors: Callable, rows: np.ndarray | None = None,
                 known: np.ndarray | None = None, on_new_rows: Callable | None = None):
        self.n = int(n)
        self._factor_source = factors
        self._factors = None
        # pages mapped lazily (small ones): rows never computed cost no memory
        self.rows = lazy_zeros((self.n, 3, 3 * self.n)) if rows is None else rows
        self.known = np.zeros(self.n, dtype=bool) if known is None else known
        if self.rows.shape != (self.n, 3, 3 * self.n) or self.known.shape != (self.n,):
            raise ParameterError("rows", f"expected ({self.n}, 3, {3 * self.n}) row blocks "
                                 f"and ({self.n},) flags")
        self.on_new_rows = on_new_rows
        self.computed_blocks = 0
        self.batches = 0

    @property
    def nbytes(self) -> int:
        """Bytes held: the row blocks computed or read so far, plus the factors if built."""
        held = int(self.known.sum()) * self.rows[0].nbytes
        return held + (self._factors.nbytes if self._factors is not None else 0)

    @property
    def has_factors(self) -> bool:
        """The factors are built (a row block not known yet costs only its solve)."""
        return self._factors is not None

    def factors(self):
        """The ``ComplianceFactors`` (built on first use)."""
        if self._factors is None:
            self._factors = self._factor_source()
        return self._factors

    def drop_factors(self) -> None:
        """Free the factors (the rows stay; the factors are built again if a row not known
        yet is needed)."""
        self._factors = None

    def ensure(self, nodes) -> None:
        """Compute the row blocks of ``nodes`` (int array) that are not known yet, in one
        batch of back-substitutions."""
        nodes = np.unique(np.asarray(nodes, dtype=np.int64).reshape(-1))
        if len(nodes) and (nodes[0] < 0 or nodes[-1] >= self.n):
            raise ParameterError("nodes", f"node indices must be in [0, {self.n})")
        missing = nodes[~self.known[nodes]]
        if len(missing) == 0:
            return
        self.rows[missing] = self.factors().row_blocks(missing)
        self.known[missing] = True
        self.computed_blocks += len(missing)
        self.batches += 1
        if self.on_new_rows is not None:
            self.on_new_rows(self)

    def blocks(self, nodes) -> np.ndarray:
        """Row blocks (k, 3, 3n) of ``nodes`` (k,) int (computed first where needed)."""
        nodes = np.asarray(nodes, dtype=np.int64).reshape(-1)
        self.ensure(nodes)
        return self.rows[nodes]

    def full(self) -> np.ndarray:
        """The whole transposed compliance (3n, 3n) (computing every missing block)."""
        self.ensure(np.arange(self.n))
        return self.rows.reshape(3 * self.n, 3 * self.n)
