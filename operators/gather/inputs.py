# SPDX-License-Identifier: GPL-3.0-or-later
"""Object, settings and scene -> ``BakeInputs``, everything the engine needs (changes nothing).

The per-bounce constants ``Object.elastic_anim.segments`` are part of the inputs (entry j
applies from contact j on; see ``engine_segments``). A rebake starts from the pose recorded
before the first bake (``bake.record``), not from a baked frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np

import bpy

from ...elastic_anim.dynamics import DEFAULT_RTOL, DRAFT_RTOL, ContactParams
from ...elastic_anim.errors import MeshError
from ...elastic_anim.mesh import PROXY_PROBLEMS, ElasticBody
from ...elastic_anim.physics_proxy import part_count
from ...ui.properties import keep_made_with_defaults
from .. import bpy_io, transform
from ..bake import record
from . import checks, collider, proxy
from .errors import BakeInputError

#: Contact tolerance of each ``Object.elastic_anim.accuracy``.
ACCURACY_RTOL = {'FINAL': DEFAULT_RTOL, 'DRAFT': DRAFT_RTOL}

#: A body may start touching the floor, but not sunk deeper than this fraction of its radius.
START_DEPTH_LIMIT = 0.02


@dataclasses.dataclass
class BakeInputs:
    """Everything the engine needs, as plain arrays (SI units, world space)."""

    object_name: str
    frames: np.ndarray           # (k,) int frame numbers, first..last inclusive
    times: np.ndarray            # (k,) s, frame_start is t = 0
    fps: float
    matrix_world: np.ndarray     # (4, 4) initial world matrix M0
    parent: np.ndarray           # (4, 4) P with matrix_world = P . matrix_basis
    scale: np.ndarray            # (3,) object scale, kept constant
    reference_quat: np.ndarray   # (4,) quaternion of the initial basis rotation
    body: ElasticBody
    plane_point: np.ndarray      # (3,)
    plane_normal: np.ndarray     # (3,) unit
    colliders: list              # PlaneCollider | MeshCollider, world (gather.collider)
    gravity: np.ndarray          # (3,) m/s^2
    velocity: np.ndarray         # (3,) m/s
    angular_velocity: np.ndarray  # (3,) rad/s
    contact: ContactParams
    air_drag: float
    segments: list = dataclasses.field(default_factory=list)   # ContactParams per contact
    contact_model: str = "rigid"  # the engine's 'rigid' or 'paper' (Object.elastic_anim.contact_model)
    rtol: float = DEFAULT_RTOL    # contact tolerance (Object.elastic_anim.accuracy)
    # (n, 3) world vertices of the user's mesh at M0 when ``body`` is a physics proxy of it
    # (Physics Body: Auto on a mesh that is not one closed solid, or Voxel Proxy), else None
    render_vertices: np.ndarray | None = None
    # (m, 3) int64 triangles of the user's mesh as read (``bpy_io.mesh_triangles``), so the
    # squash's cage does not triangulate the mesh again; None: read them when needed
    mesh_triangles: np.ndarray | None = None

    @property
    def duration(self) -> float:
        return float(self.times[-1])


def engine_segments(settings) -> list:
    """ContactParams per contact for the bake, or [] when no bounce has its own constants.

    A bounce that was never refit or edited (``custom`` off) uses the object's Stiffness,
    Damping and Friction, so changing those and rebaking behaves as before any refit. The engine applies
    entry j from contact j on (the last entry to any later contact).
    """
    segs = settings.segments
    if not any(s.custom for s in segs):
        return []
    base = base_params(settings)
    return [ContactParams(kappa=float(s.kappa), damping=float(s.damping),
                          tilt=(float(s.tilt[0]), float(s.tilt[1])), friction=float(s.friction))
            if s.custom else base for s in segs]


def base_params(settings) -> ContactParams:
    """The object's own constants (Stiffness, Damping, Friction) as ``ContactParams``."""
    return ContactParams(kappa=float(settings.kappa), damping=float(settings.damping),
                         friction=float(settings.friction))


def parent_matrix(obj: bpy.types.Object, basis: np.ndarray) -> np.ndarray:
    """(4, 4) ``P`` with ``matrix_world = P . matrix_basis`` (held fixed over the bake).

    For no parent or an object parent it is built from the parent's world matrix and the
    parent inverse, independent of the object's own (possibly baked) pose; for other parent
    types (bones, vertices) it is taken from the current world matrix. Constraints are not
    part of the model.
    """
    if obj.parent is None:
        return np.eye(4)
    if obj.parent_type == 'OBJECT':
        return (bpy_io.matrix_to_numpy(obj.parent.matrix_world)
                @ bpy_io.matrix_to_numpy(obj.matrix_parent_inverse))
    return bpy_io.matrix_to_numpy(obj.matrix_world) @ np.linalg.inv(basis)


