# SPDX-License-Identifier: GPL-3.0-or-later
"""Bulk Blender data I/O: meshes in, actions and keyframes out (Blender 4.2 to 5.0).

Everything goes through ``foreach_get`` / ``foreach_set``; nothing here loops over vertices
or keys in Python.  Actions are written through the legacy ``action.fcurves`` API on 4.2/4.3
and through slots, layers, strips and channelbags on 4.4+ (5.0 removed ``action.fcurves``).
"""

from __future__ import annotations

import numpy as np

import bpy

#: ``Keyframe.interpolation`` enum values for ``foreach_set``.
INTERPOLATION = {'CONSTANT': 0, 'LINEAR': 1, 'BEZIER': 2}
GROUP_NAME = "Object Transforms"


def matrix_to_numpy(matrix) -> np.ndarray:
    """mathutils 4x4 Matrix -> (4, 4) float64 array."""
    return np.array([list(row) for row in matrix], dtype=np.float64)


def mesh_vertices(mesh: bpy.types.Mesh) -> np.ndarray:
    """(n, 3) float64 rest coordinates of a mesh (object space)."""
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def mesh_triangles(mesh: bpy.types.Mesh) -> np.ndarray:
    """(m, 3) int64 vertex indices of the mesh's triangulation (n-gons split by Blender)."""
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return tris.reshape(-1, 3).astype(np.int64)


def transform_points(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) affine matrix to (n, 3) points."""
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def world_vertices(obj: bpy.types.Object, matrix_world: np.ndarray | None = None) -> np.ndarray:
    """(n, 3) world-space rest vertices of a mesh object (modifiers not applied, metres)."""
    m = matrix_to_numpy(obj.matrix_world) if matrix_world is None else matrix_world
    return transform_points(m, mesh_vertices(obj.data))


# --------------------------------------------------------------------------- actions

def is_slotted() -> bool:
    """True on Blender 4.4+ (layered actions with slots)."""
    return "slots" in bpy.types.Action.bl_rna.properties


class ActionWriter:
    """A new action for one object, with F-curves created on the API this Blender has.

    ``ActionWriter(obj, name).fcurve("location", 0)`` returns a new F-curve; ``assign()`` puts
    the action (and its slot on 4.4+) on the object. The action is not assigned until then, so
    a failure half-way leaves the object untouched (call ``discard()``). Any animatable ID
    works: ``ActionWriter(mesh.shape_keys, name, id_type='KEY')`` for shape-key values.
    """

    def __init__(self, obj: bpy.types.ID, name: str, id_type: str = 'OBJECT',
                 group: str = GROUP_NAME):
        self.action = bpy.data.actions.new(name)
        self.slot = None
        self._bag = None
        self._group = None
        self._group_name = group
        if is_slotted():
            self.slot = self.action.slots.new(id_type=id_type, name=obj.name)
            layer = self.action.layers[0] if len(self.action.layers) else self.action.layers.new("Layer")
            strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type='KEYFRAME')
            self._bag = strip.channelbag(self.slot, ensure=True)
            try:
                self._group = self._bag.groups.new(group)
            except (AttributeError, RuntimeError, TypeError):
                self._group = None

    def fcurve(self, data_path: str, index: int) -> bpy.types.FCurve:
        """A new F-curve ``data_path[index]`` in this action."""
        if self._bag is not None:
            fc = self._bag.fcurves.new(data_path, index=index)
            if self._group is not None:
                try:
                    fc.group = self._group
                except (AttributeError, RuntimeError, TypeError):
                    pass
            return fc
        return self.action.fcurves.new(data_path, index=index, action_group=self._group_name)

    def assign(self, obj: bpy.types.Object) -> None:
        """Make this the object's active action (and slot)."""
        ad = obj.animation_data or obj.animation_data_create()
        ad.action = self.action
        if self.slot is not None:
            ad.action_slot = self.slot

    def discard(self) -> None:
        """Delete the action (only if nothing uses it)."""
        if self.action is not None and self.action.users == 0:
            bpy.data.actions.remove(self.action)
        self.action = None


def write_keys(fcurve: bpy.types.FCurve, frames: np.ndarray, values: np.ndarray,
               interpolation: str = 'LINEAR') -> None:
    """Replace the keys of ``fcurve`` with (frame, value) pairs, in bulk.

    Args:
        frames: (k,) frame numbers.
        values: (k,) channel values.
    """
    frames = np.asarray(frames, dtype=np.float32)
    values = np.asarray(values, dtype=np.float32)
    kp = fcurve.keyframe_points
    if len(kp):
        kp.clear()
    kp.add(len(frames))
    co = np.empty(2 * len(frames), dtype=np.float32)
    co[0::2] = frames
    co[1::2] = values
    kp.foreach_set("co", co)
    kp.foreach_set("interpolation", np.full(len(frames), INTERPOLATION[interpolation], dtype=np.int32))
    fcurve.update()


def object_action(obj: bpy.types.Object):
    """The object's active action or None."""
    ad = obj.animation_data
    return ad.action if ad is not None else None


def slot_identifier(obj: bpy.types.Object) -> str:
    """Identifier of the object's assigned action slot ('' before 4.4 or when none)."""
    ad = obj.animation_data
    slot = getattr(ad, "action_slot", None) if ad is not None else None
    return slot.identifier if slot is not None else ""


def assign_action(obj: bpy.types.Object, action, slot_ident: str = "") -> None:
    """Assign ``action`` (or None) to the object, restoring its slot by identifier on 4.4+."""
    ad = obj.animation_data
    if ad is None:
        if action is None:
            return
        ad = obj.animation_data_create()
    ad.action = action
    if action is not None and slot_ident and hasattr(action, "slots"):
        for slot in action.slots:
            if slot.identifier == slot_ident:
                ad.action_slot = slot
                break


def fcurve_keys(fcurve: bpy.types.FCurve) -> np.ndarray:
    """(k, 2) frame, value pairs of an F-curve (for tests and tools)."""
    co = np.empty(2 * len(fcurve.keyframe_points), dtype=np.float32)
    fcurve.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2)


def action_fcurves(action, obj: bpy.types.Object | None = None) -> list:
    """F-curves of an action (its first slot, or the object's slot on 4.4+)."""
    if not is_slotted():
        return list(action.fcurves)
    slot = None
    if obj is not None and obj.animation_data is not None and obj.animation_data.action == action:
        slot = obj.animation_data.action_slot
    if slot is None and len(action.slots):
        slot = action.slots[0]
    curves = []
    for layer in action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(slot) if slot is not None else None
            if bag is not None:
                curves.extend(bag.fcurves)
    return curves
