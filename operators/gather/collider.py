# SPDX-License-Identifier: GPL-3.0-or-later
"""The collider settings -> the engine's colliders in world space.

``Object.elastic_anim.collider`` (the Floor): a flat mesh is an infinite plane
(``PlaneCollider``, as it always was), any other mesh a ``MeshCollider``.
``Object.elastic_anim.collider_collection``: every mesh object in it (child collections
included) is a ``MeshCollider`` of its own (a flat one is a finite one-sided surface). Both
may be set; with neither the world floor z = 0 is the collider. Geometry is the evaluated
world mesh (modifiers applied) at the first frame of the bake range.
"""

from __future__ import annotations

import contextlib
import hashlib

import numpy as np

import bpy

from ...elastic_anim.dynamics import MeshCollider, PlaneCollider
from ...elastic_anim.errors import ElasticAnimError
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
    floor_type_check(collider)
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
    floor_plane_checks(settings, body, scene)
    return plane_from_object(floor, body_com)


def collider_objects(settings, body=None, scene=None) -> list:
    """[(object, label)] of the colliders set on ``settings``: the Floor first, then the mesh
    objects of the collider collection (recursively, sorted by name; the Floor once).

    Raises:
        BakeInputError: an empty collection, a non-mesh object or the body in it, a member
            not in the scene; the Floor checks of ``floor_plane``.
    """
    found = []
    floor = settings.collider
    if floor is not None:
        floor_plane_checks(settings, body, scene)
        floor_type_check(floor)
        found.append((floor, f"Floor '{floor.name}'"))
    group = settings.collider_collection
    if group is None:
        return found
    members = sorted(group.all_objects, key=lambda o: o.name)
    owner = f" of '{body.name}'" if body is not None else ""
    if not members:
        raise BakeInputError(f"The collider collection '{group.name}'{owner} is empty: put "
                             "the ramp, stairs or walls in it, or clear Colliders (Elastic > "
                             "Physics)")
    for obj in members:
        label = f"Collider '{obj.name}' (collection '{group.name}')"
        if body is not None and obj == body:
            raise BakeInputError(f"'{body.name}' is in its own collider collection "
                                 f"'{group.name}': move it out of the collection")
        if obj.type != 'MESH':
            raise BakeInputError(f"{label} is not a mesh ({obj.type.title()}): colliders are "
                                 "mesh objects; move it out of the collection")
        if scene is not None and obj.name not in scene.objects:
            raise BakeInputError(f"{label} is not in the scene '{scene.name}': link the "
                                 "collection to the scene, or move the object out of it")
        if obj != floor:
            found.append((obj, label))
    return found


def floor_type_check(floor) -> None:
    """The Floor is a mesh object (``BakeInputError`` otherwise)."""
    if floor.type != 'MESH':
        raise BakeInputError(f"Floor '{floor.name}' is not a mesh ({floor.type.title()}): "
                             "pick a plane or another mesh as the Floor (Elastic > "
                             "Physics), or clear the field to use the world floor z = 0")


def floor_plane_checks(settings, body, scene) -> None:
    """The Floor is not the body and is in the scene (``BakeInputError`` otherwise)."""
    floor = settings.collider
    if body is not None and floor == body:
        raise BakeInputError(f"'{body.name}' is its own Floor: pick another object as the "
                             "Floor (Elastic > Physics) or clear the field")
    if scene is not None and floor.name not in scene.objects:
        raise BakeInputError(
            f"Floor '{floor.name}' of '{body.name if body is not None else ''}' is not in the "
            f"scene '{scene.name}' (deleted or in another scene): pick a Floor in this scene "
            "under Elastic > Physics, or clear the field to use the world floor z = 0")


def evaluated_geometry(obj, depsgraph, label: str) -> tuple[np.ndarray, np.ndarray]:
    """World vertices (k, 3) float64 [m] and triangles (f, 3) int64 of the evaluated mesh.

    Raises:
        BakeInputError: a transform that is not a number, or a mesh without faces.
    """
    evaluated = obj.evaluated_get(depsgraph)
    m = bpy_io.matrix_to_numpy(evaluated.matrix_world)
    if not np.all(np.isfinite(m)):
        raise BakeInputError(f"{label} has a transform that is not a number (NaN or "
                             "infinite): fix it in Object Properties > Transform")
    mesh = evaluated.to_mesh()
    try:
        local, faces = bpy_io.mesh_vertices(mesh), bpy_io.mesh_triangles(mesh)
    finally:
        evaluated.to_mesh_clear()
    if len(faces) == 0:
        raise BakeInputError(f"{label} has no faces: a collider needs a surface (add faces, "
                             "or take it out of the colliders)")
    return bpy_io.transform_points(m, local), faces


