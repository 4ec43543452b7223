# SPDX-License-Identifier: GPL-3.0-or-later
"""The bake as three steps: gather inputs from Blender, run the engine, write the result.

``gather`` only reads Blender data, ``simulate`` only calls the engine, ``write`` only writes
Blender data (and is the only step that changes the object). A failure in the first two leaves
the object exactly as it was; ``write`` builds the new action completely before it assigns it.
Later capabilities (BEM shape keys, marker Empties) add their own write steps after the keys.
The per-bounce constants ``Object.elastic_anim.segments`` are part of the inputs (entry j
applies from contact j on; see ``segments.engine_segments``).
"""

from __future__ import annotations

import dataclasses

import bpy
import numpy as np

from ..elastic_anim.contact import PlaneCollider
from ..elastic_anim.dynamics import ContactParams
from ..elastic_anim.mesh import ElasticBody

try:  # the documented home of simulate() ...
    from ..elastic_anim.dynamics import simulate as engine_simulate
except ImportError:  # ... and where the engine currently defines it
    from ..elastic_anim.simulate import simulate as engine_simulate
from . import bpy_io, collider, markers, segments, state, transform
from .collider import BakeInputError

ACTION_PREFIX = "EA "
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
    gravity: np.ndarray          # (3,) m/s^2
    velocity: np.ndarray         # (3,) m/s
    angular_velocity: np.ndarray  # (3,) rad/s
    contact: ContactParams
    air_drag: float
    segments: list = dataclasses.field(default_factory=list)   # ContactParams per contact

    @property
    def duration(self) -> float:
        return float(self.times[-1])


@dataclasses.dataclass
class BakeResult:
    """Engine output sampled at the frames."""

    trajectory: object           # the engine's Trajectory
    positions: np.ndarray        # (k, 3) centre of mass, m
    orientations: np.ndarray     # (k, 4) w, x, y, z about the centre of mass
    in_contact: np.ndarray       # (k,) bool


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


def gather(context, obj: bpy.types.Object) -> BakeInputs:
    """Read the object, its settings and the scene (changes nothing).

    Raises:
        BakeInputError: a setting or object that cannot be baked.
        elastic_anim.errors.MeshError: the mesh is not a closed solid.
    """
    if obj is None or obj.type != 'MESH':
        raise BakeInputError("Select a mesh object to bake")
    settings = obj.elastic_anim
    scene = context.scene
    first, last = settings.frame_range(scene)
    if last <= first:
        raise BakeInputError(f"Frame range {first}-{last} is empty: the end frame must be "
                             "after the start frame")
    fps = scene.render.fps / scene.render.fps_base
    frames = np.arange(first, last + 1)
    times = (frames - first) / fps
    if any(abs(s) < 1e-12 for s in obj.scale):
        raise BakeInputError(f"'{obj.name}' has a zero scale; give it a non-zero scale")

    if obj.mode == 'EDIT':
        obj.update_from_editmode()       # bake what the artist sees in Edit Mode
    context.view_layer.update()
    basis_now = bpy_io.matrix_to_numpy(obj.matrix_basis)
    parent = parent_matrix(obj, basis_now)
    if state.is_live(obj):
        # Rebake: start from the pose recorded before the first bake, not a baked frame.
        basis0 = state.original_basis(obj)
    else:
        basis0 = basis_now
    m0 = parent @ basis0
    vertices = bpy_io.transform_points(m0, bpy_io.mesh_vertices(obj.data))
    faces = bpy_io.mesh_triangles(obj.data)
    body = ElasticBody(vertices, faces, mass=float(settings.mass))
    point, normal = collider.floor_plane(settings, body.center_of_mass)
    depth = -float(((vertices - point) @ normal).min())
    if depth > START_DEPTH_LIMIT * body.bounding_radius:
        raise BakeInputError(
            f"'{obj.name}' starts {depth:.3g} m inside the floor; move it above the floor "
            "at the first frame")
    gravity = np.array(scene.gravity, dtype=np.float64) if scene.use_gravity else np.zeros(3)
    rot0 = basis0[:3, :3] / np.asarray(obj.scale, dtype=np.float64)[None, :]
    reference = transform.matrix_to_quat(transform.nearest_rotation(rot0[None]))[0]
    return BakeInputs(
        object_name=obj.name, frames=frames, times=times, fps=fps, matrix_world=m0,
        parent=parent, scale=np.array(obj.scale, dtype=np.float64), reference_quat=reference,
        body=body, plane_point=point, plane_normal=normal, gravity=gravity,
        velocity=np.array(settings.initial_velocity, dtype=np.float64),
        angular_velocity=np.array(settings.initial_angular_velocity, dtype=np.float64),
        contact=ContactParams(kappa=float(settings.kappa), damping=float(settings.damping)),
        air_drag=float(settings.air_drag), segments=segments.engine_segments(settings))


def simulate(inputs: BakeInputs, progress=None) -> BakeResult:
    """Run equation (1) over the frame range and sample it at every frame."""
    traj = engine_simulate(
        inputs.body,
        colliders=[PlaneCollider(point=inputs.plane_point, normal=inputs.plane_normal)],
        gravity=inputs.gravity,
        position=inputs.body.center_of_mass,
        velocity=inputs.velocity,
        orientation=(1.0, 0.0, 0.0, 0.0),
        angular_velocity=inputs.angular_velocity,
        contact=inputs.contact,
        segments=inputs.segments,
        air_drag=inputs.air_drag,
        duration=inputs.duration,
        progress=progress)
    positions, orientations, in_contact = traj.sample(inputs.times)
    return BakeResult(trajectory=traj, positions=np.asarray(positions, dtype=np.float64),
                      orientations=np.asarray(orientations, dtype=np.float64),
                      in_contact=np.asarray(in_contact, dtype=bool))


def write(obj: bpy.types.Object, inputs: BakeInputs, result: BakeResult) -> None:
    """Key location and rotation_quaternion on every frame into a new action of our own.

    The previous bake's action (if any) is replaced; the pre-bake record is kept from the
    first bake so Clear always goes back to the artist's own state.
    """
    location, quats = transform.basis_channels(
        inputs.matrix_world, inputs.parent, inputs.scale, inputs.body.center_of_mass,
        result.positions, result.orientations, inputs.reference_quat)
    name = ACTION_PREFIX + obj.name
    writer = bpy_io.ActionWriter(obj, name)
    try:
        for i in range(3):
            bpy_io.write_keys(writer.fcurve("location", i), inputs.frames, location[:, i])
        for i in range(4):
            bpy_io.write_keys(writer.fcurve("rotation_quaternion", i), inputs.frames, quats[:, i])
        if not state.is_live(obj):
            state.save(obj)
        state.apply(obj, writer, location[0], quats[0])
    except BaseException:
        writer.discard()
        raise
    if writer.action.name != name and bpy.data.actions.get(name) is None:
        writer.action.name = name
        obj.elastic_anim.bake.action_name = writer.action.name
    record = obj.elastic_anim.bake
    record.frame_start = int(inputs.frames[0])
    record.frame_end = int(inputs.frames[-1])
    record.contacts = len(result.trajectory.contacts)
    obj.elastic_anim.enabled = True
    markers.write(obj, inputs, result)    # marker Empties, path curve, per-bounce data
