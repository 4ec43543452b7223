# SPDX-License-Identifier: GPL-3.0-or-later
"""The rigid bake of one object as three steps: gather, simulate, write.

1. ``gather.inputs.gather`` only reads Blender data (-> ``BakeInputs``);
2. ``simulate`` here only calls the engine (or the bake cache) (-> ``BakeResult``);
3. ``write`` here only writes Blender data and is the only step that changes the object: the
   location/rotation keys (``bpy_io``, ``transform``), the bake record (``bake.record``), then
   the markers, path and per-bounce data (``markers.objects``).

A failure in the first two leaves the object exactly as it was; ``write`` builds the new
action completely before it assigns it. The squash (``squash/``) has its own compute and
write steps, run by ``bake.job`` after these.
"""

from __future__ import annotations

import dataclasses

import numpy as np

import bpy

from ..elastic_anim.dynamics import simulate as engine_simulate
from ..elastic_anim.errors import CancelledError
from ..ui.properties import stamp_contact_model, stamp_defaults
from . import bpy_io, transform
from .bake import cache, record
from .gather import collider
from .gather.inputs import BakeInputs
from .markers import objects as markers

#: Name of the action a bake creates: ``EA <object>``.
ACTION_PREFIX = "EA "


@dataclasses.dataclass
class BakeResult:
    """Engine output sampled at the frames."""

    trajectory: object           # the engine's Trajectory
    positions: np.ndarray        # (k, 3) centre of mass, m
    orientations: np.ndarray     # (k, 4) w, x, y, z about the centre of mass
    in_contact: np.ndarray       # (k,) bool


def simulate(inputs: BakeInputs, progress=None) -> BakeResult:
    """Run the object's contact model over the frame range and sample it at every frame.

    A rebake from bit-identical inputs (only squash settings changed, or nothing) reuses the
    last bake's trajectory instead of integrating again."""
    traj = cache.last_trajectory(inputs.object_name, inputs)
    if traj is not None:
        if progress is not None and progress(1.0):
            raise CancelledError("bake cancelled")
        return _sampled(traj, inputs)
    traj = engine_simulate(
        inputs.body,
        colliders=list(inputs.colliders),
        gravity=inputs.gravity,
        position=inputs.body.center_of_mass,
        velocity=inputs.velocity,
        orientation=(1.0, 0.0, 0.0, 0.0),
        angular_velocity=inputs.angular_velocity,
        contact=inputs.contact,
        segments=inputs.segments,
        air_drag=inputs.air_drag,
        duration=inputs.duration,
        progress=progress,
        contact_model=inputs.contact_model,
        rtol=inputs.rtol)
    return _sampled(traj, inputs)


def _sampled(traj, inputs: BakeInputs) -> BakeResult:
    positions, orientations, in_contact = traj.sample(inputs.times)
    return BakeResult(trajectory=traj, positions=np.asarray(positions, dtype=np.float64),
                      orientations=np.asarray(orientations, dtype=np.float64),
                      in_contact=np.asarray(in_contact, dtype=bool))


def write(obj: bpy.types.Object, inputs: BakeInputs, result: BakeResult) -> None:
    """Key location and rotation_quaternion on every frame into a new action of our own.

    The previous bake's action (if any) is replaced; the pre-bake record is kept from the
    first bake so Clear always goes back to the artist's own state.
    """
    # Before the record marks it baked and enabled: a new object's model stays what it read as.
    stamp_contact_model(obj.elastic_anim)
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
        if not record.is_live(obj):
            record.save(obj)
            record.note_enabled(obj)
        stamp_defaults(obj.elastic_anim)      # after the note: Clear gives the old value back
        record.apply(obj, writer, location[0], quats[0])
    except BaseException:
        writer.discard()
        raise
    if writer.action.name != name and bpy.data.actions.get(name) is None:
        writer.action.name = name
        obj.elastic_anim.bake.action_name = writer.action.name
    state = obj.elastic_anim.bake
    state.frame_start = int(inputs.frames[0])
    state.frame_end = int(inputs.frames[-1])
    state.contacts = len(result.trajectory.contacts)
    obj.elastic_anim.enabled = True
    floor = obj.elastic_anim.collider
    state[collider.FLOOR_RECORD] = floor.name if floor is not None else ""
    cache.remember(obj.name, inputs, result.trajectory)
    markers.write(obj, inputs, result)    # marker Empties, path curve, per-bounce data