def start_matrices(context, obj) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(4, 4) ``basis0`` (matrix_basis at the first frame), ``P`` and ``M0 = P . basis0``."""
    if obj.mode == 'EDIT':
        obj.update_from_editmode()       # bake what the artist sees in Edit Mode
    context.view_layer.update()
    basis_now = bpy_io.matrix_to_numpy(obj.matrix_basis)
    parent = parent_matrix(obj, basis_now)
    # Rebake: start from the pose recorded before the first bake, not a baked frame.
    basis0 = record.original_basis(obj) if record.is_live(obj) else basis_now
    m0 = parent @ basis0
    checks.check_start_matrix(obj, basis0, parent, m0)
    return basis0, parent, m0


def world_body(context, obj, m0: np.ndarray, mass: float
               ) -> tuple[ElasticBody, np.ndarray | None, np.ndarray]:
    """The physics body placed by ``M0`` (world space), when it is a proxy the (n, 3) world
    vertices of the mesh that follow it (else None), and the mesh's triangles (m, 3) as read.

    Physics Body (``physics_proxy``): 'MESH' is the mesh itself, refused unless it is a closed
    solid; 'AUTO' the mesh itself when it is one closed, connected solid, else a voxel proxy
    (``gather.proxy``); 'VOXEL' always the proxy. A flat mesh is refused in every mode.
    """
    local = bpy_io.mesh_vertices(obj.data)
    checks.check_vertices(obj, local)
    vertices = bpy_io.transform_points(m0, local)
    checks.check_flat(obj, vertices)
    faces = bpy_io.mesh_triangles(obj.data)
    mode = obj.elastic_anim.physics_proxy
    if mode != 'VOXEL':
        try:
            body = ElasticBody(vertices, faces, mass=mass)
        except MeshError as err:
            if mode == 'MESH' or err.problem not in PROXY_PROBLEMS:
                raise checks.mesh_error(obj, err, proxy_hint=mode == 'MESH') from None
        else:
            if mode == 'MESH' or part_count(body.faces, len(vertices)) == 1:
                return body, None, faces
    return proxy.proxy_body(context, obj, m0, mass, vertices, faces), vertices, faces


def gather(context, obj: bpy.types.Object, warnings: list | None = None) -> BakeInputs:
    """Read the object, its settings and the scene (changes nothing, except that an object
    set up by an extension with older defaults first stores the values it was made with:
    ``ui.properties.keep_made_with_defaults``; a file opened does that on load already).

    Raises:
        BakeInputError: a setting or object that cannot be baked (``MeshInputError``: the
            mesh is not a closed solid); the message names the object and says what to do.
    """
    checks.check_object(obj)
    settings = obj.elastic_anim
    keep_made_with_defaults(settings)      # e.g. appended from an older file
    scene = context.scene
    first, last, fps = checks.frame_rate(obj, scene, settings)
    frames = np.arange(first, last + 1)
    times = (frames - first) / fps
    checks.check_scene_transform(obj, scene)
    basis0, parent, m0 = start_matrices(context, obj)
    body, render, triangles = world_body(context, obj, m0, float(settings.mass))
    colliders = collider.scene_colliders(settings, body.center_of_mass, obj, scene, warnings, first)
    point, normal = collider.reference_plane(colliders, body.center_of_mass)
    depth = collider.start_depth(colliders, body.vertices)
    if depth > START_DEPTH_LIMIT * body.bounding_radius:
        raise BakeInputError(
            f"'{obj.name}' starts {depth:.3g} m inside the floor; move it above the floor "
            "at the first frame of the range")
    gravity = np.array(scene.gravity, dtype=np.float64) if scene.use_gravity else np.zeros(3)
    rot0 = basis0[:3, :3] / np.asarray(obj.scale, dtype=np.float64)[None, :]
    reference = transform.matrix_to_quat(transform.nearest_rotation(rot0[None]))[0]
    return BakeInputs(
        object_name=obj.name, frames=frames, times=times, fps=fps, matrix_world=m0,
        parent=parent, scale=np.array(obj.scale, dtype=np.float64), reference_quat=reference,
        body=body, plane_point=point, plane_normal=normal, colliders=colliders, gravity=gravity,
        velocity=np.array(settings.initial_velocity, dtype=np.float64),
        angular_velocity=np.array(settings.initial_angular_velocity, dtype=np.float64),
        contact=base_params(settings), air_drag=float(settings.air_drag),
        segments=engine_segments(settings), contact_model=settings.contact_model.lower(),
        rtol=ACCURACY_RTOL[settings.accuracy], render_vertices=render,
        mesh_triangles=triangles)