def mesh_collider(vertices: np.ndarray, faces: np.ndarray, label: str) -> MeshCollider:
    """The engine's ``MeshCollider``; its refusals become a ``BakeInputError`` naming it."""
    try:
        return MeshCollider(vertices, faces)
    except ElasticAnimError as err:
        raise BakeInputError(f"{label} cannot be a collider: {err}. Closed parts must be "
                             "solids with outward faces, open parts need their normals "
                             "towards the free side (Mesh > Normals > Recalculate Outside)") from None


def _animated(obj) -> bool:
    """Whether the object, a parent or its shape keys carry animation or drivers."""
    while obj is not None:
        for owner in (obj, getattr(obj.data, "shape_keys", None)):
            anim = getattr(owner, "animation_data", None)
            if anim is not None and (anim.action is not None or len(anim.drivers)):
                return True
        obj = obj.parent
    return False


@contextlib.contextmanager
def at_frame(scene, frame: int, objects):
    """Evaluate ``objects`` at ``frame``: the scene goes there (and back) only when one of
    them is animated and the current frame is another."""
    if scene is None or frame is None or scene.frame_current == frame or not any(
            _animated(o) for o in objects):
        yield
        return
    current, sub = scene.frame_current, scene.frame_subframe
    scene.frame_set(int(frame))
    try:
        yield
    finally:
        scene.frame_set(current, subframe=sub)


def scene_colliders(settings, body_com: np.ndarray, body=None, scene=None, warnings=None,
                    frame: int | None = None, depsgraph=None) -> list:
    """The engine's colliders (``PlaneCollider`` | ``MeshCollider``) of ``Object.elastic_anim``.

    Args:
        settings: ``Object.elastic_anim``; body_com: (3,) world centre of mass at the first
            frame [m]; body, scene: checked against (optional); warnings: list for a
            deleted Floor's message; frame: first frame of the bake range; depsgraph: the
            evaluated depsgraph (default: the context's).

    Raises:
        BakeInputError: see ``collider_objects``, ``evaluated_geometry``, ``mesh_collider``
            and ``plane_from_object``.
    """
    objects = collider_objects(settings, body, scene)
    if not objects:
        point, normal = floor_plane(settings, body_com, body, scene, warnings)
        return [PlaneCollider(point=point, normal=normal)]
    colliders = []
    with at_frame(scene, frame, [o for o, _ in objects]):
        graph = depsgraph if depsgraph is not None else bpy.context.evaluated_depsgraph_get()
        for obj, label in objects:
            vertices, faces = evaluated_geometry(obj, graph, label)
            if obj == settings.collider and is_flat(vertices):
                point, normal = plane_from_object(obj, body_com)
                colliders.append(PlaneCollider(point=point, normal=normal))
            else:
                colliders.append(mesh_collider(vertices, faces, label))
    return colliders


def is_flat(points: np.ndarray) -> bool:
    """Whether (k, 3) points lie in one plane (``FLATNESS_TOLERANCE`` of their size)."""
    try:
        _, _, distance, size = fit_plane(points)
    except ValueError:
        return False
    return distance <= FLATNESS_TOLERANCE * size


def reference_plane(colliders, body_com: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(point (3,), unit normal (3,)) for estimates: the first plane, or with meshes only the
    horizontal plane below ``body_com`` at its distance to the nearest mesh collider."""
    for c in colliders:
        if isinstance(c, PlaneCollider):
            return np.asarray(c.point, dtype=np.float64), np.asarray(c.normal, dtype=np.float64)
    com = np.asarray(body_com, dtype=np.float64)
    gap = min(c.distance(com) for c in colliders)
    return com - np.array([0.0, 0.0, gap]), np.array([0.0, 0.0, 1.0])


def start_depth(colliders, vertices: np.ndarray) -> float:
    """Deepest (m) a vertex of (n, 3) world ``vertices`` starts inside a collider (0 if none)."""
    depth = 0.0
    centre = vertices.mean(axis=0)
    radius = float(np.linalg.norm(vertices - centre, axis=1).max())
    for c in colliders:
        if isinstance(c, PlaneCollider):
            depth = max(depth, -float(((vertices - c.point) @ np.asarray(c.normal)).min()))
            continue
        if c.clearance(centre, radius) > 0.0:
            continue                          # the body's bounding sphere is clear of it
        lo, hi = c.vertices.min(axis=0), c.vertices.max(axis=0)
        near = np.flatnonzero(((vertices >= lo) & (vertices <= hi)).all(axis=1))
        for v in vertices[near]:
            if c.contains(v):
                depth = max(depth, c.distance(v))
    return depth


def fingerprint(colliders) -> bytes:
    """Digest of the colliders' exact geometry (for the bake cache's key)."""
    h = hashlib.sha1()
    for c in colliders:
        if isinstance(c, PlaneCollider):
            arrays = (b"plane", c.point, c.normal)
        else:
            arrays = (b"mesh", c.vertices, c.faces)
        h.update(arrays[0])
        for arr in arrays[1:]:
            h.update(np.ascontiguousarray(np.asarray(arr, dtype=np.float64)).tobytes())
    return h.digest()
