"""Control: collision markers, proportional redistribution and the refit of each bounce's
constants so the simulated markers pass through the artist's targets (no Blender).

Public API: ``Marker``, ``KINDS``, ``extract_markers``, ``path_length_at``, ``redistribute``,
``RefitOptions``, ``RefitResult``, ``MODES``, ``refit``, ``targets_from_moves``,
``levenberg_marquardt``.
"""

from .driver import MODES, RefitOptions, RefitResult, refit, targets_from_moves
from .lsq import levenberg_marquardt
from .markers import KINDS, Marker, extract_markers, path_length_at, redistribute

__all__ = [
    "KINDS", "MODES", "Marker", "RefitOptions", "RefitResult", "extract_markers", "levenberg_marquardt",
    "path_length_at", "redistribute", "refit", "targets_from_moves",
]
