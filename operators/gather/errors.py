# SPDX-License-Identifier: GPL-3.0-or-later
"""Errors of the Blender side: what in the scene cannot be baked (the engine's are typed in
``elastic_anim.errors``). Operators report both as ``self.report({'ERROR'}, ...)``."""


class BakeInputError(Exception):
    """A setting or object cannot be baked; the message says what to change."""


class MeshInputError(BakeInputError):
    """The mesh is not a closed solid; ``problem`` and ``count`` as in the engine's MeshError."""

    def __init__(self, message: str, problem: str, count: int = 0):
        super().__init__(message)
        self.problem = problem
        self.count = count
