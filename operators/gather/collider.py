# SPDX-License-Identifier: GPL-3.0-or-later
"""The collider setting -> an infinite plane (point, unit normal) in world space."""

from __future__ import annotations

import numpy as np

import bpy

from .. import bpy_io
from .errors import BakeInputError

#: A collider counts as flat when no vertex is farther than this fraction of its size from
#: the fitted plane.
FLATNESS_TOLERANCE = 1e-4


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Least-squares plane of (n, 3) points.

    Returns:
        ``(point (3,), unit normal (3,), max distance to the plane, size)``; size is the
        largest extent of the point set (m).
    """
    centroid = points.mean(axis=0)
    centred = points - centroid
    _, sv, vt = np.linalg.svd(centred, full_matrices=False)
    normal = vt[-1] / np.linalg.norm(vt[-1])
    size = float(np.ptp(points, axis=0).max())
    if len(sv) < 3 and len(points) >= 3:
        sv = np.concatenate([sv, np.zeros(3 - len(sv))])
    if len(points) < 3 or sv[1] <= 1e-12 * max(size, 1e-30):
        raise ValueError("degenerate")
    distance = float(np.abs(centred @ normal).max())
    return centroid, normal, distance, size


def plane_from_object(collider: bpy.types.Object, body_com: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plane (point, normal) of a flat mesh object, normal pointing towards the body.

    Args:
        collider: a mesh object whose world-space vertices all lie in one plane.
        body_com: (3,) world centre of mass of the body at the first frame (decides the side).

    Raises:
        BakeInputError: not a mesh, fewer than three vertices in a line, or not flat.
    """
    if collider.type != 'MESH':
        raise BakeInputError(f"Floor '{collider.name}' is not a mesh ({collider.type.title()}): "
                             "pick a plane or another flat mesh as the Floor (Elastic > "
                             "Physics), or clear the field to use the world floor z = 0")
    m = bpy_io.matrix_to_numpy(collider.matrix_world)
    if not np.all(np.isfinite(m)):
        raise BakeInputError(f"Floor '{collider.name}' has a transform that is not a number "
                             "(NaN or infinite): fix it in Object Properties > Transform")
    points = bpy_io.world_vertices(collider)
    try:
        point, normal, distance, size = fit_plane(points)
    except ValueError:
        raise BakeInputError(f"Floor '{collider.name}' has no area: it needs at least three "
                             "vertices that are not in a line; use a plane") from None
    if distance > FLATNESS_TOLERANCE * size:
        raise BakeInputError(
            f"Floor '{collider.name}' is not flat: a vertex is {distance:.4g} m off its best "
            "plane; use a plane or a flat mesh as the Floor (the floor is an infinite plane)")
    side = float(np.dot(np.asarray(body_com) - point, normal))
    if abs(side) <= 1e-9 * max(size, 1.0):
        # The body's centre is on the plane: use the mesh's own face normals.
        mesh = collider.data
        fn = np.empty(len(mesh.polygons) * 3, dtype=np.float32)
        mesh.polygons.foreach_get("normal", fn)
        avg = fn.reshape(-1, 3).sum(axis=0) @ np.linalg.inv(m[:3, :3])
        side = float(np.dot(avg, normal))
    if side < 0:
        normal = -normal
    return point, normal


#: ID property on ``Object.elastic_anim.bake``: name of the floor object of the last bake.
FLOOR_RECORD = "floor_name"


def floor_plane(settings, body_com: np.ndarray, body=None, scene=None,
                warnings: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The collider of ``Object.elastic_anim``: its plane, or the world floor z = 0.

    With ``body`` and ``scene`` the floor is also checked against them: it must not be the
    body itself and must be in the scene. A floor of the last bake that was deleted since
    (the pointer is cleared by Blender) adds a message to ``warnings``.
    """
    floor = settings.collider
    if floor is None:
        last = settings.bake.get(FLOOR_RECORD, "") if body is not None else ""
        if last and warnings is not None and bpy.data.objects.get(last) is None:
            warnings.append(f"'{body.name}': the Floor '{last}' of the last bake no longer "
                            "exists; this bake bounces on the world floor z = 0 (pick a Floor "
                            "under Elastic > Physics to change that)")
        return np.zeros(3), np.array([0.0, 0.0, 1.0])
    if body is not None and floor == body:
        raise BakeInputError(f"'{body.name}' is its own Floor: pick another object as the "
                             "Floor (Elastic > Physics) or clear the field")
    if scene is not None and floor.name not in scene.objects:
        raise BakeInputError(
            f"Floor '{floor.name}' of '{body.name if body is not None else ''}' is not in the "
            f"scene '{scene.name}' (deleted or in another scene): pick a Floor in this scene "
            "under Elastic > Physics, or clear the field to use the world floor z = 0")
    return plane_from_object(floor, body_com)
