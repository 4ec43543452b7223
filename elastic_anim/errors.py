"""Typed errors of the engine.

Every error the engine raises on bad input or an impossible simulation is an
``ElasticAnimError``; its message is one line a user can act on. Operators turn these into
``self.report({'ERROR'}, str(err))``; the CLI prints them and exits with code 2.
"""

from __future__ import annotations

import numpy as np


class ElasticAnimError(Exception):
    """Base class of every error the engine raises on purpose."""


class MeshError(ElasticAnimError):
    """The mesh cannot be used as a closed solid.

    Attributes:
        problem: one of ``"empty"``, ``"non_finite"``, ``"bad_indices"``,
            ``"degenerate_faces"``, ``"open"``, ``"non_manifold"``,
            ``"inconsistent_winding"``, ``"zero_volume"``.
        count: how many offending elements.
        edges: (k, 2) int array of offending vertex-index pairs (edge problems), else empty.
        faces: (k,) int array of offending face indices (face problems), else empty.
    """

    def __init__(self, problem: str, message: str, count: int = 0,
                 edges: np.ndarray | None = None, faces: np.ndarray | None = None):
        super().__init__(message)
        self.problem = problem
        self.count = int(count)
        self.edges = np.zeros((0, 2), dtype=np.int64) if edges is None else np.asarray(edges)
        self.faces = np.zeros((0,), dtype=np.int64) if faces is None else np.asarray(faces)


class ParameterError(ElasticAnimError):
    """A physical parameter is out of range (names the parameter in ``field``)."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


class SceneError(ElasticAnimError):
    """A scene description (SCENE.json / TARGETS.json) is malformed; ``field`` is its JSON path."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


class SimulationError(ElasticAnimError):
    """The simulation cannot continue (e.g. the body sank through a collider)."""


class CancelledError(ElasticAnimError):
    """Long work was cancelled through a progress callback."""
