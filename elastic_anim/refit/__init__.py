"""Control: collision markers, proportional redistribution and the refit of each bounce's
constants so the simulated markers pass through the artist's targets (no Blender).

Public API (everything else in this package is internal to it):

* ``Marker``, ``KINDS``, ``extract_markers``, ``path_length_at``, ``redistribute``,
  ``targets_from_moves``, ``marker_order``: markers and where the unmoved ones go.
* ``RefitOptions``, ``RefitResult``, ``MODES``, ``MAX_DEFLECTION_DEG``: what a refit is
  asked and what it returns.
* ``refit``: the fit itself; ``levenberg_marquardt``: its small bounded least squares.

Modules: ``options`` (option/result types), ``markers``, ``lsq``, ``segments`` (one
segment's problem), ``fits`` (launch and sequential fits), ``joint`` (joint fit),
``reports`` (residuals and messages), ``driver`` (``refit``).
"""

from .driver import refit
from .lsq import levenberg_marquardt
from .markers import KINDS, Marker, extract_markers, marker_order, path_length_at, redistribute, targets_from_moves
from .options import MAX_DEFLECTION_DEG, MODES, RefitOptions, RefitResult

__all__ = [
    "KINDS", "MAX_DEFLECTION_DEG", "MODES", "Marker", "RefitOptions", "RefitResult", "extract_markers",
    "levenberg_marquardt", "marker_order", "path_length_at", "redistribute", "refit", "targets_from_moves",
]
